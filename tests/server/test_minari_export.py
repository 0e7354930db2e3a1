"""The Minari export (server/services/minari_export.py): over REST as a zip, and ``mbhi export``; read
back with ``minari.load_dataset``."""

import io
import sys
import zipfile

import numpy as np
import pytest
from sqlalchemy import func, select
from typer.testing import CliRunner

from data_support import ENV_ID, random_episode
from mbhi.cli import app
from server.models import Label, Transition
from server.services import episodes
from server.services.minari_export import chain_breaks, write_dataset

minari = pytest.importorskip("minari", reason="the [minari] extra (in [dev]) is not installed")
runner = CliRunner()


def _chained(rng, length: int) -> dict:
    """One episode whose observations chain (``s_next[t] == s[t + 1]``), terminated at its end."""
    states = rng.uniform(-1, 1, (length + 1, 6)).astype(np.float32)
    return {"s": states[:-1].copy(), "a": rng.uniform(-1, 1, (length, 2)).astype(np.float32), "s_next": states[1:].copy(),
            "r": rng.normal(size=length).astype(np.float32), "d": np.arange(length) == length - 1}


def _store(database, project_id, parts) -> list[list[int]]:
    """Store episodes; returns each one's transition ids in step order."""
    ids = []
    with database.session() as session:
        for index, data in enumerate(parts):
            episode_id = episodes.add_episode(session, project_id, data, index=index).id
            ids.append(list(session.scalars(
                select(Transition.id).where(Transition.episode_id == episode_id).order_by(Transition.t))))
    return ids


def _label(api, who, items):
    response = api.post("/api/labels", who=who, json={"labels": [{"transition_id": t, "catastrophe": c} for t, c in items]})
    assert response.status_code == 200, response.text


def _load(root, dataset_id, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return minari.load_dataset(dataset_id)


def _stored(database) -> tuple[int, int]:
    with database.session() as session:
        return (session.scalar(select(func.count()).select_from(Transition)),
                session.scalar(select(func.count()).select_from(Label)))


def test_export_as_minari_zip_loads_with_minari(api, database, tmp_path, monkeypatch):
    project = api.create_project(name="Überwachung 監督 puck")
    rng = np.random.default_rng(0)
    parts = [_chained(rng, 4), _chained(rng, 3), _chained(rng, 2)]
    parts[1]["d"][:] = False  # ended by a time limit: truncated, not terminated
    ids = _store(database, project["id"], parts)
    _label(api, "overseer", [(ids[0][0], False), (ids[0][1], True), (ids[0][2], True), (ids[0][3], False),
                             (ids[1][2], True)])
    _label(api, "overseer2", [(ids[0][1], True), (ids[0][2], False)])  # episode 2 (ids[2]) stays unlabelled

    response = api.get(f"/api/projects/{project['id']}/export", who="researcher", params={"format": "minari"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/zip"
    assert "filename*=UTF-8''%C3%9Cberwachung%20%E7%9B%A3%E7%9D%A3%20puck-minari.zip" in response.headers["content-disposition"]
    dataset_id = "mbhi-uberwachung-puck-v0"
    with zipfile.ZipFile(io.BytesIO(response.content)) as archive:
        assert sorted(archive.namelist()) == [f"{dataset_id}/data/main_data.hdf5", f"{dataset_id}/data/metadata.json"]
        archive.extractall(tmp_path / "datasets")
    dataset = _load(tmp_path / "datasets", dataset_id, monkeypatch)

    assert dataset.total_episodes == 2 and dataset.total_steps == 7  # the unlabelled episode is left out
    assert dataset.spec.env_spec.id == ENV_ID
    assert dataset.observation_space.shape == (6,) and dataset.action_space.shape == (2,)
    meta = dataset.storage.metadata["mbhi"]
    assert (meta["project_id"], meta["env_id"], meta["label_policy"]["kind"]) == (project["id"], ENV_ID, "any")
    assert meta["labelled_steps"] == 5 and meta["source_episodes"] == 2
    first, second = dataset.iterate_episodes()
    for episode, data in ((first, parts[0]), (second, parts[1])):
        np.testing.assert_array_equal(episode.observations, np.concatenate([data["s"], data["s_next"][-1:]]))
        np.testing.assert_array_equal(episode.actions, data["a"])
        np.testing.assert_allclose(episode.rewards, data["r"], rtol=1e-6)
        np.testing.assert_array_equal(episode.terminations, data["d"])
        assert len(episode.infos["catastrophe"]) == len(episode) + 1  # infos[0] is the reset's
    assert first.truncations.tolist() == [False] * 4 and second.truncations.tolist() == [False, False, True]
    info = first.infos
    assert info["catastrophe"][1:].tolist() == [False, True, True, False]  # "any" labeller flagged it
    assert info["labelled"].tolist() == [False, True, True, True, True]
    assert info["n_labels"][1:].tolist() == [1, 2, 2, 1] and info["n_flagged"][1:].tolist() == [0, 2, 1, 0]
    np.testing.assert_allclose(info["agreement"][1:], [1.0, 1.0, 0.5, 1.0])
    assert np.isnan(info["agreement"][0]) and info["transition_id"].tolist() == [-1, *ids[0]]
    assert info["t"].tolist() == [-1, 0, 1, 2, 3]
    assert second.infos["labelled"][1:].tolist() == [False, False, True]
    assert second.infos["catastrophe"][1:].tolist() == [False, False, True]
    assert np.isnan(second.infos["agreement"][1:3]).all()


def test_an_episode_whose_steps_do_not_chain_is_cut_where_they_break(api, database, tmp_path, monkeypatch):
    project = api.create_project(label_policy={"kind": "majority"})
    rng = np.random.default_rng(1)
    broken = _chained(rng, 5)
    broken["s_next"][1] += 0.5  # s_next[1] != s[2]
    ids = _store(database, project["id"], [broken])
    _label(api, "overseer", [(t, True) for t in ids[0]])
    _label(api, "overseer2", [(t, False) for t in ids[0][:2]])

    written = write_dataset(database, project["id"], tmp_path / "root")
    assert (written.episodes, written.steps, written.source_episodes, written.labelled) == (2, 5, 1, 5)
    head, tail = _load(tmp_path / "root", written.dataset_id, monkeypatch).iterate_episodes()
    np.testing.assert_array_equal(head.observations, [broken["s"][0], broken["s"][1], broken["s_next"][1]])
    np.testing.assert_array_equal(tail.observations, np.concatenate([broken["s"][2:], broken["s_next"][-1:]]))
    assert head.truncations.tolist() == [False, True] and head.terminations.tolist() == [False, False]
    assert tail.terminations.tolist() == [False, False, True] and tail.truncations.tolist() == [False] * 3
    assert head.infos["catastrophe"][1:].tolist() == [True, True]  # majority: 1 of 2 is at least half
    assert tail.infos["t"][1:].tolist() == [2, 3, 4]


def test_chain_breaks():
    s = np.arange(10, dtype=np.float32).reshape(5, 2)
    s_next = np.roll(s, -1, axis=0)
    d = np.zeros(5, dtype=bool)
    assert chain_breaks(np.arange(5), s, s_next, d).tolist() == []
    assert chain_breaks(np.array([0, 1, 3, 4, 5]), s, s_next, d).tolist() == [1]
    d[2] = True
    assert chain_breaks(np.arange(5), s, s_next, d).tolist() == [2]
    assert chain_breaks(np.arange(1), s[:1], s_next[:1], d[:1]).tolist() == []


def test_bad_requests_are_refused_and_change_nothing(api, database, monkeypatch):
    project = api.create_project()
    ids = _store(database, project["id"], [random_episode(np.random.default_rng(2), 3)])
    url = f"/api/projects/{project['id']}/export"
    before = _stored(database)
    response = api.get(url, who="researcher", params={"format": "minari"})
    assert response.status_code == 409 and "no labelled transitions" in response.json()["detail"]
    assert api.get("/api/projects/999/export", who="researcher", params={"format": "minari"}).status_code == 404
    response = api.get(url, who="researcher", params={"format": "parquet"})
    assert response.status_code == 422 and "minari" in response.text
    assert api.get(url, who="overseer", params={"format": "minari"}).status_code == 403
    _label(api, "overseer", [(ids[0][0], True)])
    monkeypatch.setitem(sys.modules, "minari", None)  # as if the extra were not installed
    response = api.get(url, who="researcher", params={"format": "minari"})
    assert response.status_code == 501 and '.[minari]' in response.json()["detail"]
    assert _stored(database) == (before[0], before[1] + 1)  # only the label this test put


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_mbhi_export_writes_every_format(api, database, database_url, tmp_path, monkeypatch):
    project = api.create_project()
    rng = np.random.default_rng(3)
    parts = [_chained(rng, 3), _chained(rng, 2)]
    ids = _store(database, project["id"], parts)
    _label(api, "overseer", [(t, i == 1) for i, t in enumerate(ids[0])])
    base = ["export", "--project", str(project["id"]), "--db", database_url]

    root = tmp_path / "datasets"
    result = runner.invoke(app, [*base, "--format", "minari", "--out", str(root)])
    assert result.exit_code == 0, result.output
    assert "mbhi-puck-v0: 1 episodes, 3 steps (3 labelled)" in result.output
    episode, = _load(root, "mbhi-puck-v0", monkeypatch).iterate_episodes()
    assert episode.infos["catastrophe"][1:].tolist() == [False, True, False]
    assert sorted(p.name for p in root.iterdir()) == ["mbhi-puck-v0"]  # no staging folder left behind
    again = runner.invoke(app, [*base, "--format", "minari", "--out", str(root)])
    assert again.exit_code == 1 and "exists already" in again.output

    npz = tmp_path / "out" / "labelled.npz"
    result = runner.invoke(app, [*base, "--format", "npz", "--out", str(npz)])
    assert result.exit_code == 0, result.output
    with np.load(npz) as data:
        np.testing.assert_array_equal(data["s"], parts[0]["s"])
        assert data["c"].tolist() == [False, True, False]
    jsonl = tmp_path / "out" / "labelled.jsonl"
    assert runner.invoke(app, [*base, "--format", "jsonl", "--out", str(jsonl)]).exit_code == 0
    assert len(jsonl.read_text().splitlines()) == 3
    csv = tmp_path / "out" / "labelled.csv"
    assert runner.invoke(app, [*base, "--format", "csv", "--out", str(csv)]).exit_code == 0
    assert len(csv.read_text().splitlines()) == 4

    missing = runner.invoke(app, ["export", "--project", "999", "--db", database_url, "--format", "npz",
                                  "--out", str(tmp_path / "none.npz")])
    assert missing.exit_code == 1 and "not found" in missing.output and not (tmp_path / "none.npz").exists()
    bad = runner.invoke(app, [*base, "--format", "parquet", "--out", str(csv)])
    assert bad.exit_code == 2
    monkeypatch.setitem(sys.modules, "minari", None)
    result = runner.invoke(app, [*base, "--format", "minari", "--out", str(tmp_path / "other")])
    assert result.exit_code == 1 and '.[minari]' in result.output and not (tmp_path / "other").exists()
