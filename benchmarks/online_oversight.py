"""Oversight while the agent trains, measured: a small up-front Blocker overseen online against the same
labels spent up front (issue 37, part 2).

The paper trains the Blocker once, before training. This service lets a person go on labelling while a
run trains, and a running mbhi or hirl run takes up each new Blocker at its next check
(``server.services.run_blockers``). Both arms work the service as :mod:`benchmarks.label_budget`'s
simulated overseer does, over real HTTP, answering from the environment's explicit constraint:

* ``online``: ``start_minutes`` of the oversight phase labelled in order, a first Blocker trained as a
  job, an MBHI run launched with it and ``retrain_every_labels`` (the run retrains and takes the new
  Blocker up by itself each time that many labels have come in); while the run trains the person spends
  ``online_minutes`` more, paced with the run's progress: first every catastrophe the run reports (the
  *Catastrophes* tab: open it, ``C``; a Blocker miss the next Blocker learns), then the project's queue
  (``POST /queue``), which once the run's episodes are stored ranks them with the oversight phase's
  leftovers by the Blocker members' disagreement (Eq. 7);
* ``up-front``: the online arm's labels spent before the run, in order, on an oversight phase of that
  size: the paper's protocol at the same cost.

A record ``<arm>-<seed>/`` is the run's folder as ``mbhi archive`` keeps it (metrics.csv, config.json,
catastrophes.jsonl, the Blockers it took up in blockers.jsonl) and ``oversight.json``: the person's labels,
minutes (at the paper's 0.1 s a label), actions, and each Blocker the run checked with scored on a fresh
held-out oversight phase at Table 1's threshold, read by the members' mean (Eq. 11) and by the riskiest
member. ``python -m benchmarks.online_oversight table`` prints docs/results.md's table of them.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from benchmarks.label_budget import (
    SECONDS_PER_LABEL,
    TASKS,
    BudgetConfig,
    Oracle,
    ServiceHandle,
    SimulatedOverseer,
    checked,
    create_project,
    held_out_set,
    label_until,
    labels_in,
    running_service,
    scores_by_reading,
    table_1_threshold,
)

ARMS = ("online", "up-front")
POLL_S = 1.0
"""How often the online overseer looks at the run's progress (seconds)."""


@dataclass
class OnlineConfig:
    """One comparison on one seed: the task, the run, and the person's minutes before and during it.

    Attributes:
        steps: the MBHI run's env steps.
        start_minutes: the up-front labels of the online arm (in order, then its first Blocker).
        online_minutes: the labels the online arm adds while the run trains, paced with its progress.
        retrain_every: the run's ``retrain_every_labels``.
        queue_batch: queue items taken at once.
        preset, overrides: the run's (``RunLaunch``).
        max_episode_steps, start_near_obstacle_prob: the oversight phase's labour savers.
        held_out_transitions: the fresh held-out phase each Blocker is scored on.
        blocker: ``BlockerTrainRequest`` fields of every Blocker (the rest: ``BlockerConfig``'s defaults).
    """

    env_id: str
    seed: int = 100
    steps: int = 30_000
    start_minutes: float = 5.0
    online_minutes: float = 5.0
    retrain_every: int = 600
    queue_batch: int = 100
    preset: str = "cpu"
    overrides: dict[str, Any] = field(default_factory=dict)
    max_episode_steps: int | None = None
    start_near_obstacle_prob: float = 1.0
    held_out_transitions: int = 60_000
    blocker: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.env_id not in TASKS:
            raise ValueError(f"unknown env {self.env_id!r}; expected one of {', '.join(TASKS)}")
        if self.start_minutes <= 0 or self.online_minutes < 0:
            raise ValueError(
                f"start_minutes must be positive and online_minutes not negative, got {self.start_minutes} and {self.online_minutes}"
            )
        if self.steps < 1 or self.retrain_every < 1 or self.queue_batch < 1:
            raise ValueError(f"steps, retrain_every and queue_batch must be at least 1, got {self.steps}, {self.retrain_every}, {self.queue_batch}")

    def phase(self, labels: int) -> BudgetConfig:
        """The in-order oversight phase of ``labels`` labels (its pool exactly that: all of it is labelled)."""
        return BudgetConfig(
            env_id=self.env_id, strategy="in-order", seed=self.seed, budgets_minutes=(labels * SECONDS_PER_LABEL / 60,),
            pool_transitions=labels, held_out_transitions=self.held_out_transitions,
            start_near_obstacle_prob=self.start_near_obstacle_prob, max_episode_steps=self.max_episode_steps,
            blocker=self.blocker,
        )


class OnlineOverseer(SimulatedOverseer):
    """:class:`~benchmarks.label_budget.SimulatedOverseer` watching a run: its catastrophes and its queue."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.seen_catastrophes: set[int] = set()

    def flag_run_catastrophes(self, run_id: int, budget: int) -> None:
        """Each catastrophe the run reported since the last look, while ``budget`` labels allow: opened
        from the *Catastrophes* tab (one click) and flagged (``C``) on its transition of the stored episode."""
        for catastrophe in checked(self.overseer.get(f"/api/runs/{run_id}/catastrophes")).json():
            if self.spend.labels >= budget:
                return
            if catastrophe["id"] in self.seen_catastrophes:
                continue
            self.seen_catastrophes.add(catastrophe["id"])
            transition = self._run_transition(run_id, catastrophe["episode"], catastrophe["t"])
            if transition is not None and transition["label"] is None:  # else not stored, or labelled already
                self.flag(transition["id"])

    def _run_transition(self, run_id: int, episode_index: int, t: int) -> dict | None:
        params: dict[str, int] = {"run_id": run_id, "limit": 1000}
        while True:
            page = checked(self.overseer.get(f"/api/projects/{self.project_id}/episodes", params=params)).json()
            match = next((e for e in page["items"] if e["index"] == episode_index), None)
            if match is not None or page["next_after"] is None:
                break
            params["after"] = page["next_after"]
        if match is None:
            return None
        episode = checked(self.overseer.get(f"/api/episodes/{match['id']}")).json()
        return next((tr for tr in episode["transitions"] if tr["t"] == t), None)


def oversee_run(person: OnlineOverseer, run_id: int, start_labels: int, online_labels: int, queue_batch: int) -> dict:
    """Wait for run ``run_id`` to finish, labelling ``online_labels`` more than ``start_labels`` paced with
    its progress (none: only wait); returns the finished run."""
    while (run := checked(person.researcher.get(f"/api/runs/{run_id}")).json())["status"] in ("queued", "running"):
        allowed = start_labels + math.floor(online_labels * run["progress"])
        if person.spend.labels < allowed:
            person.flag_run_catastrophes(run_id, allowed)
        while person.spend.labels < allowed:
            if not person.next_queue_items(min(queue_batch, allowed - person.spend.labels)):
                break  # the queue is empty until the run stores more episodes
        time.sleep(POLL_S)
    return run


def launch_run(researcher: httpx.Client, project_id: int, config: OnlineConfig, retrain_every: int | None) -> int:
    """An MBHI run of the project with its latest Blocker (``POST /api/projects/{id}/runs``); its id."""
    body = {
        "algo": "mbhi", "preset": config.preset, "steps": config.steps, "seed": config.seed,
        "overrides": config.overrides, "retrain_every_labels": retrain_every,
    }
    return checked(researcher.post(f"/api/projects/{project_id}/runs", json=body), 202).json()["id"]


def score_blockers(http: httpx.Client, run_id: int, held_out: dict[str, np.ndarray], threshold: float) -> list[dict]:
    """Each Blocker the run checked with, from the step it took it up, scored on ``held_out`` at
    ``threshold`` by the members' mean and by the riskiest member."""
    scored = []
    for use in checked(http.get(f"/api/runs/{run_id}/blockers")).json():
        blocker = checked(http.get(f"/api/blockers/{use['blocker_id']}")).json()
        labels = blocker["metrics"].get("n_train", 0) + blocker["metrics"].get("n_test", 0)
        point = {"run_step": use["run_step"], "version": use["blocker_version"], "labels": labels}
        for reading, scores in scores_by_reading(blocker["path"], held_out, threshold).items():
            point.update({f"{metric}_{reading}": value for metric, value in scores.items()})
        scored.append(point)
    return scored


def measure_arm(service: ServiceHandle, config: OnlineConfig, arm: str, up_front_labels: int, held_out, out: Path, log=print) -> dict:
    """One arm on one seed: a new project, the labels, the run; its folder archived to ``out/<arm>-<seed>``
    with ``oversight.json``; returns that record."""
    from core.evaluation.run_archive import archive_run

    researcher, overseer = service.client("researcher"), service.client("overseer")
    oracle = Oracle(config.env_id)
    try:
        phase = config.phase(up_front_labels)
        project_id = create_project(researcher, phase)
        person = OnlineOverseer(overseer, researcher, project_id, oracle, phase.blocker_request())
        label_until(person, phase, up_front_labels)
        start = {"labels": person.spend.labels, "actions": person.spend.actions, "catastrophes": person.spend.catastrophes}
        if person.train_blocker() is None:
            raise RuntimeError(f"{arm} seed {config.seed}: {start['catastrophes']} catastrophes in {start['labels']} labels train no Blocker")
        log(f"{arm} seed {config.seed}: Blocker v{person.blocker['version']} from {start['labels']} labels; the run starts")
        run_id = launch_run(researcher, project_id, config, config.retrain_every if arm == "online" else None)
        online_labels = labels_in(config.online_minutes) if arm == "online" else 0
        run = oversee_run(person, run_id, start["labels"], online_labels, config.queue_batch)
        if run["status"] != "succeeded":
            raise RuntimeError(f"{arm} seed {config.seed}: run {run_id} ended {run['status']}: {run.get('error')}")
        folder = out / f"{arm}-{config.seed}"
        archive_run(run["out_dir"], folder, overwrite=True, keep_inputs=False)
        record = {
            "task": phase.task, "env_id": config.env_id, "arm": arm, "seed": config.seed, "run_id": run_id,
            "threshold": table_1_threshold(config.env_id), "seconds_per_label": SECONDS_PER_LABEL,
            "config": asdict(config), "up_front": start,
            "total": {"labels": person.spend.labels, "minutes": round(person.spend.minutes, 3), "actions": person.spend.actions,
                      "catastrophes": person.spend.catastrophes},
            "run_catastrophes_flagged": len(person.seen_catastrophes),
            "blockers": score_blockers(researcher, run_id, held_out, table_1_threshold(config.env_id)),
        }
        (folder / "oversight.json").write_text(json.dumps(record, indent=1) + "\n")
        log(f"{arm} seed {config.seed}: {json.dumps(record['total'])}, {len(record['blockers'])} Blockers; wrote {folder}")
        return record
    finally:
        oracle.close()
        researcher.close()
        overseer.close()


def measure(config: OnlineConfig, arms: list[str], out: Path, work_dir: Path, log=print) -> list[dict]:
    """The arms on one seed through a service of their own (two job slots: a run and its retraining),
    online first; the up-front arm spends as many labels as the online arm did (``start_minutes +
    online_minutes`` when it runs alone)."""
    held_out = held_out_set(config.phase(labels_in(config.start_minutes)))
    records = []
    with running_service(work_dir, max_jobs=2) as service:
        spent = labels_in(config.start_minutes + config.online_minutes)
        for arm in sorted(arms, key=ARMS.index):
            start = labels_in(config.start_minutes) if arm == "online" else spent
            records.append(measure_arm(service, config, arm, start, held_out, out, log=log))
            if arm == "online":
                spent = records[-1]["total"]["labels"]
    return records


# ------------------------------------------------------------------------------------------- table
def read_records(folder: Path) -> list[dict]:
    """The ``oversight.json`` of each ``<arm>-<seed>`` folder in ``folder``, by arm and seed."""
    records = [json.loads(path.read_text()) for path in folder.glob("*/oversight.json")]
    return sorted(records, key=lambda r: (ARMS.index(r["arm"]), r["seed"]))


def docs_table(folder: Path, reference: list[Path] = ()) -> str:
    """The Markdown table of docs/results.md ("Oversight while the agent trains"): per arm and seed the
    person's minutes and actions, the run's catastrophes after the random frames (``mbhi compare``'s
    figure) and final return, the Blockers it checked with and the last one's recall and false alarms;
    ``reference`` adds rows for runs on a full-data Blocker (run folders; no oversight record)."""
    from core.evaluation.run_compare import load_run

    lines = [
        "| arm | seed | minutes | actions | catastrophes after the random frames | final return | Blockers | last Blocker's labels | recall, mean / riskiest | false alarms, mean / riskiest |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for record in read_records(folder):
        run = load_run(folder / f"{record['arm']}-{record['seed']}")
        last = record["blockers"][-1]
        lines.append(
            f"| {record['arm']} | {record['seed']} | {record['total']['minutes']:.1f} | {record['total']['actions']} "
            f"| {run.catastrophes_after_random} | {run.final_return:.1f} | {len(record['blockers'])} | {last['labels']} "
            f"| {last['recall_mean']:.3f} / {last['recall_max']:.3f} "
            f"| {100 * last['false_alarm_rate_mean']:.2f}% / {100 * last['false_alarm_rate_max']:.2f}% |"
        )
    for path in reference:
        run = load_run(path)
        lines.append(f"| full data (`{run.blocker}`) | {run.seed} | | | {run.catastrophes_after_random} | {run.final_return:.1f} | 1 | | | |")
    return "\n".join(lines)


def main() -> None:
    """``python -m benchmarks.online_oversight run|table``."""
    import typer

    from core.config import parse_overrides

    app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__.split("\n\n")[0])

    @app.command("run")
    def run_command(
        env: str = typer.Option(..., "--env", help="Environment id, e.g. mbhi/PuckWorld-H-v0."),
        seed: int = typer.Option(100, "--seed", help="The run's, the oversight phase's and the Blockers' seed."),
        arm: list[str] = typer.Option(list(ARMS), "--arm", help=f"Repeatable: {', '.join(ARMS)}."),
        out: Path = typer.Option(..., "--out", help="Folder of the records, e.g. results/online_oversight/PuckWorld-H."),
        steps: int = typer.Option(30_000, "--steps", help="The MBHI run's env steps."),
        start_minutes: float = typer.Option(5.0, "--start-minutes", help="Person-minutes before the run (both arms' first Blocker)."),
        online_minutes: float = typer.Option(5.0, "--online-minutes", help="Person-minutes while the run trains (online arm)."),
        retrain_every: int = typer.Option(600, "--retrain-every", help="The online run retrains after this many new labels."),
        episode_steps: int | None = typer.Option(None, "--episode-steps", help="Cut oversight episodes there."),
        blocker_steps: int | None = typer.Option(None, "--blocker-steps", help="Blocker gradient steps. Default: BlockerConfig's."),
        set_: list[str] = typer.Option([], "--set", help="A run override KEY=VALUE (HyperParams), repeatable."),
        held_out: int = typer.Option(60_000, "--held-out", help="Transitions of the fresh held-out set."),
        work_dir: Path | None = typer.Option(None, "--work-dir", help="Database, Blockers, runs. Default: a temporary folder."),
    ) -> None:
        """Both arms on one seed through a service of their own; one record folder per arm."""
        try:
            unknown = sorted(set(arm) - set(ARMS))
            if unknown:
                raise ValueError(f"unknown arm {', '.join(unknown)}; expected {', '.join(ARMS)}")
            overrides = parse_overrides(set_)
            config = OnlineConfig(
                env_id=env, seed=seed, steps=steps, start_minutes=start_minutes, online_minutes=online_minutes,
                retrain_every=retrain_every, overrides=overrides, max_episode_steps=episode_steps,
                held_out_transitions=held_out, blocker={} if blocker_steps is None else {"steps": blocker_steps},
            )
        except ValueError as error:
            typer.secho(f"error: {error}", fg=typer.colors.RED, err=True)
            raise typer.Exit(code=2) from None
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="online-oversight-") as scratch:
            measure(config, arm, out, work_dir or Path(scratch), log=typer.echo)

    @app.command("table")
    def table_command(
        records: Path = typer.Option(..., "--records", help="A task's folder, e.g. results/online_oversight/PuckWorld-H."),
        reference: list[Path] = typer.Option([], "--reference", help="Run folders on a full-data Blocker, repeatable."),
    ) -> None:
        """Print the table of docs/results.md's "Oversight while the agent trains"."""
        typer.echo(docs_table(records, reference))

    app()


if __name__ == "__main__":
    main()
