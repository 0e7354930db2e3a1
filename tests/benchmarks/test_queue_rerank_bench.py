"""benchmarks/queue_rerank.py: a new Blocker re-ranking the queue while overseers work, through `mbhi serve`."""

import pytest

import benchmarks.queue_rerank as queue_rerank
from benchmarks.throwaway_postgres import SERVER_URL_ENV

FIGURES = {
    "rerank_transitions", "rerank_insert_s", "rerank_first_ranking_s", "rerank_s", "rerank_queue_p50_ms_idle",
    "rerank_queue_p95_ms_idle", "rerank_queue_p50_ms_during", "rerank_queue_p95_ms_during",
    "rerank_queue_p95_during_over_idle", "rerank_label_p95_ms_idle", "rerank_label_p95_ms_during",
    "rerank_label_p95_during_over_idle", "rerank_requests_idle", "rerank_requests_during",
}


@pytest.mark.slow  # two Blocker jobs of the paper's sizes behind `mbhi serve`: about a minute
def test_measure_on_sqlite_at_a_small_scale(tmp_path, monkeypatch):
    monkeypatch.setattr(queue_rerank, "QUICK_TRANSITIONS", 20_000)
    monkeypatch.setattr(queue_rerank, "QUICK_IDLE_S", 3.0)
    result = queue_rerank.measure(f"sqlite:///{tmp_path / 'rerank.db'}", tmp_path / "data", quick=True)
    assert set(result) == FIGURES and result["rerank_transitions"] == 20_000
    assert result["rerank_s"] > 0 and result["rerank_requests_during"] > 0 and result["rerank_requests_idle"] > 0
    assert result["rerank_queue_p95_during_over_idle"] == round(
        result["rerank_queue_p95_ms_during"] / result["rerank_queue_p95_ms_idle"], 2)


def test_figures_say_why_postgresql_was_skipped(monkeypatch):
    monkeypatch.delenv(SERVER_URL_ENV, raising=False)
    monkeypatch.setattr("benchmarks.server.find_program", lambda name: None)
    monkeypatch.setattr(queue_rerank, "measure", lambda url, data_dir, quick: dict.fromkeys(FIGURES, 1.0))
    result = queue_rerank.figures(quick=True)
    assert set(result) == FIGURES | {"rerank_postgresql_skipped"} and "initdb" in result["rerank_postgresql_skipped"]

