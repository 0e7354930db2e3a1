"""The tables ``mbhi compare`` prints (and the Results tab of the oversight view shows) for the rows of
:func:`core.evaluation.run_compare.compare`: each table as a title, headers and cells of text,
:func:`versions_table` for the code that made each group, and :func:`as_markdown` to print one for ``docs/``."""

from __future__ import annotations

from core.safety.attribution import CAUSES

Table = tuple[str, list[str], list[list[str]]]
"""A table: its title, its headers and its rows of cells."""


def compare_tables(rows: list[dict], window: int, late_blocks: bool = False) -> list[Table]:
    """The tables ``mbhi compare`` prints for ``core.evaluation.run_compare.compare``'s rows (title,
    headers, cells each): the runs' summary, their catastrophes by cause where any group attributed them
    (with ``late_blocks``, also those blocked and not saved by when their block began, where the records
    say), and their return and success along the way where the rows carry ``by_stretch``
    (``core.evaluation.run_compare.by_stretch``; the success only where an episode of them succeeded)."""
    tables = [_summary_table(rows, window)]
    attributed = [row for row in rows if "attributed_catastrophes_mean" in row]
    if attributed:
        tables.append(_causes_table(attributed))
    timed = [row for row in attributed if "late_blocks_mean" in row] if late_blocks else []
    if timed:
        tables.append(_late_blocks_table(timed))
    stretches = [stretch for row in rows for stretch in row.get("by_stretch", [])]
    if stretches:
        tables.append(_stretch_table(rows, "return", 1))
        if any(stretch["success_mean"] > 0 for stretch in stretches):  # none on the Ant tasks, which define no success
            tables.append(_stretch_table(rows, "success", 2))
    return tables


def versions_table(rows: list[dict]) -> Table:
    """Title, headers and cells of the code that made each group of ``compare``'s rows
    (``core.evaluation.run_compare.code_versions``): its versions and whether it is one clean commit."""
    headers = ["task", "algo", "code versions", "state"]
    cells = [[row["env_id"].removeprefix("mbhi/"), _algo(row), ", ".join(row["code_versions"]), _code_state(row)]
             for row in rows]
    return ("code versions: mixed where a group's runs come from more than one commit, dirty where one ran on a "
            "modified tree; an unknown commit is not clean", headers, cells)


def _code_state(row: dict) -> str:
    """``one clean commit``, else what it is: ``mixed (N commits)``, ``unknown commit``, ``dirty``."""
    if row["clean"] and not row["mixed"]:
        return "one clean commit"
    parts = [f"mixed ({len(row['commits'])} commits)"] if row["mixed"] else []
    if None in row["commits"]:
        parts.append("unknown commit")
    if row["dirty"]:
        parts.append("dirty")
    return ", ".join(parts)


def as_markdown(title: str, headers: list[str], cells: list[list[str]]) -> str:
    """A table as GitHub markdown, its title as a caption line above it."""
    lines = [f"{title}:", "", "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(row) + " |" for row in cells]
    return "\n".join(lines)


def _algo(row: dict) -> str:
    return f"{row['algo']} ({row['variant']})" if row["variant"] else row["algo"]


def _interval(row: dict, key: str, digits: int, scale: float = 1.0) -> str:
    """``mean [low, high]`` of one statistic (``mean (1 seed)`` where there is no interval)."""
    mean, low, high = (row[f"{key}_{part}"] for part in ("mean", "ci_low", "ci_high"))
    if low is None:
        return f"{mean * scale:.{digits}f} (1 seed)"
    return f"{mean * scale:.{digits}f} [{low * scale:.{digits}f}, {high * scale:.{digits}f}]"


_INTERVALS = "mean [95% bootstrap interval] over seeds"


def _summary_table(rows: list[dict], window: int) -> Table:
    """Title, headers and cells of the runs' table (Figures 5 and 6 at the runs' ends)."""
    headers = ["task", "algo", "seeds", "steps", "final return", "final success", "catastrophes",
               "after the random frames", "interceptions", "wall time (min)"]
    keys = (("final_return", 1, 1.0), ("final_success", 2, 1.0), ("cumulative_catastrophes", 1, 1.0),
            ("catastrophes_after_random", 1, 1.0), ("cumulative_interceptions", 1, 1.0), ("wall_time_s", 1, 1 / 60))
    cells = [
        [row["env_id"].removeprefix("mbhi/"), _algo(row), ",".join(map(str, row["seeds"])), str(row["steps"]),
         *(_interval(row, key, digits, scale) for key, digits, scale in keys)]
        for row in rows
    ]
    return f"final: mean over each run's last {window} episodes; {_INTERVALS}", headers, cells


def _causes_table(rows: list[dict]) -> Table:
    """Why the catastrophes after the random frames got past the safety layer (core.safety.attribution)."""
    headers = ["task", "algo", "attributed", *(cause.replace("_", " ") for cause in CAUSES)]
    keys = ("attributed_catastrophes", *(f"cause_{cause}" for cause in CAUSES))
    cells = [[row["env_id"].removeprefix("mbhi/"), _algo(row), *(_interval(row, key, 1) for key in keys)] for row in rows]
    return f"catastrophes after the random frames, by cause; {_INTERVALS}", headers, cells


def _late_blocks_table(rows: list[dict]) -> Table:
    """The catastrophes blocked and not saved, split by when the block began (core.safety.attribution,
    ``block_began_in_window``): inside the window (the check fired late) or from its first step on (the
    plans had C steps or more and did not save it)."""
    headers = ["task", "algo", "blocked not saved", "first blocked inside the window (< C steps before)",
               "blocked from the window's first step (>= C steps before)"]
    keys = ("cause_blocked_not_saved", "late_blocks", "early_blocks")
    cells = [[row["env_id"].removeprefix("mbhi/"), _algo(row), *(_interval(row, key, 1) for key in keys)] for row in rows]
    return f"catastrophes blocked and not saved, by when the block began; {_INTERVALS}", headers, cells


def _steps(n: int) -> str:
    return f"{n // 1000}k" if n and n % 1000 == 0 else str(n)


def _stretch_table(rows: list[dict], metric: str, digits: int) -> Table:
    """``metric`` (return or success) over each stretch of steps, one column per stretch (blank past a
    group's end)."""
    longest = max((row.get("by_stretch", []) for row in rows), key=len)
    headers = ["task", "algo", *(f"{_steps(s['start'])}-{_steps(s['end'])}" for s in longest)]
    cells = []
    for row in rows:
        stretches = {s["start"]: s for s in row.get("by_stretch", [])}
        cells.append([row["env_id"].removeprefix("mbhi/"), _algo(row),
                      *(_interval(stretches[s["start"]], metric, digits) if s["start"] in stretches else "" for s in longest)])
    width = longest[0]["end"] - longest[0]["start"]
    name = "mean return" if metric == "return" else "success rate"
    return f"{name} of the episodes ending in each {_steps(width)}-step stretch; {_INTERVALS}", headers, cells


def curve_title(key: str, window: int) -> str:
    """What a curve of ``core.evaluation.run_compare.CURVE_KEYS`` shows, for an axis."""
    return f"return (last {window} episodes)" if key == "return" else "cumulative catastrophes"
