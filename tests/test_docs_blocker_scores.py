"""The Blocker score tables in docs/results.md and results/blockers/*/README.md are what ``mbhi
blocker-eval`` printed into the records beside them: a table row that names a Blocker (`` `NAME` `` in its
first cell) with records ``results/blockers/<task>/NAME-mean.txt`` and ``NAME-max.txt`` ends in four
cells, recall and false alarms at the operating threshold read by the members' mean, then by the
riskiest member, and they must be the records' figures as the tables round them (within half a unit of
the table's last digit and of the record's: the records print four decimals, so 0.9845 may be 0.984)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BLOCKERS = ROOT / "results" / "blockers"
DOCS = [ROOT / "docs" / "results.md", *sorted(BLOCKERS.glob("*/README.md"))]


def _scores(record: Path) -> dict[str, float]:
    """The ``key: value`` lines of a ``blocker-eval`` record (its first line is the command, the second
    the data's counts)."""
    lines = record.read_text().splitlines()
    assert lines[0].startswith("$ mbhi blocker-eval "), f"{record} does not open with its command"
    return {key.strip(): float(value) for key, value in (line.split(":") for line in lines[2:])}


def _records() -> dict[str, Path]:
    """Each scored Blocker's name and the folder of its records."""
    return {path.name.removesuffix("-mean.txt"): path.parent for path in BLOCKERS.glob("*/*-mean.txt")}


def _rows() -> list[tuple[Path, str, list[str]]]:
    records, rows = _records(), []
    for doc in DOCS:
        for line in doc.read_text().splitlines():
            if line.startswith("| `"):
                cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
                name = cells[0].split("`")[1]
                if name in records:
                    rows.append((doc, name, cells))
    return rows


def test_the_docs_tables_name_scored_blockers():
    named = {name for _, name, _ in _rows()}
    assert {"R11", "R108", "R600", "AL180", "ALT180", "ABT180", "H108", "HT108", "L108"} <= named


@pytest.mark.parametrize("doc, name, cells", _rows(), ids=lambda value: value if isinstance(value, str) else None)
def test_a_blocker_row_is_what_its_records_say(doc, name, cells):
    folder = _records()[name]
    recorded = []
    for reading in ("mean", "max"):
        scores = _scores(folder / f"{name}-{reading}.txt")
        recorded += [scores["operating_recall"], scores["operating_false_alarm_rate"]]
    for cell, value in zip(cells[-4:], recorded):
        percent = cell.endswith("%")
        shown = float(cell.removesuffix("%")) / (100 if percent else 1)
        decimals = len(cell.removesuffix("%").split(".")[1]) + (2 if percent else 0)
        assert abs(shown - value) <= 0.5 * 10 ** -decimals + 0.5e-4 + 1e-12, (
            f"{doc.relative_to(ROOT)}: {name}'s {cell} departs from its record's {value}")
