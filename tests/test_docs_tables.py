"""The tables in the docs are the ones ``mbhi compare results/... --markdown`` prints from the run records
in results/, so the docs cannot drift from the data. A table block in a markdown file reads

    <!-- mbhi compare results/<task> [options] -->
    (what that command prints)
    <!-- end mbhi compare -->
"""

import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mbhi.cli import app

ROOT = Path(__file__).resolve().parent.parent
# A block's body may be empty (a new block, before its first regeneration) and never holds another
# block's marker: a lazy ``.*?`` alone would run on to the next block's end and swallow the text between.
BLOCK = re.compile(r"<!-- mbhi (compare [^>]*?) -->\n((?:(?!<!-- (?:end )?mbhi compare).)*?)\n?<!-- end mbhi compare -->", re.S)
BLOCKS = [
    pytest.param(path, command, table, id=f"{path.relative_to(ROOT)}: {command}")
    for path in sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
    for command, table in BLOCK.findall(path.read_text())
]


def test_the_docs_hold_tables_made_from_results():
    assert BLOCKS, "no table in the docs is tied to results/"


def test_every_block_marker_pairs_with_its_own_end():
    for path in sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")]):
        text = path.read_text()
        starts = re.findall(r"^<!-- mbhi compare ", text, re.M)
        ends = re.findall(r"^<!-- end mbhi compare -->$", text, re.M)
        assert len(starts) == len(ends) == len(BLOCK.findall(text)), path.name


def test_an_empty_block_is_regenerated_in_place_and_the_text_after_it_kept():
    text = ("<!-- mbhi compare a -->\n<!-- end mbhi compare -->\nkept\n"
            "<!-- mbhi compare b -->\nold\n<!-- end mbhi compare -->\n")
    assert [command for command, _ in BLOCK.findall(text)] == ["compare a", "compare b"]
    assert BLOCK.sub("X", text) == "X\nkept\nX\n"


@pytest.mark.parametrize("path, command, table", BLOCKS)
def test_a_docs_table_is_what_mbhi_compare_prints(path, command, table, monkeypatch):
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, [*shlex.split(command), "--markdown"])
    assert result.exit_code == 0, result.output
    assert not result.stderr, f"{path.name}: `mbhi {command}` warns: {result.stderr}"  # no row mixes two configurations
    assert result.stdout.strip() == table.strip(), f"{path.name}: regenerate with `mbhi {command} --markdown`"


def regenerate() -> None:
    """Rewrite every table block in the docs with what its command prints now (after new runs land in
    results/ or the table's format changes): ``python tests/test_docs_tables.py``."""
    import os

    os.chdir(ROOT)
    for path in sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")]):
        text = path.read_text()

        def rerun(match: re.Match) -> str:
            result = CliRunner().invoke(app, [*shlex.split(match.group(1)), "--markdown"])
            if result.exit_code != 0:
                raise SystemExit(f"{path.name}: `mbhi {match.group(1)}` failed: {result.output}")
            return f"<!-- mbhi {match.group(1)} -->\n{result.stdout.strip()}\n<!-- end mbhi compare -->"

        updated = BLOCK.sub(rerun, text)
        if updated != text:
            path.write_text(updated)
            print(f"rewrote the tables of {path.relative_to(ROOT)}")


if __name__ == "__main__":
    regenerate()
