"""benchmarks/server.py: the REST figures, measured through uvicorn on loopback (quick mode), on both backends."""

import pytest

from benchmarks.server import figures
from benchmarks.throwaway_postgres import SERVER_URL_ENV, driver_missing, find_program

FIGURES = {
    "labels_per_s_single", "labels_per_s_batched", "queue_p95_ms_8_overseers", "queue_server_cpu_ms_per_pair",
    "queue_pair_cpu_over_floor", "queue_p95_ms_8_overseers_workers2",
}


@pytest.mark.slow  # half a minute of load; `mbhi bench --section server` runs the same code
def test_figures_quick():
    result = figures(quick=True)
    postgres = {f"{key}_postgresql" for key in FIGURES}
    if "postgresql_skipped" in result:  # this machine has no PostgreSQL: the bench says so
        assert find_program("initdb") is None or driver_missing()
        assert set(result) == FIGURES | {"postgresql_skipped"}
    else:
        assert set(result) == FIGURES | postgres
    numbers = {key: value for key, value in result.items() if key != "postgresql_skipped"}
    assert all(isinstance(v, float) and v > 0 for v in numbers.values())
    assert result["labels_per_s_batched"] > result["labels_per_s_single"]
    assert result["queue_pair_cpu_over_floor"] > 2  # a pair is two requests, each doing more than the index page


def test_figures_say_why_postgresql_was_skipped(monkeypatch):
    monkeypatch.delenv(SERVER_URL_ENV, raising=False)
    monkeypatch.setattr("benchmarks.server.find_program", lambda name: None)
    monkeypatch.setattr("benchmarks.server.measure", lambda database, data_dir, quick: dict.fromkeys(FIGURES, 1.0))
    result = figures(quick=True)
    assert set(result) == FIGURES | {"postgresql_skipped"} and "initdb" in result["postgresql_skipped"]
