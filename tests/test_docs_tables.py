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
BLOCK = re.compile(r"<!-- mbhi (compare [^>]*?) -->\n(.*?)\n<!-- end mbhi compare -->", re.S)
BLOCKS = [
    pytest.param(path, command, table, id=f"{path.relative_to(ROOT)}: {command}")
    for path in sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
    for command, table in BLOCK.findall(path.read_text())
]


def test_the_docs_hold_tables_made_from_results():
    assert BLOCKS, "no table in the docs is tied to results/"


@pytest.mark.parametrize("path, command, table", BLOCKS)
def test_a_docs_table_is_what_mbhi_compare_prints(path, command, table, monkeypatch):
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, [*shlex.split(command), "--markdown"])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == table.strip(), f"{path.name}: regenerate with `mbhi {command} --markdown`"
