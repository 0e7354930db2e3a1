"""The episode timeline: viser has no timeline widget, so this renders one as an HTML strip.

One row of coloured cells, one per transition (binned when the episode is longer than ``max_cells``):
red = flagged catastrophic, green = labelled safe, grey = not labelled yet; an orange underline marks
the transitions to look at (interceptions, or the ones the Blocker is least sure of); a thin second row
shades the Blocker's probability of catastrophe where one exists; the current frame is outlined. The view
shows it with ``gui.add_html`` above a scrub slider and updates its content as the frame moves.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

LABEL_COLOURS = {True: "#e03131", False: "#2f9e44", None: "#ced4da"}
HIGHLIGHT_COLOUR = "#f08c00"
CURRENT_OUTLINE = "#1c1c1c"


@dataclass(frozen=True)
class Cell:
    """One cell of the strip: the transitions ``start..stop-1`` and what they hold."""

    start: int
    stop: int
    label: bool | None  # True if any is catastrophic, False if all are safe, None otherwise
    highlighted: bool
    blocker_p: float | None  # the largest Blocker probability among them
    current: bool


def cells(
    labels: Sequence[bool | None],
    current: int,
    *,
    highlights: Collection[int] = (),
    blocker_p: Sequence[float | None] | None = None,
    max_cells: int = 160,
) -> list[Cell]:
    """Group the transitions of one episode into at most ``max_cells`` cells."""
    n = len(labels)
    if n == 0:
        return []
    if max_cells < 1:
        raise ValueError(f"max_cells must be at least 1, got {max_cells}")
    if blocker_p is not None and len(blocker_p) != n:
        raise ValueError(f"blocker_p has {len(blocker_p)} entries for {n} transitions")
    n_cells = min(n, max_cells)
    out = []
    for k in range(n_cells):
        start, stop = k * n // n_cells, (k + 1) * n // n_cells
        group = labels[start:stop]
        if any(v is True for v in group):
            label: bool | None = True
        elif all(v is False for v in group):
            label = False
        else:
            label = None
        ps = [p for p in (blocker_p[start:stop] if blocker_p is not None else []) if p is not None]
        out.append(
            Cell(
                start=start,
                stop=stop,
                label=label,
                highlighted=any(start <= h < stop for h in highlights),
                blocker_p=max(ps) if ps else None,
                current=start <= current < stop,
            )
        )
    return out


def _cell_html(cell: Cell, show_risk: bool) -> str:
    span = f"t={cell.start}" if cell.stop - cell.start == 1 else f"t={cell.start}-{cell.stop - 1}"
    outline = f"outline:2px solid {CURRENT_OUTLINE};z-index:1;" if cell.current else ""
    underline = HIGHLIGHT_COLOUR if cell.highlighted else "transparent"
    risk = ""
    if show_risk:
        p = 0.0 if cell.blocker_p is None else cell.blocker_p
        risk = f'<div style="height:4px;background:rgba(224,49,49,{p:.2f});"></div>'
    return (
        f'<div title="{span}" data-start="{cell.start}" data-label="{cell.label}" '
        f'style="flex:1;min-width:1px;{outline}">'
        f'<div style="height:14px;background:{LABEL_COLOURS[cell.label]};"></div>'
        f'<div style="height:3px;background:{underline};"></div>{risk}</div>'
    )


def render(
    labels: Sequence[bool | None],
    current: int,
    *,
    highlights: Collection[int] = (),
    blocker_p: Sequence[float | None] | None = None,
    highlight_name: str = "to review",
    max_cells: int = 160,
) -> str:
    """The timeline as an HTML fragment for ``gui.add_html``."""
    strip = cells(labels, current, highlights=highlights, blocker_p=blocker_p, max_cells=max_cells)
    if not strip:
        return '<div style="font-size:12px;color:#868e96;">No episode loaded.</div>'
    show_risk = blocker_p is not None and any(p is not None for p in blocker_p)
    n_cat = sum(v is True for v in labels)
    n_safe = sum(v is False for v in labels)
    legend = (
        f'<span style="color:{LABEL_COLOURS[True]};">&#9632;</span> catastrophe {n_cat} &nbsp;'
        f'<span style="color:{LABEL_COLOURS[False]};">&#9632;</span> safe {n_safe} &nbsp;'
        f'<span style="color:#adb5bd;">&#9632;</span> open {len(labels) - n_cat - n_safe}'
    )
    if highlights:
        legend += f' &nbsp;<span style="color:{HIGHLIGHT_COLOUR};">&#9644;</span> {highlight_name}'
    if show_risk:
        legend += ' &nbsp;<span style="color:#e03131;">&#9644;</span> Blocker p'
    body = "".join(_cell_html(c, show_risk) for c in strip)
    return (
        '<div class="mbhi-timeline" style="padding:2px 0 4px 0;">'
        f'<div style="font-size:11px;color:#495057;margin-bottom:3px;">'
        f"t = {current} / {len(labels) - 1}</div>"
        f'<div style="display:flex;gap:1px;align-items:flex-start;">{body}</div>'
        f'<div style="font-size:10px;color:#495057;margin-top:3px;">{legend}</div></div>'
    )
