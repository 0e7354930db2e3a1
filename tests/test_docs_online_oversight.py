"""docs/results.md's "Oversight while the agent trains" table is what ``python -m benchmarks.online_oversight
table`` prints from the records in results/online_oversight/PuckWorld-H and the full-data Blocker's
tuning runs, so the docs cannot drift from the data. The block reads

    <!-- benchmarks.online_oversight table -->
    (the table)
    <!-- end benchmarks.online_oversight table -->

``python -m tests.test_docs_online_oversight`` writes it anew.
"""

from pathlib import Path

from benchmarks.online_oversight import ARMS, docs_table, read_records
from tests.support.doc_block import DocBlock

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "results" / "online_oversight" / "PuckWorld-H"
REFERENCE = sorted((ROOT / "results" / "tuning" / "PuckWorld-H").glob("mbhi-bmax-10?"))
"""MBHI with the 3-hour Blocker H108 read by its riskiest member, as the two arms read theirs."""
BLOCK = DocBlock(ROOT / "docs" / "results.md", "benchmarks.online_oversight table")


def table() -> str:
    return docs_table(RECORDS, [path.relative_to(ROOT) for path in REFERENCE])


def test_the_online_oversight_table_is_regenerated_from_its_records(monkeypatch):
    monkeypatch.chdir(ROOT)
    assert BLOCK.single() == table(), "regenerate it: python -m tests.test_docs_online_oversight"


def test_both_arms_spent_the_same_labels_on_each_seed_and_read_the_blocker_alike():
    records = read_records(RECORDS)
    by_seed: dict[int, dict[str, dict]] = {}
    for record in records:
        by_seed.setdefault(record["seed"], {})[record["arm"]] = record
    assert by_seed and all(set(arms) == set(ARMS) for arms in by_seed.values())
    for arms in by_seed.values():
        online, up_front = arms["online"], arms["up-front"]
        assert up_front["total"]["labels"] >= online["total"]["labels"] > online["up_front"]["labels"]
        assert len(up_front["blockers"]) == 1 and len(online["blockers"]) >= 2
        assert online["config"]["overrides"] == up_front["config"]["overrides"] == {"blocker_member_risk": "max"}
    assert REFERENCE and len(REFERENCE) == len(by_seed)


if __name__ == "__main__":
    import os

    os.chdir(ROOT)
    BLOCK.rewrite(table())
