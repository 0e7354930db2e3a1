"""server/bench.py: the REST figures, measured through uvicorn on loopback (quick mode)."""

from server.bench import figures


def test_figures_quick():
    result = figures(quick=True)
    assert set(result) == {"labels_per_s_single", "labels_per_s_batched", "queue_p95_ms_8_overseers"}
    assert all(isinstance(v, float) and v > 0 for v in result.values())
    assert result["labels_per_s_batched"] > result["labels_per_s_single"]
