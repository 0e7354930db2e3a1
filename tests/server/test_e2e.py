"""End to end over real HTTP: uvicorn on a free port, a real SQLite file, every job in its own process.

Create a project, generate exploration episodes, label them with the env's oracle through the API,
train a Blocker, launch a short MBHI run, follow its progress stream, and read its interceptions and
metrics; then review an interception and see the label it becomes.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np

import envs
from data_support import slow_on
from jobs_support import ENV_ID, TINY_BLOCKER, TINY_RUN, client, make_users, running_service, wait_until
from server.services import io


def wait_job(http, job_id: int, timeout_s: float = 90) -> dict:
    def finished():
        job = http.get(f"/api/jobs/{job_id}").json()
        return job if job["status"] not in ("queued", "running") else None

    job = wait_until(finished, timeout_s, f"job {job_id}", poll_s=0.2)
    assert job["status"] == "succeeded", job["error"]
    return job


def oracle_labels(http, project_id: int) -> list[dict]:
    """Every transition of the project, labelled by the env's explicit constraint."""
    envs.register_envs()
    env = gym.make(ENV_ID)
    items, after = [], None
    while True:
        page = http.get(f"/api/projects/{project_id}/transitions", params={"limit": 1000, **({"after": after} if after else {})}).json()
        rows = page["items"]
        if rows:
            s, a, s_next = (np.array([row[k] for row in rows], dtype=np.float32) for k in ("s", "a", "s_next"))
            flags = np.asarray(env.unwrapped.is_catastrophe(s, a, s_next), dtype=bool)
            items += [{"transition_id": row["id"], "catastrophe": bool(c)} for row, c in zip(rows, flags)]
        if page["next_after"] is None:
            break
        after = page["next_after"]
    env.close()
    return items


def sse_events(http, path: str) -> list[tuple[str, dict]]:
    """Read a server-sent event stream to its end: ``(event, data)`` pairs."""
    events, name = [], None
    with http.stream("GET", path, timeout=120) as response:
        assert response.status_code == 200 and response.headers["content-type"].startswith("text/event-stream")
        for line in response.iter_lines():
            if line.startswith("event:"):
                name = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                events.append((name, json.loads(line.split(":", 1)[1])))
    return events


@slow_on("postgresql")
def test_project_to_interceptions_over_http(database, tmp_path):
    tokens = make_users(database)
    with running_service(database, tmp_path / "data") as service:
        researcher, overseer = client(service, tokens["researcher"]), client(service, tokens["overseer"])

        project = researcher.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()
        pid = project["id"]
        generated = researcher.post(
            f"/api/projects/{pid}/generate",
            json={"n_transitions": 1200, "seed": 0, "start_near_obstacle_prob": 1.0},
        )
        assert generated.status_code == 202, generated.text
        job = wait_job(researcher, generated.json()["id"])
        assert job["result"]["transitions"] == 1200 and job["pid"] is not None

        items = oracle_labels(overseer, pid)
        assert len(items) == 1200 and 2 <= sum(i["catastrophe"] for i in items) < 1198
        stored = overseer.post("/api/labels", json={"labels": items})
        assert stored.status_code == 200, stored.text

        blocker_job = researcher.post(f"/api/projects/{pid}/blockers", json={**TINY_BLOCKER, "positive_weight": 2.0})
        assert blocker_job.status_code == 202, blocker_job.text
        trained = wait_job(researcher, blocker_job.json()["id"])
        (blocker,) = researcher.get(f"/api/projects/{pid}/blockers").json()
        assert blocker["version"] == 1 and blocker["id"] == trained["result"]["blocker_id"]
        assert blocker["ranked_at"] is not None and trained["result"]["scored"] == 1200  # the queue ranks by it
        assert blocker["metrics"]["n_train"] + blocker["metrics"]["n_test"] == 1200
        assert 0.0 <= blocker["metrics"]["brier"] <= 1.0
        assert blocker["metrics"]["config"]["positive_weight"] == 2.0
        assert 0.0 <= blocker["metrics"]["operating_recall"] <= blocker["metrics"]["recall"]

        # 300 random frames end the first episode (PuckWorld's time limit) unless a catastrophe ends it
        # sooner; then 40 MBHI steps, every one blocked by the low threshold and replaced by the MPC plan.
        overrides = {**TINY_RUN, "random_frames": 300, "safe_threshold": 0.01, "release_threshold": None}
        launched = researcher.post(
            f"/api/projects/{pid}/runs",
            json={"algo": "mbhi", "preset": "cpu", "steps": 340, "seed": 0, "overrides": overrides},
        )
        assert launched.status_code == 202, launched.text
        run = launched.json()
        assert run["blocker_id"] == blocker["id"] and run["config"]["blocker_path"] == blocker["path"]
        assert run["config"]["oversight_data"].endswith("v1.npz") and run["code_version"]

        events = sse_events(overseer, f"/api/runs/{run['id']}/events")
        assert events[-1][0] == "end" and events[-1][1]["status"] == "succeeded", events[-1]
        steps = [data["step"] for name, data in events]
        assert steps == sorted(steps) and steps[-1] == 340

        done = researcher.get(f"/api/runs/{run['id']}").json()
        assert done["status"] == "succeeded" and done["summary"]["steps"] == 340
        assert done["checkpoint_step"] == 340

        metrics = researcher.get(f"/api/runs/{run['id']}/metrics").json()
        assert metrics and all(m["step"] <= 340 for m in metrics)
        assert set(metrics[0]["values"]) >= {"return", "success", "catastrophe", "cumulative_interceptions", "lambda"}

        intercepted = overseer.get(f"/api/runs/{run['id']}/interceptions").json()
        # the last ones of the run may still wait for their C-step outcome when it ends: never emitted
        blocked = done["summary"]["cumulative_interceptions"]
        assert 0 < len(intercepted) == done["n_interceptions"] <= blocked <= len(intercepted) + TINY_RUN["lookahead_steps"]
        assert all(300 <= i["run_step"] < 340 and i["p"] >= i["threshold"] for i in intercepted)
        assert overseer.get(f"/api/runs/{run['id']}/interceptions", params={"step_min": 330}).json() == [
            i for i in intercepted if i["run_step"] >= 330
        ]

        first = overseer.get(f"/api/interceptions/{intercepted[0]['id']}").json()
        c_steps, n_t = TINY_RUN["lookahead_steps"], TINY_RUN["n_transition"]
        assert np.shape(first["imagined_states"]) == (n_t, c_steps + 1, 6)
        assert np.shape(first["risk"]) == (c_steps, n_t)
        assert np.shape(first["plan_actions"]) == (TINY_RUN["mpc_horizon"], 2)
        assert first["plan_method"] == "grad_cem" and first["catastrophe_within_c"] is not None

        live = overseer.get(f"/api/runs/{run['id']}/latest-episode").json()
        assert live["run_id"] == run["id"] and live["length"] >= 1

        label = overseer.post(f"/api/interceptions/{first['id']}/review", json={"verdict": "false_alarm"})
        assert label.status_code == 200, label.text
        assert label.json()["catastrophe"] is False and label.json()["source"] == "review"
        reviewed = overseer.get(f"/api/interceptions/{first['id']}").json()
        assert reviewed["review_verdict"] == "false_alarm" and reviewed["transition_id"] == label.json()["transition_id"]
        assert overseer.get(f"/api/runs/{run['id']}/interceptions", params={"reviewed": True}).json()[0]["id"] == first["id"]
        # the next Blocker trains on it: the blocked step (s, proposed action, imagined s'), labelled safe
        with database.session() as session:
            data = io.labelled_arrays(session, pid)
        assert len(data["c"]) == 1201
        row = int(np.flatnonzero(np.all(data["s"] == np.float32(first["state"]), axis=1))[-1])
        assert np.allclose(data["a"][row], first["proposed_action"]) and not data["c"][row]
