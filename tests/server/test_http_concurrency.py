"""Eight overseers labelling 200 transitions each at once, through real HTTP (uvicorn in its own
process, a real SQLite file): every label stored exactly once, none lost, no "database is locked"."""

import threading

import httpx
from sqlalchemy import func, select

from server.models import Label
from server.services import users
from data_support import add_episodes, live_server, slow_on, transition_ids

N_CLIENTS, N_LABELS, N_REPEATS = 8, 200, 25


def _verdict(k: int, tid: int) -> bool:
    return (tid + k) % 3 == 0


@slow_on("postgresql")
def test_eight_overseers_label_at_once(database, tmp_path):
    from server.schemas import ProjectCreate
    from server.services import projects

    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="busy", env_id="mbhi/PuckWorld-L-v0"))
        created = [users.create_user(session, f"o{k}", "overseer") for k in range(N_CLIENTS)]
    add_episodes(database, project.id, 5, N_LABELS // 5)
    ids = transition_ids(database, project.id)
    assert len(ids) == N_LABELS
    barrier = threading.Barrier(N_CLIENTS)
    failures: list[str] = []

    def overseer(k: int, token: str, url: str) -> None:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=120) as client:
            barrier.wait()
            for tid in ids + ids[:N_REPEATS]:  # the repeats must not double anything
                response = client.put(f"/api/transitions/{tid}/label", json={"catastrophe": _verdict(k, tid)})
                if response.status_code != 200 or "locked" in response.text:
                    failures.append(f"{k} {tid} {response.status_code} {response.text[:200]}")

    with live_server(database.url, tmp_path / "data", tmp_path / "server.log") as (url, _):
        threads = [threading.Thread(target=overseer, args=(k, c.token, url)) for k, c in enumerate(created)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    assert failures == []
    assert "locked" not in (tmp_path / "server.log").read_text()
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Label)) == N_CLIENTS * N_LABELS
        stored = session.execute(select(Label.user_id, Label.transition_id, Label.catastrophe)).all()
    by_user = {c.user.id: k for k, c in enumerate(created)}
    assert len({(u, t) for u, t, _ in stored}) == N_CLIENTS * N_LABELS
    assert all(c == _verdict(by_user[u], t) for u, t, c in stored)


def test_eight_overseers_asking_the_queue_at_once_get_disjoint_items(database, tmp_path):
    from server.schemas import ProjectCreate
    from server.services import projects

    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="queue", env_id="mbhi/PuckWorld-L-v0"))
        created = [users.create_user(session, f"q{k}", "overseer") for k in range(N_CLIENTS)]
    add_episodes(database, project.id, 4, 50)
    barrier = threading.Barrier(N_CLIENTS)
    got: dict[int, list[list[int]]] = {k: [] for k in range(N_CLIENTS)}

    def overseer(k: int, token: str, url: str) -> None:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=120) as client:
            barrier.wait()
            for _ in range(2):  # asking twice renews the same locks
                response = client.post(f"/api/projects/{project.id}/queue", params={"n": 10})
                got[k].append([item["transition"]["id"] for item in response.json()] if response.status_code == 200 else [])

    with live_server(database.url, tmp_path / "data", tmp_path / "server.log") as (url, _):
        threads = [threading.Thread(target=overseer, args=(k, c.token, url)) for k, c in enumerate(created)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    firsts = [calls[0] for calls in got.values()]
    assert all(len(ids) == 10 for ids in firsts)
    assert len({tid for ids in firsts for tid in ids}) == 10 * N_CLIENTS  # no transition shown to two
    assert all(calls[0] == calls[1] for calls in got.values())
