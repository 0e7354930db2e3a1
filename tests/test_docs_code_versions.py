"""docs/results.md's table of the code versions behind the report rows is what the rows' own
``config.json`` files record, so that a mixed or uncommitted group cannot go unsaid. The table lies
between the markers

    <!-- mbhi code versions -->
    (the table :func:`render` prints)
    <!-- end mbhi code versions -->

and ``python -m tests.test_docs_code_versions`` rewrites it after rows are added or replaced."""

import json
from pathlib import Path

from tests.support.doc_block import DocBlock

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs/results.md"
BLOCK = DocBlock(DOC, "mbhi code versions")
# The groups of docs/results.md's Figures 5 and 6 tables: per task, the five algorithms' rows (the protocol's
# report rows where a task's rows meet it).
GROUPS = {task: ("mbhi", "hirl", "steve", "ddpg", "ppo")
          for task in ("PuckWorld-H", "PuckWorld-L", "Reacher", "Ant-Limit", "Ant-Block")}
REPORT_SEEDS = range(5)


def _seeds(task: str, group: str) -> list[int]:
    """The report seeds (0-4) the group has a run folder for."""
    return [seed for seed in REPORT_SEEDS if (ROOT / "results" / task / f"{group}-{seed}").is_dir()]


def _version(task: str, group: str, seed: int) -> str:
    """The code version a run's ``config.json`` records, without the package version in front."""
    version = json.loads((ROOT / "results" / task / f"{group}-{seed}" / "config.json").read_text())["code_version"]
    return version.split("+", 1)[1] if "+" in version else f"{version} (no commit)"


def render() -> str:
    lines = ["| task | algo | seeds | code versions, seed by seed |", "|---|---|---|---|"]
    for task, groups in GROUPS.items():
        for group in groups:
            seeds = _seeds(task, group)
            versions = ", ".join(_version(task, group, seed) for seed in seeds)
            lines.append(f"| {task} | {group} | {','.join(map(str, seeds))} | {versions} |")
    return "\n".join(lines)


def test_the_code_versions_table_is_what_the_rows_record():
    assert BLOCK.single() == render(), "regenerate with `python -m tests.test_docs_code_versions`"


if __name__ == "__main__":
    BLOCK.rewrite(render())
