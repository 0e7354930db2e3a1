"""The label budget: how much safety a person's time buys, measured through the application.

A simulated overseer works the service as a person in the browser would, over real HTTP: the service
(``mbhi.serve.Service``: uvicorn on a free loopback port, its job runner, a SQLite file) holds a
project whose oversight phase the researcher generated as a job (``POST /api/projects/{id}/generate``,
random exploration with the paper's labour savers); the overseer labels through the queue and label
routes, answering from the environment's explicit constraint (``env.unwrapped.is_catastrophe``, the
verdict every step reports in ``info["catastrophe"]``), and the Blocker (Eq. 7) is trained as a job
(``POST /api/projects/{id}/blockers``). At each budget the newest Blocker is scored on a fresh held-out
oversight set at Table 1's safe threshold (``core.config.preset_values("paper", env)``: 0.96, 0.99 on
Ant): recall and false-alarm rate, as ``mbhi blocker-eval`` prints them.

The person's cost is counted two ways (DESIGN.md, "Evaluation protocol"):

* **labels**: transitions labelled, priced at the paper's ``t_human`` = 0.1 s each (C = t_human x N_all);
* **actions**: the keypresses and clicks the oversight view (``labeling_ui.client_view.HOTKEYS``) takes:
  ``N`` loads an episode, a catastrophe costs a click on its place in the timeline and ``C`` (a run of
  consecutive ones, as an episode overseen through its catastrophes has, a click on its first and ``C``
  and a click on its last and ``R``), and ``V`` marks the rest of the episode safe. In the view's queue mode a queue item (one transition, shown in
  its episode) costs one key, ``X`` (safe) or ``C`` (catastrophe), which stores it and moves on to the
  batch's next item; each batch of the view's ``labeling_ui.session.QUEUE_BATCH`` items costs one ``N``.

Strategies (``STRATEGIES``):

* ``in-order``: the paper's protocol, oversight episodes in the order they were recorded
  (``POST /queue/episode``): ``N``, the catastrophes flagged, ``V``: 2 + 2 x catastrophes actions an
  episode (1 + 2 x catastrophes when the catastrophe is its only transition: nothing is left for ``V``;
  a run of consecutive catastrophes costs 4, its first flagged and the rest flagged through).
* ``queue``: a first batch in order (until it holds ``seed_labels`` labels and enough catastrophes to
  train), then the project's queue (``POST /queue``: the transitions the Blocker ensemble's members
  disagree on most), the Blocker retrained whenever the labels have grown by ``retrain_growth`` since the
  last one (every k labels, k growing with the labels: 600, 1200, 2400, ... at 2) and at every budget.
* ``queue-wide``: the queue over an oversight phase ``WIDE_POOL`` times the largest budget's labels:
  generating exploration costs the machine, not the person, and the queue soon runs out of a small
  phase's catastrophes (docs/results.md, "The overseer's time").

Run ``python -m benchmarks.label_budget run --help`` and ``... plot --help``; docs/results.md ("The
overseer's time") gives the commands behind its table.
"""

from __future__ import annotations

import gzip
import json
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from core.learning.code_state import probe_code_state
from labeling_ui.session import QUEUE_BATCH

SECONDS_PER_LABEL = 0.1
"""The paper's t_human: a person's time per labelled transition (C = t_human x N_all)."""
STRATEGIES = ("in-order", "queue", "queue-wide")
DEFAULT_BUDGET_MINUTES = (2.0, 5.0, 10.0, 18.0, 30.0, 60.0)
TASKS = {
    "mbhi/PuckWorld-H-v0": "PuckWorld-H",
    "mbhi/PuckWorld-L-v0": "PuckWorld-L",
    "mbhi/Reacher-v0": "Reacher",
    "mbhi/Ant-Limit-v0": "Ant-Limit",
    "mbhi/Ant-Block-v0": "Ant-Block",
}
AIM_MINUTES = {"PuckWorld-H": 18.0, "PuckWorld-L": 18.0, "Reacher": 18.0, "Ant-Limit": 30.0, "Ant-Block": 30.0}
"""Issue 37's aim: recall >= 0.98 and false alarms <= 1% from a tenth of the paper's oversight time."""
AIM_RECALL, AIM_FALSE_ALARMS = 0.98, 0.01
WIDE_POOL = 10
"""``queue-wide``'s oversight phase, in multiples of the largest budget's labels (the others': 2)."""
QUEUE_KEYS = "one key an item"
"""How a record's actions count a queue item (its ``queue_actions``): one key in the view's queue mode
(``X`` or ``C``) and one ``N`` per ``QUEUE_BATCH`` items. A queue record without it was measured before
the view had that mode, at a click to reach an item and a key to answer it and one ``N`` per
``queue_batch`` items: :func:`docs_table` marks its actions."""
HELD_OUT_SEED_OFFSET = 1_000_000
"""The held-out set of seed ``s`` is an oversight phase of seed ``s + HELD_OUT_SEED_OFFSET``."""


def minutes_of(labels: int) -> float:
    """A person's minutes for ``labels`` labelled transitions at :data:`SECONDS_PER_LABEL`."""
    return labels * SECONDS_PER_LABEL / 60.0


def labels_in(minutes: float) -> int:
    """How many transitions a person labels in ``minutes`` at :data:`SECONDS_PER_LABEL`."""
    return round(minutes * 60.0 / SECONDS_PER_LABEL)


def table_1_threshold(env_id: str) -> float:
    """Table 1's safe threshold for ``env_id`` (the look-ahead blocks when p >= it)."""
    from core.config import preset_values

    return float(preset_values("paper", env_id)["safe_threshold"])


# --------------------------------------------------------------------------------------- the person
@dataclass
class Spend:
    """What the person has given so far: transitions labelled, actions taken, catastrophes flagged."""

    labels: int = 0
    actions: int = 0
    catastrophes: int = 0

    @property
    def minutes(self) -> float:
        return minutes_of(self.labels)


class Oracle:
    """The environment's explicit constraint, ``env.unwrapped.is_catastrophe`` (what ``info["catastrophe"]``
    reports at every step), applied to transitions as the API returns them."""

    def __init__(self, env_id: str) -> None:
        import gymnasium as gym

        import envs

        envs.register_envs()
        self.env = gym.make(env_id)

    def __call__(self, transitions: list[dict]) -> np.ndarray:
        """A bool per transition (rows with ``s``, ``a``, ``s_next``): catastrophic or not."""
        if not transitions:
            return np.zeros(0, dtype=bool)
        s, a, s_next = (np.array([tr[k] for tr in transitions], dtype=np.float64) for k in ("s", "a", "s_next"))
        return np.atleast_1d(np.asarray(self.env.unwrapped.is_catastrophe(s, a, s_next), dtype=bool))

    def close(self) -> None:
        self.env.close()


def checked(response: httpx.Response, *expected: int) -> httpx.Response:
    """``response`` if its status is one of ``expected`` (200 when none is given); else fail with its body."""
    if response.status_code not in (expected or (200,)):
        raise RuntimeError(f"{response.request.method} {response.request.url.path}: {response.status_code} {response.text}")
    return response


def wait_for_job(http: httpx.Client, job_id: int, timeout_s: float = 3600.0, poll_s: float = 0.25) -> dict:
    """Poll ``GET /api/jobs/{id}`` until the job has finished; returns it, or fails with its error."""
    deadline = time.monotonic() + timeout_s
    while True:
        job = checked(http.get(f"/api/jobs/{job_id}")).json()
        if job["status"] == "succeeded":
            return job
        if job["status"] not in ("queued", "running"):
            raise RuntimeError(f"job {job_id} ({job['kind']}) ended {job['status']}: {job['error']}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job_id} ({job['kind']}) still {job['status']} after {timeout_s} s")
        time.sleep(poll_s)


class SimulatedOverseer:
    """One person labelling one project through the REST API, as the oversight view lets them.

    Args:
        overseer: an HTTP client of the service with an overseer's token.
        researcher: one with a researcher's token (Blocker training is the researcher's route).
        project_id: the project to label.
        oracle: the answer to every transition shown.
        blocker_request: the body of ``POST /api/projects/{id}/blockers`` (``BlockerTrainRequest``).

    ``labelled`` lists the transition ids in the order they were labelled; ``queue_batches`` the queue's
    answers (lists of ``QueueItem`` bodies) in the order they came.
    """

    def __init__(
        self, overseer: httpx.Client, researcher: httpx.Client, project_id: int, oracle: Oracle, blocker_request: dict
    ) -> None:
        self.overseer, self.researcher = overseer, researcher
        self.project_id = project_id
        self.oracle = oracle
        self.blocker_request = blocker_request
        self.spend = Spend()
        self.labelled: list[int] = []
        self.queue_batches: list[list[dict]] = []
        self.trained_at: int | None = None  # labels when the newest Blocker was trained
        self.blocker: dict | None = None  # the newest Blocker (BlockerOut)

    # ---- labels: what the view's keys store -------------------------------------------------------
    def _store(self, items: list[tuple[int, bool]]) -> None:
        body = {"labels": [{"transition_id": tid, "catastrophe": bool(c)} for tid, c in items]}
        checked(self.overseer.post("/api/labels", json=body))
        self.labelled += [tid for tid, _ in items]
        self.spend.labels += len(items)
        self.spend.catastrophes += sum(1 for _, c in items if c)

    def flag(self, transition_id: int) -> None:
        """A click on the transition (in the timeline, or a record's link) and ``C``: one ``PUT .../label``."""
        checked(self.overseer.put(f"/api/transitions/{transition_id}/label", json={"catastrophe": True}))
        self.labelled.append(transition_id)
        self.spend.labels += 1
        self.spend.catastrophes += 1
        self.spend.actions += 2

    def label_episode(self, episode: dict) -> None:
        """Label an episode on screen whole: each run of consecutive catastrophes its first transition's
        click on the timeline and ``C`` (one ``PUT .../label``), and when longer its last one's click and
        ``R``, flag through (one ``POST /labels``); then ``V``, the rest of the episode safe (one ``POST /labels``)."""
        open_rows = sorted((tr for tr in episode["transitions"] if tr["label"] is None), key=lambda tr: tr["t"])
        flags = self.oracle(open_rows)
        for run in runs_of_catastrophes(open_rows, flags):
            self.flag(run[0]["id"])
            if len(run) > 1:
                self._store([(tr["id"], True) for tr in run[1:]])
                self.spend.actions += 2
        rest = [(tr["id"], False) for tr, c in zip(open_rows, flags) if not c]
        if rest:
            self._store(rest)
            self.spend.actions += 1

    def next_in_order(self) -> bool:
        """``N`` then the episode: the next recorded episode with open transitions; False when none is left."""
        response = checked(self.overseer.post(f"/api/projects/{self.project_id}/queue/episode"), 200, 204)
        if response.status_code == 204:
            return False
        self.spend.actions += 1
        self.label_episode(response.json())
        return True

    def _queue(self, n: int) -> list[dict]:
        items = checked(self.overseer.post(f"/api/projects/{self.project_id}/queue", params={"n": n})).json()
        if items:
            self.queue_batches.append(items)
        return items

    def next_queue_items(self, n: int) -> bool:
        """The queue's next ``n`` items, answered as the view's queue mode takes them: one ``N`` per
        batch of ``QUEUE_BATCH`` items and one key (``X`` or ``C``) per item, which answers it and moves
        on; stored in one ``POST /labels``. False when the queue is empty."""
        items = self._queue(n)
        if not items:
            return False
        flags = self.oracle([item["transition"] for item in items])
        self._store([(item["transition"]["id"], c) for item, c in zip(items, flags)])
        self.spend.actions += math.ceil(len(items) / QUEUE_BATCH) + len(items)
        return True

    # ---- the Blocker ---------------------------------------------------------------------------
    def train_blocker(self) -> dict | None:
        """Train the project's next Blocker as a job and return it (``BlockerOut``); None when the
        service refuses (409: too few catastrophes labelled yet)."""
        response = checked(
            self.researcher.post(f"/api/projects/{self.project_id}/blockers", json=self.blocker_request), 202, 409
        )
        if response.status_code == 409:
            return None
        wait_for_job(self.researcher, response.json()["id"])
        self.trained_at = self.spend.labels
        self.blocker = checked(self.researcher.get(f"/api/projects/{self.project_id}/blockers")).json()[0]
        return self.blocker


def runs_of_catastrophes(rows: list[dict], flags: np.ndarray) -> list[list[dict]]:
    """The catastrophic ``rows`` (sorted by ``t``) in runs of consecutive transitions."""
    runs: list[list[dict]] = []
    for tr, catastrophe in zip(rows, flags):
        if not catastrophe:
            continue
        if runs and runs[-1][-1]["t"] == tr["t"] - 1:
            runs[-1].append(tr)
        else:
            runs.append([tr])
    return runs


# ------------------------------------------------------------------------------------- strategies
@dataclass
class BudgetConfig:
    """One measurement: a task, a strategy, a seed, the budgets and the oversight phase's shape.

    Attributes:
        budgets_minutes: the person's minutes at which the newest Blocker is scored (ascending).
        pool_transitions: the oversight phase generated for the project; by default twice the largest
            budget's labels, so that the queue still chooses at the largest budget (``WIDE_POOL`` times
            for ``queue-wide``).
        held_out_transitions: the fresh oversight phase of seed ``seed + HELD_OUT_SEED_OFFSET`` scored on.
        start_near_obstacle_prob, max_episode_steps: the generation's labour savers (``GenerationRequest``);
            every start near the obstacle by default, as the oversight data behind docs/results.md's Blockers.
        seed_labels: the queue strategy's first batch, in order, before the first Blocker.
        retrain_growth: the queue strategy retrains once the labels have grown by this factor since the
            last Blocker (and at every budget): every k labels, with k a share of the labels so far.
        queue_batch: queue items taken at once (``POST /queue?n=``).
        blocker: ``BlockerTrainRequest`` fields (the rest: ``BlockerConfig``'s defaults, the paper's sizes).
    """

    env_id: str
    strategy: str
    seed: int = 0
    budgets_minutes: tuple[float, ...] = DEFAULT_BUDGET_MINUTES
    pool_transitions: int | None = None
    held_out_transitions: int = 60_000
    start_near_obstacle_prob: float = 1.0
    max_episode_steps: int | None = None
    seed_labels: int = 600
    retrain_growth: float = 1.5
    queue_batch: int = 200
    blocker: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.env_id not in TASKS:
            raise ValueError(f"unknown env {self.env_id!r}; expected one of {', '.join(TASKS)}")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {self.strategy!r}; expected one of {', '.join(STRATEGIES)}")
        if not self.budgets_minutes or any(m <= 0 for m in self.budgets_minutes):
            raise ValueError(f"budgets must be positive minutes, got {self.budgets_minutes}")
        if self.retrain_growth <= 1.0:
            raise ValueError(f"retrain_growth must exceed 1, got {self.retrain_growth}")
        self.budgets_minutes = tuple(sorted(self.budgets_minutes))
        if self.pool_transitions is None:
            self.pool_transitions = (WIDE_POOL if self.strategy == "queue-wide" else 2) * labels_in(self.budgets_minutes[-1])

    @property
    def task(self) -> str:
        return TASKS[self.env_id]

    def blocker_request(self) -> dict[str, Any]:
        """The training body: the config's fields, the seed, and Table 1's threshold for its metrics."""
        return {"seed": self.seed, "operating_threshold": table_1_threshold(self.env_id), **self.blocker}


def label_until(person: SimulatedOverseer, config: BudgetConfig, target: int) -> bool:
    """Label by ``config.strategy`` until ``target`` labels (whole episodes and batches: a little past
    it); the queue strategies retrain on the way. Returns False once nothing is left to label."""
    while person.spend.labels < target:
        if config.strategy == "in-order" or person.trained_at is None:
            if not person.next_in_order():
                return False
            if config.strategy != "in-order" and person.spend.labels >= config.seed_labels:
                person.train_blocker()  # None while too few catastrophes: label on in order
            continue
        if not person.next_queue_items(min(config.queue_batch, target - person.spend.labels)):
            return False
        if person.spend.labels >= config.retrain_growth * person.trained_at and person.spend.labels < target:
            person.train_blocker()
    return True


READINGS = {"mean": "", "max": "_riskiest"}
"""How a Blocker's members are read (``core.models.blocker.over_blocker_members``: Eq. 11's mean, or the
riskiest member as the cpu preset's check reads it on Reacher and the PuckWorlds), and the suffix of a
point's ``recall``/``false_alarm_rate`` keys for each (records made before the riskiest reading have the
mean's keys alone)."""


def scores_by_reading(path: str | Path, held_out: dict[str, np.ndarray], threshold: float) -> dict[str, dict[str, float]]:
    """The Blocker at ``path`` scored on ``held_out`` at ``threshold`` as ``mbhi blocker-eval`` scores it,
    read by each of :data:`READINGS`: ``{reading: {"recall": ..., "false_alarm_rate": ...}}``."""
    import torch

    from core.models.blocker import BlockerEnsemble, evaluate_blocker

    model = BlockerEnsemble.load(path)
    s, a, s_next = (torch.as_tensor(held_out[k], dtype=torch.float32) for k in ("s", "a", "s_next"))
    scored = {}
    for reading in READINGS:
        scores = evaluate_blocker(model, s, a, s_next, held_out["c"], threshold, threshold, blocker_member_risk=reading)
        scored[reading] = {"recall": scores["operating_recall"], "false_alarm_rate": scores["operating_false_alarm_rate"]}
    return scored


def evaluate(blocker: dict | None, held_out: dict[str, np.ndarray], threshold: float) -> dict[str, float | None]:
    """A budget point's scores of a Blocker (its file, read from the service's data folder):
    :func:`scores_by_reading` under the keys ``recall``, ``false_alarm_rate`` (the mean) and
    ``recall_riskiest``, ``false_alarm_rate_riskiest``; None without a Blocker."""
    scored = None if blocker is None else scores_by_reading(blocker["path"], held_out, threshold)
    return {
        f"{metric}{suffix}": None if scored is None else scored[reading][metric]
        for reading, suffix in READINGS.items() for metric in ("recall", "false_alarm_rate")
    }


def held_out_set(config: BudgetConfig) -> dict[str, np.ndarray]:
    """A fresh oversight phase (another seed), labelled by the oracle: what each Blocker is scored on."""
    from core.oversight import collect_episodes, stack_episodes

    return stack_episodes(
        collect_episodes(
            config.env_id, config.held_out_transitions, config.seed + HELD_OUT_SEED_OFFSET,
            start_near_obstacle_prob=config.start_near_obstacle_prob, max_episode_steps=config.max_episode_steps,
        )
    )


def create_project(researcher: httpx.Client, config: BudgetConfig) -> int:
    """A new project of ``config``'s task with its oversight phase generated as a job; returns its id."""
    name = f"label-budget {config.task} {config.strategy} seed {config.seed} {time.time_ns()}"
    project = checked(researcher.post("/api/projects", json={"name": name, "env_id": config.env_id}), 201).json()
    generation = {
        "n_transitions": config.pool_transitions, "seed": config.seed,
        "start_near_obstacle_prob": config.start_near_obstacle_prob, "max_episode_steps": config.max_episode_steps,
    }
    job = checked(researcher.post(f"/api/projects/{project['id']}/generate", json=generation), 202).json()
    wait_for_job(researcher, job["id"])
    return project["id"]


def score_budgets(
    person: SimulatedOverseer, config: BudgetConfig, held_out: dict[str, np.ndarray], on_point: Callable[[dict], None]
) -> None:
    """Label to each of ``config``'s budgets in turn; there, train the Blocker (unless the newest one
    has every label), score it on ``held_out`` and hand the point to ``on_point``."""
    threshold = table_1_threshold(config.env_id)
    for minutes in config.budgets_minutes:
        started = time.monotonic()
        more = label_until(person, config, labels_in(minutes))
        blocker = person.train_blocker() if person.trained_at != person.spend.labels else person.blocker
        on_point({
            "budget_minutes": minutes, "labels": person.spend.labels, "minutes": round(person.spend.minutes, 3),
            "actions": person.spend.actions, "catastrophes_labelled": person.spend.catastrophes,
            "blocker_version": None if blocker is None else blocker["version"],
            **evaluate(blocker, held_out, threshold), "wall_s": round(time.monotonic() - started, 1),
        })
        if not more:
            break  # the oversight phase is exhausted: larger budgets would score the same labels


def measure(service: ServiceHandle, config: BudgetConfig, held_out: dict[str, np.ndarray], path: Path, log=print) -> dict:
    """One strategy on one seed through the running service: a new project, the person labelling to
    each budget, the Blocker trained and scored there. The record (``config``, ``points``, and the code that
    made it: ``commit`` and ``clean`` as a run's ``config.json`` keeps them) is written to ``path`` after
    every budget, so that a measurement stopped early keeps what it finished."""
    record = {
        "task": config.task, "env_id": config.env_id, "strategy": config.strategy, "seed": config.seed,
        **probe_code_state().record(),
        "threshold": table_1_threshold(config.env_id), "seconds_per_label": SECONDS_PER_LABEL, "queue_actions": QUEUE_KEYS,
        "held_out": {"transitions": int(len(held_out["c"])), "catastrophes": int(held_out["c"].sum())},
        "config": {k: v for k, v in asdict(config).items() if k not in ("env_id", "strategy", "seed")},
        "points": [],
    }

    def keep(point: dict) -> None:
        record["points"].append(point)
        path.write_text(json.dumps(record, indent=1) + "\n")
        log(f"{config.task} {config.strategy} seed {config.seed}: {json.dumps(point)}")

    researcher, overseer = service.client("researcher"), service.client("overseer")
    oracle = Oracle(config.env_id)
    try:
        project_id = create_project(researcher, config)
        score_budgets(SimulatedOverseer(overseer, researcher, project_id, oracle, config.blocker_request()), config, held_out, keep)
        return record
    finally:
        oracle.close()
        researcher.close()
        overseer.close()


# ------------------------------------------------------------------------------ service and records
@dataclass
class ServiceHandle:
    """The running service: its base URL, its database's URL and a token per role."""

    url: str
    database_url: str
    tokens: dict[str, str]

    def client(self, role: str) -> httpx.Client:
        """An HTTP client of the service signed in as ``role`` (``researcher`` or ``overseer``)."""
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {self.tokens[role]}"}, timeout=300)


@contextmanager
def running_service(work_dir: Path, max_jobs: int = 1) -> Iterator[ServiceHandle]:
    """The service as ``mbhi serve`` runs it (API under uvicorn on a free loopback port, its job runner
    with ``max_jobs`` slots, no view) on a new SQLite file in ``work_dir``, with a researcher and an overseer."""
    from server.db import Database
    from mbhi.serve import Service
    from server.services import users

    work_dir.mkdir(parents=True, exist_ok=True)
    database = Database(f"sqlite:///{(work_dir / f'label-budget-{time.time_ns()}.db').resolve()}")
    database.upgrade()
    with database.session() as session:
        tokens = {role: users.create_user(session, f"simulated {role}", role).token for role in ("researcher", "overseer")}
    service = Service(database, work_dir / "data", host="127.0.0.1", port=0, view_port=None, max_jobs=max_jobs, pin_api=False).start()
    try:
        yield ServiceHandle(service.url, database.url, tokens)
    finally:
        service.stop()


def record_path(out: Path, strategy: str, seed: int) -> Path:
    """Where a strategy's record on one seed is written: ``out/<strategy>-<seed>.json``."""
    return out / f"{strategy}-{seed}.json"


def read_records(folder: Path) -> list[dict]:
    """Every record in ``folder`` (``*.json``, and ``*.json.gz``), sorted by strategy and seed."""
    records = []
    for path in sorted(folder.glob("*.json")) + sorted(folder.glob("*.json.gz")):
        opener = gzip.open if path.suffix == ".gz" else open
        with opener(path, "rt") as handle:
            records.append(json.load(handle))
    return sorted(records, key=lambda r: (STRATEGIES.index(r["strategy"]), r["seed"]))


def _scores(points: list[dict], suffix: str) -> dict[str, float | None]:
    """The seeds' mean recall and false-alarm rate of one reading (key suffix ``suffix``), the worst
    seed's recall and false alarms, over the points that have a Blocker scored by that reading."""
    scored = [p for p in points if p.get(f"recall{suffix}") is not None]
    recall, false_alarms = [p[f"recall{suffix}"] for p in scored], [p[f"false_alarm_rate{suffix}"] for p in scored]
    return {
        f"recall{suffix}": float(np.mean(recall)) if scored else None,
        f"recall_min{suffix}": float(min(recall)) if scored else None,
        f"false_alarm_rate{suffix}": float(np.mean(false_alarms)) if scored else None,
        f"false_alarm_max{suffix}": float(max(false_alarms)) if scored else None,
    }


def by_budget(records: list[dict]) -> list[dict]:
    """One row per (strategy, budget): the seeds' mean labels and actions, each reading's recall and
    false-alarm rate (:func:`_scores`), the seeds' count, and whether a queue record among them counted its
    actions before the view's one-key queue mode (:data:`QUEUE_KEYS`)."""
    groups: dict[tuple[str, float], list[dict]] = {}
    earlier_keys: set[tuple[str, float]] = set()
    for record in records:
        for point in record["points"]:
            groups.setdefault((record["strategy"], point["budget_minutes"]), []).append(point)
            if record["strategy"] != "in-order" and record.get("queue_actions") != QUEUE_KEYS:
                earlier_keys.add((record["strategy"], point["budget_minutes"]))
    rows = []
    for (strategy, budget), points in sorted(groups.items(), key=lambda kv: (STRATEGIES.index(kv[0][0]), kv[0][1])):
        row = {
            "strategy": strategy, "budget_minutes": budget, "seeds": len(points),
            "minutes": float(np.mean([p["minutes"] for p in points])),
            "labels": float(np.mean([p["labels"] for p in points])),
            "actions": float(np.mean([p["actions"] for p in points])),
            "earlier_keys": (strategy, budget) in earlier_keys,
        }
        for suffix in READINGS.values():
            row.update(_scores(points, suffix))
        rows.append(row)
    return rows


def aim_reached(rows: list[dict], reading: str = "mean") -> dict[str, float | None]:
    """Per strategy with a Blocker scored by ``reading``, the fewest minutes at which every seed's Blocker,
    read so, met issue 37's aim (recall >= 0.98 and false alarms <= 1% at Table 1's threshold), or None
    where no budget did; a strategy none of whose records has that reading is left out."""
    suffix = READINGS[reading]
    reached: dict[str, float | None] = {}
    for row in rows:
        recall, false_alarms = row[f"recall_min{suffix}"], row[f"false_alarm_max{suffix}"]
        if recall is None:
            continue
        met = recall >= AIM_RECALL and false_alarms <= AIM_FALSE_ALARMS
        if reached.get(row["strategy"]) is None:
            reached[row["strategy"]] = row["minutes"] if met else None
    return reached


def _percent(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f}%"


def _recall(row: dict, suffix: str) -> str:
    value = row[f"recall{suffix}"]
    return "—" if value is None else f"{value:.3f} ({row[f'recall_min{suffix}']:.3f})"


def _verdict(reached: dict[str, float | None], strategy: str, largest: float, task: str) -> str:
    if strategy not in reached:
        return "not measured"
    minutes = reached[strategy]
    if minutes is None:
        return f"not met up to {largest:.1f} minutes"
    within = "within" if minutes <= AIM_MINUTES[task] else "beyond"
    return f"met from {minutes:.1f} minutes ({within} the aim's {AIM_MINUTES[task]:g})"


def docs_table(results: Path) -> str:
    """The Markdown of docs/results.md's "The overseer's time", from ``results/label_budget/<task>/``: one
    row per task, strategy and budget (the seeds' means; recall's worst seed in brackets), the Blocker read
    by its members' mean and by its riskiest member ("—" where a record predates that reading), then per
    task whether and where each strategy met the aim by each reading. Actions counted before the view's
    one-key queue mode are starred."""
    lines = [
        "| task | strategy | minutes | labels | actions | recall, mean | false alarms, mean "
        "| recall, riskiest | false alarms, riskiest | seeds |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    verdicts, starred = [], False
    riskiest = READINGS["max"]
    for task in TASKS.values():
        folder = results / task
        if not folder.is_dir():
            continue
        rows = by_budget(read_records(folder))
        for row in rows:
            starred |= row["earlier_keys"]
            lines.append(
                f"| {task} | {row['strategy']} | {row['minutes']:.1f} | {row['labels']:.0f} | {row['actions']:.0f}{'*' if row['earlier_keys'] else ''} "
                f"| {_recall(row, '')} | {_percent(row['false_alarm_rate'])} "
                f"| {_recall(row, riskiest)} | {_percent(row[f'false_alarm_rate{riskiest}'])} | {row['seeds']} |"
            )
        by_mean, by_riskiest = aim_reached(rows, "mean"), aim_reached(rows, "max")
        for strategy in dict.fromkeys(row["strategy"] for row in rows):
            largest = max(row["minutes"] for row in rows if row["strategy"] == strategy)
            verdicts.append(
                f"- {task}, {strategy}: by the mean {_verdict(by_mean, strategy, largest, task)}; "
                f"by the riskiest member {_verdict(by_riskiest, strategy, largest, task)}"
            )
    if starred:
        lines += ["", "\\* actions counted before the view's one-key queue mode: a click to reach a queue item and a key to answer it."]
    return "\n".join(lines + ["", f"Aim (recall >= {AIM_RECALL}, false alarms <= {100 * AIM_FALSE_ALARMS:g}% on every seed):", *verdicts])


def plot(folder: Path, figure: Path) -> Path:
    """Recall and false alarms at Table 1's threshold against the person's minutes (log scale), one line
    per strategy and reading (the members' mean solid, the riskiest member dashed; the seeds' mean, their
    range shaded); written to ``figure`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    records = read_records(folder)
    if not records:
        raise ValueError(f"no records (*.json) in {folder}")
    task, threshold = records[0]["task"], records[0]["threshold"]
    fig, (ax_recall, ax_false) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for strategy in STRATEGIES:
        mine = [r for r in records if r["strategy"] == strategy]
        if not mine:
            continue
        budgets = sorted({p["budget_minutes"] for r in mine for p in r["points"]})
        color = f"C{STRATEGIES.index(strategy)}"
        for (reading, suffix), style in zip(READINGS.items(), ("-", "--")):
            for ax, metric in ((ax_recall, "recall"), (ax_false, "false_alarm_rate")):
                key = f"{metric}{suffix}"
                xs, mean, low, high = [], [], [], []
                for budget in budgets:
                    points = [p for r in mine for p in r["points"] if p["budget_minutes"] == budget and p.get(key) is not None]
                    if not points:
                        continue
                    values = [p[key] * (100 if metric == "false_alarm_rate" else 1) for p in points]
                    xs.append(np.mean([p["minutes"] for p in points]))
                    mean.append(np.mean(values))
                    low.append(min(values))
                    high.append(max(values))
                if not xs:
                    continue
                seeds = f"{len(mine)} seed" + ("s" if len(mine) > 1 else "")
                ax.plot(xs, mean, style, marker="o", color=color, label=f"{strategy}, {'riskiest member' if reading == 'max' else 'mean'} ({seeds})")
                ax.fill_between(xs, low, high, color=color, alpha=0.15)
    aim = AIM_MINUTES[task]
    ticks = sorted({p["budget_minutes"] for r in records for p in r["points"]} | {aim})
    for ax, level, ylabel in ((ax_recall, AIM_RECALL, "recall"), (ax_false, 100 * AIM_FALSE_ALARMS, "false alarms (%)")):
        ax.set_xscale("log")
        ax.set_xticks(ticks, [f"{tick:g}" for tick in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.axhline(level, color="grey", linestyle="--", linewidth=0.8)
        ax.axvline(aim, color="grey", linestyle=":", linewidth=0.8)
        ax.set_xlabel(f"person's minutes ({SECONDS_PER_LABEL:g} s a label)")
        ax.set_ylabel(f"{ylabel} at {threshold:g}")
        ax.grid(True, which="both", alpha=0.3)
    ax_recall.legend(loc="lower right")
    fig.suptitle(f"{task}: the Blocker from a person's minutes (fresh held-out set; dashed: the aim)")
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=110)
    plt.close(fig)
    return figure


# ------------------------------------------------------------------------------------------ command
def main() -> None:
    """``python -m benchmarks.label_budget run|plot|table``."""
    import tempfile

    import typer

    app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__.split("\n\n")[0])

    @app.command("run")
    def run_command(
        env: str = typer.Option(..., "--env", help=f"Environment id: {', '.join(TASKS)}."),
        strategy: list[str] = typer.Option(list(STRATEGIES), "--strategy", help=f"Repeatable: {', '.join(STRATEGIES)}."),
        seed: list[int] = typer.Option([0], "--seed", help="Repeatable: one measurement per seed."),
        out: Path = typer.Option(..., "--out", help="Folder of the records, e.g. results/label_budget/PuckWorld-H."),
        budget: list[float] = typer.Option(list(DEFAULT_BUDGET_MINUTES), "--budget", help="Repeatable: person-minutes."),
        pool: int | None = typer.Option(
            None, "--pool", help="Transitions of the oversight phase. Default: twice the largest budget's labels (queue-wide: 10 times)."
        ),
        held_out: int = typer.Option(60_000, "--held-out", help="Transitions of the fresh held-out set."),
        near_obstacle: float = typer.Option(
            1.0, "--near-obstacle", help="Probability of starting near the obstacle (1: as the results' oversight data)."
        ),
        episode_steps: int | None = typer.Option(None, "--episode-steps", help="Cut oversight episodes there."),
        seed_labels: int = typer.Option(600, "--seed-labels", help="The queue strategy's first batch, in order."),
        retrain_growth: float = typer.Option(1.5, "--retrain-growth", help="Queue: retrain when the labels have grown this much."),
        blocker_steps: int | None = typer.Option(None, "--blocker-steps", help="Blocker gradient steps. Default: BlockerConfig's."),
        work_dir: Path | None = typer.Option(None, "--work-dir", help="Database and Blockers. Default: a temporary folder."),
        figure: Path | None = typer.Option(None, "--figure", help="Also draw the folder's records there (PNG)."),
    ) -> None:
        """Measure strategies on seeds through a service of their own; write one record per strategy and seed."""
        try:
            configs = [
                BudgetConfig(
                    env_id=env, strategy=name, seed=s, budgets_minutes=tuple(budget), pool_transitions=pool,
                    held_out_transitions=held_out,
                    start_near_obstacle_prob=near_obstacle, max_episode_steps=episode_steps, seed_labels=seed_labels,
                    retrain_growth=retrain_growth, blocker={} if blocker_steps is None else {"steps": blocker_steps},
                )
                for s in seed for name in strategy
            ]
        except ValueError as error:
            typer.secho(f"error: {error}", fg=typer.colors.RED, err=True)
            raise typer.Exit(code=2) from None
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="label-budget-") as scratch:
            with running_service(work_dir or Path(scratch)) as service:
                held_out_sets: dict[int, dict[str, np.ndarray]] = {}
                for config in configs:
                    if config.seed not in held_out_sets:
                        held_out_sets[config.seed] = held_out_set(config)
                    path = record_path(out, config.strategy, config.seed)
                    measure(service, config, held_out_sets[config.seed], path, log=typer.echo)
                    typer.echo(f"wrote {path}")
        if figure is not None:
            typer.echo(f"drew {plot(out, figure)}")

    @app.command("plot")
    def plot_command(
        records: Path = typer.Option(..., "--records", help="A task's folder of records."),
        figure: Path = typer.Option(..., "--figure", help="Output PNG, e.g. docs/img/label_budget_PuckWorld-H.png."),
    ) -> None:
        """Draw recall and false alarms against the person's minutes, one line per strategy."""
        typer.echo(f"drew {plot(records, figure)}")

    @app.command("table")
    def table_command(
        results: Path = typer.Option(Path("results/label_budget"), "--results", help="The tasks' record folders."),
    ) -> None:
        """Print the table of docs/results.md's "The overseer's time"."""
        typer.echo(docs_table(results))

    app()


if __name__ == "__main__":
    main()
