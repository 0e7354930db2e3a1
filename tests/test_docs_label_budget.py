"""docs/results.md's "The overseer's time" table is what ``python -m benchmarks.label_budget table`` prints
from the records in results/label_budget, so the docs cannot drift from the data. The block reads

    <!-- benchmarks.label_budget table -->
    (the table)
    <!-- end benchmarks.label_budget table -->

``python -m tests.test_docs_label_budget`` writes it anew.
"""

import json
from pathlib import Path

from tests.support.doc_block import DocBlock
from benchmarks.label_budget import QUEUE_KEYS, STRATEGIES, TASKS, docs_table, labels_in, read_records

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results" / "label_budget"
BLOCK = DocBlock(ROOT / "docs" / "results.md", "benchmarks.label_budget table")


def test_the_overseers_time_table_is_regenerated_from_its_records():
    assert "## The overseer's time" in BLOCK.doc.read_text()
    (table,) = BLOCK.blocks()
    assert table == docs_table(RESULTS), "regenerate it: python -m benchmarks.label_budget table"


def test_every_record_names_its_task_strategy_and_budgets():
    folders = [path for path in sorted(RESULTS.iterdir()) if path.is_dir()]
    assert folders and {path.name for path in folders} <= set(TASKS.values())
    for folder in folders:
        for record in read_records(folder):
            assert record["task"] == folder.name and record["strategy"] in STRATEGIES
            budgets = [point["budget_minutes"] for point in record["points"]]
            assert budgets == sorted(budgets) and all(p["labels"] >= labels_in(p["budget_minutes"]) for p in record["points"])
            assert (ROOT / "docs" / "img" / f"label_budget_{folder.name}.png").is_file()


def test_the_table_has_a_row_per_task_strategy_and_budget(tmp_path):
    task = tmp_path / "PuckWorld-H"
    task.mkdir()
    point = dict(budget_minutes=2.0, labels=1210, minutes=2.017, actions=70, recall=0.5, false_alarm_rate=0.002)
    for seed, recall in ((0, 0.5), (1, 0.7)):
        record = dict(task="PuckWorld-H", strategy="queue", seed=seed, queue_actions=QUEUE_KEYS, points=[point | {"recall": recall}])
        (task / f"queue-{seed}.json").write_text(json.dumps(record))
    lines = docs_table(tmp_path).splitlines()
    assert lines[2] == "| PuckWorld-H | queue | 2.0 | 1210 | 70 | 0.600 (0.500) | 0.2% | — | — | 2 |"
    verdict = "- PuckWorld-H, queue: by the mean {}; by the riskiest member not measured"
    assert lines[-1] == verdict.format("not met up to 2.0 minutes")
    (task / "queue-1.json").write_text(json.dumps(dict(record, points=[point | {"recall": 0.99}])))
    (task / "queue-0.json").write_text(json.dumps(dict(record, seed=0, points=[point | {"recall": 0.98}])))
    assert docs_table(tmp_path).splitlines()[-1] == verdict.format("met from 2.0 minutes (within the aim's 18)")
    assert "*" not in docs_table(tmp_path)
    riskiest = dict(recall_riskiest=0.99, false_alarm_rate_riskiest=0.02)  # the riskiest member's reading: more false alarms
    (task / "queue-0.json").write_text(json.dumps(dict(record, seed=0, points=[point | {"recall": 0.98} | riskiest])))
    lines = docs_table(tmp_path).splitlines()
    assert lines[2] == "| PuckWorld-H | queue | 2.0 | 1210 | 70 | 0.985 (0.980) | 0.2% | 0.990 (0.990) | 2.0% | 2 |"
    assert lines[-1] == "- PuckWorld-H, queue: by the mean met from 2.0 minutes (within the aim's 18); by the riskiest member not met up to 2.0 minutes"
    earlier = {key: value for key, value in record.items() if key != "queue_actions"}  # counted before the one-key queue mode
    (task / "queue-1.json").write_text(json.dumps(dict(earlier, points=[point | {"recall": 0.99}])))
    lines = docs_table(tmp_path).splitlines()
    assert lines[2] == "| PuckWorld-H | queue | 2.0 | 1210 | 70* | 0.985 (0.980) | 0.2% | 0.990 (0.990) | 2.0% | 2 |"
    assert lines[4].startswith("\\* actions counted before the view's one-key queue mode")


if __name__ == "__main__":
    BLOCK.rewrite(docs_table(RESULTS))
