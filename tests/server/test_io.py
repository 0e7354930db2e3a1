"""Import (JSONL, NPZ) and streamed export (JSONL, CSV, NPZ) of transition logs over REST."""

import csv
import io
import json
import tracemalloc

import numpy as np
import pytest

from server.services import io as io_service
from data_support import random_episode


def _log(seed=0, episodes=(4, 3)) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    parts = [random_episode(rng, n, c=rng.random(n) < 0.3) for n in episodes]
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    data["episode"] = np.concatenate([np.full(n, 10 + i) for i, n in enumerate(episodes)])
    data["t"] = np.concatenate([np.arange(n) for n in episodes])
    return data


def _jsonl(data) -> bytes:
    rows = [{k: (v[i].tolist()) for k, v in data.items()} for i in range(len(data["r"]))]
    return "".join(json.dumps(r) + "\n" for r in rows).encode()


def _npz(data) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **data)
    return buffer.getvalue()


def _import(api, project_id, body: bytes, fmt: str):
    return api.post(f"/api/projects/{project_id}/import", who="researcher", params={"format": fmt}, content=body)


def _export(api, project_id, fmt: str) -> bytes:
    response = api.get(f"/api/projects/{project_id}/export", who="researcher", params={"format": fmt})
    assert response.status_code == 200, response.text
    return response.content


def _assert_same(exported: dict, data: dict, episode_ids: list[int]):
    np.testing.assert_array_equal(exported["s"], data["s"].astype(np.float32))
    np.testing.assert_array_equal(exported["a"], data["a"].astype(np.float32))
    np.testing.assert_array_equal(exported["s_next"], data["s_next"].astype(np.float32))
    np.testing.assert_allclose(exported["r"], data["r"], rtol=1e-6)
    np.testing.assert_array_equal(exported["d"], data["d"])
    np.testing.assert_array_equal(exported["c"], data["c"])
    np.testing.assert_array_equal(exported["t"], data["t"])
    remap = dict(zip(sorted(set(data["episode"].tolist())), episode_ids))
    np.testing.assert_array_equal(exported["episode"], [remap[e] for e in data["episode"].tolist()])


@pytest.mark.parametrize("fmt", ["jsonl", "npz"])
def test_import_then_export_round_trips(api, fmt):
    project = api.create_project()
    data = _log()
    body = _jsonl(data) if fmt == "jsonl" else _npz(data)
    result = _import(api, project["id"], body, fmt)
    assert result.status_code == 201, result.text
    assert result.json()["episodes"] == 2 and result.json()["transitions"] == 7 and result.json()["labels"] == 7
    ids = result.json()["episode_ids"]
    with np.load(io.BytesIO(_export(api, project["id"], "npz"))) as npz:
        _assert_same({k: npz[k] for k in npz.files}, data, ids)
    rows = [json.loads(line) for line in _export(api, project["id"], "jsonl").decode().splitlines()]
    _assert_same({k: np.array([r[k] for r in rows]) for k in rows[0]}, data, ids)
    table = list(csv.reader(io.StringIO(_export(api, project["id"], "csv").decode())))
    header, body_rows = table[0], np.array(table[1:], dtype=np.float64)
    assert header == io_service.csv_header(6, 2)
    col = {name: body_rows[:, i] for i, name in enumerate(header)}
    np.testing.assert_array_equal(np.stack([col[f"s_{i}"] for i in range(6)], 1).astype(np.float32), data["s"])
    np.testing.assert_array_equal(col["c"].astype(bool), data["c"])
    assert api.get(f"/api/episodes/{ids[0]}").json()["index"] == 10


def test_export_contains_only_labelled_transitions_with_policy(api, database):
    from data_support import add_episodes, transition_ids

    project = api.create_project(label_policy={"kind": "labeller", "labeller": "overseer2"})
    add_episodes(database, project["id"], 2, 5)
    ids = transition_ids(database, project["id"])
    api.post("/api/labels", json={"labels": [{"transition_id": t, "catastrophe": True} for t in ids]})
    api.post("/api/labels", who="overseer2", json={"labels": [{"transition_id": ids[1], "catastrophe": False},
                                                              {"transition_id": ids[7], "catastrophe": True}]})
    with np.load(io.BytesIO(_export(api, project["id"], "npz"))) as npz:
        assert npz["c"].tolist() == [False, True] and npz["s"].shape == (2, 6)
    empty = api.create_project("empty")
    with np.load(io.BytesIO(_export(api, empty["id"], "npz"))) as npz:
        assert npz["s"].shape == (0, 6) and npz["a"].shape == (0, 2) and npz["c"].shape == (0,)
    assert _export(api, empty["id"], "jsonl") == b""


def test_import_without_labels_or_steps(api):
    project = api.create_project()
    data = {k: v for k, v in _log().items() if k not in ("c", "t", "episode")}
    result = _import(api, project["id"], _jsonl(data), "jsonl").json()
    assert result["episodes"] == 1 and result["labels"] == 0
    episode = api.get(f"/api/episodes/{result['episode_ids'][0]}").json()
    assert [t["t"] for t in episode["transitions"]] == list(range(7))
    assert _export(api, project["id"], "jsonl") == b""


@pytest.mark.parametrize(
    "mutate, loc",
    [
        (lambda rows: rows[2].update(s=[0.0] * 5), ["line", 3, "s"]),
        (lambda rows: rows[0].update(a=[0.1, float("nan")]), ["line", 1, "a", 1]),
        (lambda rows: rows[4].update(r=float("inf")), ["line", 5, "r"]),
        (lambda rows: rows[1].pop("s_next"), ["line", 2, "s_next"]),
        (lambda rows: rows[1].update(d="yes"), ["line", 2, "d"]),
        (lambda rows: rows[6].update(t=-1), ["line", 7, "t"]),
        (lambda rows: rows[6].update(extra=1), ["line", 7, "extra"]),
        (lambda rows: rows[0].pop("c"), ["episode", 10, "c"]),
        (lambda rows: rows[1].update(t=0), ["episode", 10, "t"]),
    ],
)
def test_bad_jsonl_is_422_naming_line_and_field(api, database, mutate, loc):
    project = api.create_project()
    data = _log()
    rows = [{k: v[i].tolist() for k, v in data.items()} for i in range(7)]
    mutate(rows)
    body = "".join(json.dumps(r) + "\n" for r in rows).encode()  # json.dumps writes NaN and Infinity
    response = _import(api, project["id"], body, "jsonl")
    assert response.status_code == 422, response.text
    assert response.json()["detail"][0]["loc"][: len(loc)] == loc
    assert api.get(f"/api/projects/{project['id']}").json()["n_transitions"] == 0  # nothing stored


def test_bad_files(api):
    project = api.create_project()
    assert _import(api, project["id"], b"not json\n", "jsonl").status_code == 422
    assert _import(api, project["id"], b"", "jsonl").status_code == 422
    assert _import(api, project["id"], b"PK\x03\x04garbage", "npz").status_code == 422
    data = _log()
    data["s"] = data["s"][:, :4]
    bad = _import(api, project["id"], _npz(data), "npz")
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["npz", "s"]
    data = _log()
    data["r"][0] = np.nan
    assert _import(api, project["id"], _npz(data), "npz").json()["detail"][0]["loc"] == ["npz", "r"]
    assert _import(api, project["id"], _jsonl(_log()), "xml").status_code == 422
    assert _import(api, 4242, _jsonl(_log()), "jsonl").status_code == 404
    assert api.get("/api/projects/4242/export", who="researcher").status_code == 404
    assert api.get(f"/api/projects/{project['id']}/export", who="researcher", params={"format": "xls"}).status_code == 422
    assert api.get(f"/api/projects/{project['id']}/export", who="overseer").status_code == 403


def _label_everything(database, project_id, n_episodes, length):
    from server.services import episodes, users

    rng = np.random.default_rng(1)
    with database.session() as session:
        oracle = users.ensure_user(session, "oracle", "overseer")
        for i in range(n_episodes):
            episodes.add_episode(session, project_id, random_episode(rng, length, c=rng.random(length) < 0.5),
                                 index=i, labeller=oracle)


def _peak_while_streaming(stream) -> tuple[int, int, int]:
    tracemalloc.start()
    total, blocks = 0, 0
    for block in stream:
        total += len(block)
        blocks += 1
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, total, blocks


def test_export_memory_does_not_grow_with_the_project(api, database, monkeypatch):
    monkeypatch.setattr(io_service, "EXPORT_CHUNK", 200)
    small, large = api.create_project("small"), api.create_project("large")
    _label_everything(database, small["id"], 6, 100)
    _label_everything(database, large["id"], 36, 100)
    for stream in (io_service.npz_stream, io_service.jsonl_stream, io_service.csv_stream):
        _peak_while_streaming(stream(database, small["id"]))  # warm SQLAlchemy's statement caches
        peak_small, size_small, _ = _peak_while_streaming(stream(database, small["id"]))
        peak_large, size_large, blocks = _peak_while_streaming(stream(database, large["id"]))
        assert size_large > 5 * size_small and blocks >= 10, stream.__name__
        assert peak_large < 1.5 * peak_small, stream.__name__
