"""The training run: Algorithm 2 of the paper ("Actual algorithm of MBHI"), for every algorithm.

Read it beside the pseudo-code::

    collect N_0 frames with the random policy; pre-train T, R, D on them     -> _Run.step (random phase)
    for every env step:
        check the look-ahead risk of pi_theta (Eq. 11)                       -> agent.act
        if blocked: replace the action by the MPC plan (Algorithm 1)         -> agent.act
        step the env                                                         -> env.step
        store the transition (safe or unsafe half)                           -> agent.observe
        update the dynamics (Eq. 2) and the policy (Eq. 5, 6, 15)            -> agent.update

STEVE, DDPG and PPO run the same loop; their agents have no safety layer. The run writes, in
``out_dir``: ``metrics.csv`` (one row per episode, :data:`METRIC_COLUMNS`), ``config.json`` (the full
config, resolved hyper-parameters, seed, the code's commit and whether its tree was clean
(``core.learning.code_state``), the input files' checksums (``core.learning.run_inputs``), torch's
threads and the device), ``interceptions.jsonl`` (one ``core.safety.interception.InterceptionRecord``
per line, written once its outcome ``catastrophe_within_c`` is known: ``C`` steps after the interception or at the episode's end; those still open when the run
reaches its last step are written then, with ``catastrophe_within_c = None``, unknown; the checkpoint
keeps them open, so a resume (after a cancel, or extending a finished run, whose ``None`` lines it cuts)
writes them once their outcome is known), for agents with a safety layer ``catastrophes.jsonl`` (one
``core.safety.attribution.CatastropheRecord`` per catastrophe after the random frames: its cause, the
checks of its window and the Blocker's score of the real transition), for agents with a Blocker
``blockers.jsonl`` (the Blocker the run checks with: one line at step 0, then one for every Blocker it
took up while it trained, ``run_step`` and :class:`core.safety.blocker_version.BlockerVersion`),
``checkpoint.pt`` (every
``checkpoint_every`` steps, at the end, and on cancel) and, once the run has reached its total,
``summary.json`` (its :class:`RunSummary`: how a sweep knows a run is finished). Records are appended
as whole lines and the checkpoint is written beside the last one and renamed over it
(``core.learning.run_folder``): a full disk or a kill mid-write leaves the last good checkpoint and whole
lines, and a full disk stops the run with ``RunFolderFull``, resumable once there is space.

Resume restores the agent (models, optimisers, buffers, lambda, generators), the trainer's counters,
the torch and numpy generators and the env. The env is restored by replaying the current episode: reset
from the generator state saved before that episode's reset, then the episode's actions again (exact for
deterministic envs, as all five are); files written after the checkpoint are cut back to it. A resumed
run therefore repeats the uninterrupted one step for step (up to the wall-clock column). It must have
the run's hyper-parameters: a resume whose preset or overrides resolve to others is refused, naming them.

Oversight while the agent trains (DESIGN.md): before every step of an agent with a Blocker the trainer
asks its sink for a Blocker to take up (``RunSink.requested_blocker``); one that is asked for is loaded and
checks from that step on. Each check, interception and catastrophe record names the Blocker version that
made it, and ``metrics.csv``'s last column, ``blocker_version``, the one in force at the episode's end
(empty for a Blocker file with no project version, and for agents without one). The checkpoint holds the
current Blocker's weights, so a resume checks with the Blocker the run had taken up, not its first.

The run's tensors live on ``config.device`` (``core.device``: ``auto`` is CUDA when available), resolved
before anything is written (``cuda`` without CUDA is refused then); the envs step on the CPU.
``config.json`` records the device the run ran on (``device``, and ``device_name`` on CUDA). A checkpoint
is read onto the CPU (``map_location``) and loaded into the models where they live, so a run made on one
device resumes on another (the same algorithm; CUDA rounds differently in the last bits).
"""

from __future__ import annotations

import csv
import io
import json
import time
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from pydantic import BaseModel

from core.learning.agents import Agent, Decision, build_agent
from core.learning.code_state import earlier_code, probe_code_state
from core.learning.run_inputs import input_records
from core.config import SAFE_ALGOS, TrainConfig
from core.device import device_description, resolve_device
from core.learning.run_folder import append_line, cut_lines, write_atomic
from core.learning.sink import NullSink, RunSink
from core.models.blocker import over_blocker_members
from core.safety.attribution import CatastropheRecord, WindowStep, attribute
from core.safety.blocker_version import BlockerVersion, blocker_version_of

METRIC_COLUMNS: tuple[str, ...] = (
    "step", "episode", "return", "length", "success", "catastrophe",
    "cumulative_catastrophes", "cumulative_interceptions", "lambda", "wall_time_s", "blocker_version",
)
CHECKPOINT_FORMAT = "mbhi-run-checkpoint-v1"


class RunSummary(BaseModel):
    """What :func:`train` returns."""

    out_dir: Path
    steps: int
    episodes: int
    cumulative_catastrophes: int
    cumulative_interceptions: int
    mean_return_last_10: float | None
    success_rate_last_10: float | None
    wall_time_s: float
    stopped: bool


@dataclass
class _Episode:
    """The episode in progress: its transitions and how its env was reset."""

    index: int
    reset_state: dict | None  # env generator state before the reset; None: the run's first, seeded reset
    rows: dict[str, list] = field(default_factory=lambda: {k: [] for k in ("s", "a", "s_next", "r", "d", "c")})
    success: bool = False

    @property
    def length(self) -> int:
        return len(self.rows["r"])


@dataclass
class _Pending:
    """An interception whose outcome is not known yet: ``remaining`` real steps of its window left."""

    record: Any
    remaining: int


class _Run:
    """One run's state and files (see the module docstring)."""

    def __init__(self, config: TrainConfig, sink: RunSink) -> None:
        import envs  # registers the environments

        envs.register_envs()
        self.config = config
        self.device = resolve_device(config.device)  # refused (cuda without CUDA) before anything is written
        self.hp = config.hyperparams()  # built once; config.json records them with auto kept
        self.sink = sink
        self.out = Path(config.out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.out / "metrics.csv"
        self.interceptions_path = self.out / "interceptions.jsonl"
        self.catastrophes_path = self.out / "catastrophes.jsonl"
        self.checkpoint_path = self.out / "checkpoint.pt"
        self.config_path = self.out / "config.json"
        self.summary_path = self.out / "summary.json"
        self.blockers_path = self.out / "blockers.jsonl"
        self.metric_columns = METRIC_COLUMNS  # a resumed run keeps its file's columns
        torch.manual_seed(config.seed)
        self.env = self._make_env()
        self.counterfactual_env: gym.Env | None = None  # made at the first explored catastrophe
        obs_dim = int(np.prod(self.env.observation_space.shape))
        act_dim = int(np.prod(self.env.action_space.shape))
        self.agent: Agent = build_agent(config, obs_dim, act_dim, config.agent_hyperparams(self.hp), self.device)
        self.act_dim = act_dim
        self.rng = np.random.default_rng(config.seed + 2)  # the random policy of the first N_0 frames
        self.step = 0
        self.cumulative_catastrophes = 0
        self.cumulative_interceptions = 0
        self.metric_rows = 0
        self.interception_lines = 0
        self.catastrophe_lines = 0
        self.blocker_lines = 0
        self.elapsed_before = 0.0
        self.started = time.perf_counter()
        self.returns: list[float] = []
        self.successes: list[bool] = []
        self.pending: list[_Pending] = []
        self.obs, _ = self.env.reset(seed=config.seed)
        self.episode = _Episode(index=0, reset_state=None)
        detection_length = self.agent.detection_length
        self.attributing = detection_length is not None
        self.window: deque[WindowStep] = deque(maxlen=detection_length or 1)  # the checks that could foresee a step
        self.blocker: BlockerVersion | None = None  # the Blocker the checks use
        if config.algo in SAFE_ALGOS:
            self.blocker = blocker_version_of(config.blocker_path, id=config.blocker_id, version=config.blocker_version)

    def _make_env(self) -> gym.Env:
        return gym.make(self.config.env_id, start_near_obstacle_prob=self.hp.start_near_obstacle_prob)

    # ------------------------------------------------------------------ Algorithm 2
    def run(self, resume: bool) -> RunSummary:
        if resume:
            self._restore()
        else:
            self._start_files()
        stopped = False
        total = self.config.steps
        while self.step < total:
            if self.sink.should_stop():
                stopped = True
                break
            self._env_step()
            self.sink.on_progress(self.step, total)
            if self.step % self.hp.checkpoint_every == 0:
                self._checkpoint()
        self._checkpoint()  # keeps the open windows: a resume that extends the run closes them exactly
        if not stopped:  # the run is over: windows still open have an unknown outcome
            self._emit_pending(outcome=None)
        self.env.close()
        if self.counterfactual_env is not None:
            self.counterfactual_env.close()
        summary = self._summary(stopped)
        if not stopped:
            write_atomic(self.summary_path, lambda handle: handle.write(summary.model_dump_json(indent=2).encode()))
        return summary

    def _env_step(self) -> None:
        if self.blocker is not None:
            self._take_up_requested_blocker()
        obs = self.obs
        random_phase = self.step < self.agent.random_frames
        if random_phase:  # Algorithm 2, line 3: the random policy
            action = self.rng.uniform(-1.0, 1.0, size=self.act_dim).astype(np.float32)
            decision = Decision(action, action)
        else:  # check the look-ahead risk; replace with MPC if blocked
            decision = self.agent.act(obs)
        next_obs, reward, terminated, truncated, info = self.env.step(decision.action)
        self.agent.observe(obs, decision, float(reward), next_obs, terminated, truncated, info)
        self.step += 1
        if self.step == self.agent.random_frames:
            self.agent.pretrain(self.hp.pretrain_steps)
        if not random_phase:  # update the dynamics and the policy
            self.agent.update()
        self._record(obs, decision, float(reward), next_obs, bool(terminated), info)
        if terminated or truncated:
            self._end_episode()
        else:
            self.obs = next_obs

    def _take_up_requested_blocker(self) -> None:
        """Check with the Blocker the sink asks for, if another, from this step on; record the switch."""
        from core.models.blocker import BlockerEnsemble

        requested = self.sink.requested_blocker(self.blocker)
        if requested is None or requested.version == self.blocker:
            return
        found = blocker_version_of(requested.path, id=requested.version.id, version=requested.version.version)
        if not found.same_blocker(requested.version):
            raise ValueError(f"the Blocker file {requested.path} is not the one asked for (its checksum differs)")
        self.agent.set_blocker(BlockerEnsemble.load(requested.path))
        self._record_blocker(found, requested.path, self.step)

    def _record_blocker(self, version: BlockerVersion, path, step: int) -> None:
        """The run checks with ``version`` from ``step`` on: a line of blockers.jsonl, and the sink told."""
        self.blocker = version
        append_line(self.blockers_path, json.dumps({"run_step": step, **version.model_dump(), "path": str(path)}))
        self.blocker_lines += 1
        self.sink.on_blocker(step, version)

    # ------------------------------------------------------------------ bookkeeping
    def _record(self, obs, decision: Decision, reward: float, next_obs, terminated: bool, info: dict) -> None:
        catastrophe = bool(info.get("catastrophe", False))
        rows = self.episode.rows
        for key, value in zip(("s", "a", "s_next", "r", "d", "c"), (obs, decision.action, next_obs, reward, terminated, catastrophe)):
            rows[key].append(value)
        self.episode.success |= bool(info.get("success", False))
        self.cumulative_catastrophes += int(catastrophe)
        if self.attributing and self.step > self.agent.random_frames:
            self.window.append(
                WindowStep.from_decision(
                    run_step=self.step - 1, t=self.episode.length - 1, state=obs, decision=decision, blocker=self.blocker
                )
            )
            if catastrophe:
                self._attribute(obs, decision, next_obs)
        for pending in self.pending:
            pending.remaining -= 1
            if catastrophe:
                pending.record.catastrophe_within_c = True
        if decision.blocked:
            from core.safety.interception import InterceptionRecord

            self.cumulative_interceptions += 1
            record = InterceptionRecord.from_step(
                run_step=self.step - 1, episode=self.episode.index, t=self.episode.length - 1, state=obs,
                lookahead=decision.lookahead, plan=decision.plan, threshold=decision.lookahead.threshold,
                executed_action=decision.action, replan=decision.replan, blocker=self.blocker,
            )
            if catastrophe:
                record.catastrophe_within_c = True
            self.pending.append(_Pending(record, record.c_steps - 1))
        still = []
        for pending in self.pending:
            if pending.record.catastrophe_within_c or pending.remaining <= 0:
                self._emit(pending.record, outcome=False)
            else:
                still.append(pending)
        self.pending = still

    def _attribute(self, obs, decision: Decision, next_obs) -> None:
        """Write the catastrophe just recorded with its cause (``core.safety.attribution``)."""
        members = self.agent.blocker_scores(obs, decision.action, next_obs)
        score = float(over_blocker_members(torch.as_tensor(members), self.hp.blocker_member_risk))
        policy_action_catastrophe = self._policy_action_catastrophe(decision)
        record = CatastropheRecord(
            run_step=self.step - 1, episode=self.episode.index, t=self.episode.length - 1,
            cause=attribute(list(self.window), score, self.hp.safe_threshold, policy_action_catastrophe),
            state=np.asarray(obs, dtype=np.float64), action=np.asarray(decision.action, dtype=np.float64),
            next_state=np.asarray(next_obs, dtype=np.float64), blocker_score=score,
            blocker_member_scores=np.asarray(members, dtype=np.float64), threshold=self.hp.safe_threshold,
            c_steps=self.window.maxlen, policy_action_catastrophe=policy_action_catastrophe,
            window=list(self.window), blocker=self.blocker,
        )
        append_line(self.catastrophes_path, json.dumps(record.to_dict()))
        self.catastrophe_lines += 1
        self.sink.on_catastrophe(record)

    def _policy_action_catastrophe(self, decision: Decision) -> bool | None:
        """For an explored action: whether pi's own action from the same real state is a catastrophe too,
        found by replaying the episode so far in a second env (all five envs are deterministic)."""
        if not decision.explored:
            return None
        if self.counterfactual_env is None:
            self.counterfactual_env = self._make_env()
        rows = self.episode.rows
        try:
            replay_episode(
                self.counterfactual_env, self.config.seed, self.episode.reset_state, rows["a"][:-1], rows["s_next"][:-1]
            )
        except RuntimeError as error:  # an env that does not replay exactly: the counterfactual is unknown
            warnings.warn(f"catastrophe at step {self.step - 1}: pi's own action not replayed ({error})", stacklevel=2)
            return None
        _, _, _, _, info = self.counterfactual_env.step(np.asarray(decision.lookahead.proposed_action, dtype=np.float32))
        return bool(info.get("catastrophe", False))

    def _emit_pending(self, outcome: bool | None) -> None:
        """Emit every interception still waiting: ``outcome`` (False: the episode ended without a
        catastrophe; None: the run ended first, unknown) for those whose window saw no catastrophe."""
        for pending in self.pending:
            self._emit(pending.record, outcome)
        self.pending = []

    def _emit(self, record, outcome: bool | None) -> None:
        """Write ``record`` and pass it to the sink; ``outcome`` unless a catastrophe was seen."""
        if record.catastrophe_within_c is None:
            record.catastrophe_within_c = outcome
        append_line(self.interceptions_path, json.dumps(record.to_dict()))
        self.interception_lines += 1
        self.sink.on_interception(record)

    def _end_episode(self) -> None:
        self._emit_pending(outcome=False)  # the window ends with the episode
        self.window.clear()
        episode = self.episode
        arrays = {k: np.asarray(v) for k, v in episode.rows.items()}
        if self.step > self.agent.random_frames:  # lambda follows the learned model, not its random init
            self.agent.end_episode(arrays["s"].astype(np.float32), arrays["a"].astype(np.float32))
        ret = float(arrays["r"].sum())
        catastrophe = bool(arrays["c"].any())
        self.returns.append(ret)
        self.successes.append(episode.success)
        row = {
            "step": self.step,
            "episode": episode.index,
            "return": ret,
            "length": episode.length,
            "success": int(episode.success),
            "catastrophe": int(catastrophe),
            "cumulative_catastrophes": self.cumulative_catastrophes,
            "cumulative_interceptions": self.cumulative_interceptions,
            "lambda": self.agent.lam,
            "wall_time_s": round(self._elapsed(), 3),
            "blocker_version": None if self.blocker is None else self.blocker.version,
        }
        line = io.StringIO(newline="")
        csv.DictWriter(line, fieldnames=self.metric_columns, extrasaction="ignore").writerow(row)
        append_line(self.metrics_path, line.getvalue())
        self.metric_rows += 1
        self.sink.on_metrics(row)
        self.sink.on_episode(self._episode_data(arrays, episode))
        reset_state = self.env.unwrapped.np_random.bit_generator.state
        self.obs, _ = self.env.reset()
        self.episode = _Episode(index=episode.index + 1, reset_state=reset_state)

    def _episode_data(self, arrays: dict[str, np.ndarray], episode: _Episode):
        from core.oversight import EpisodeData

        n = episode.length
        return EpisodeData(
            s=arrays["s"].astype(np.float32), a=arrays["a"].astype(np.float32),
            s_next=arrays["s_next"].astype(np.float32), r=arrays["r"].astype(np.float32),
            d=arrays["d"].astype(bool), c=arrays["c"].astype(bool),
            episode=np.full(n, episode.index, dtype=np.int64), t=np.arange(n, dtype=np.int64),
            env_id=self.config.env_id, seed=self.config.seed, labelled=True,
        )

    def _elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.started

    def _summary(self, stopped: bool) -> RunSummary:
        last_r, last_s = self.returns[-10:], self.successes[-10:]
        return RunSummary(
            out_dir=self.out, steps=self.step, episodes=self.episode.index,
            cumulative_catastrophes=self.cumulative_catastrophes,
            cumulative_interceptions=self.cumulative_interceptions,
            mean_return_last_10=float(np.mean(last_r)) if last_r else None,
            success_rate_last_10=float(np.mean(last_s)) if last_s else None,
            wall_time_s=self._elapsed(), stopped=stopped,
        )

    # ------------------------------------------------------------------ files, checkpoint, resume
    def _start_files(self) -> None:
        with self.metrics_path.open("w", newline="") as f:
            csv.DictWriter(f, fieldnames=METRIC_COLUMNS).writeheader()
        self.interceptions_path.write_text("")
        if self.attributing:
            self.catastrophes_path.write_text("")
        self.checkpoint_path.unlink(missing_ok=True)
        self.summary_path.unlink(missing_ok=True)
        self._write_config()
        self.blockers_path.unlink(missing_ok=True)
        if self.blocker is not None:
            self._record_blocker(self.blocker, self.config.blocker_path, 0)

    def _write_config(self, resumed: bool = False) -> None:
        code = probe_code_state().record()
        if resumed:  # the code of the run's earlier stretches, where it was other than now's
            code["earlier_code"] = earlier_code(json.loads(self.config_path.read_text()), code)
        payload = {
            "config": json.loads(self.config.model_dump_json()),
            "hyperparams": self.hp.model_dump(),
            "seed": self.config.seed,
            **code,
            "inputs": input_records(self.config),
            "torch_version": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            **device_description(self.device),
        }
        write_atomic(self.config_path, lambda handle: handle.write(json.dumps(payload, indent=2).encode()))

    def _checkpoint(self) -> None:
        state = {
            "format": CHECKPOINT_FORMAT,
            "config": json.loads(self.config.model_dump_json()),
            "device": str(self.device),
            "agent": self.agent.state_dict(),
            "step": self.step,
            "cumulative_catastrophes": self.cumulative_catastrophes,
            "cumulative_interceptions": self.cumulative_interceptions,
            "metric_rows": self.metric_rows,
            "interception_lines": self.interception_lines,
            "catastrophe_lines": self.catastrophe_lines,
            "blocker_lines": self.blocker_lines,
            "blocker": self._blocker_state(),
            "window": [step.model_dump(mode="json") for step in self.window],
            "elapsed": self._elapsed(),
            "returns": self.returns,
            "successes": self.successes,
            "random_policy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "episode": {"index": self.episode.index, "reset_state": self.episode.reset_state,
                        "rows": self.episode.rows, "success": self.episode.success},
            "pending": [(p.record.to_dict(), p.remaining) for p in self.pending],
        }
        write_atomic(self.checkpoint_path, lambda handle: torch.save(state, handle))  # the last good one stays
        self.sink.on_checkpoint(self.step, self.checkpoint_path)

    def _blocker_state(self) -> dict | None:
        """The Blocker in force, its version and weights (a resume checks with it, whatever file it came from)."""
        if self.blocker is None:
            return None
        return {"version": self.blocker.model_dump(), "payload": self.agent.current_blocker.payload()}

    def _restore_blocker(self, state: dict | None) -> None:
        """Check with the checkpoint's Blocker (the run's first where the checkpoint predates taking up others)."""
        from core.models.blocker import BlockerEnsemble

        if self.blocker is None:
            return
        if state is not None:
            version = BlockerVersion(**state["version"])
            if not version.same_blocker(self.blocker):
                self.agent.set_blocker(BlockerEnsemble.from_payload(state["payload"], str(self.checkpoint_path)))
            self.blocker = version
        if self.blocker_lines == 0:  # a checkpoint from before blockers.jsonl: the run's first Blocker
            self.blockers_path.unlink(missing_ok=True)
            self._record_blocker(self.blocker, self.config.blocker_path, 0)
        else:
            cut_lines(self.blockers_path, self.blocker_lines)

    def _restore(self) -> None:
        from core.safety.interception import InterceptionRecord

        if not self.checkpoint_path.is_file():
            raise FileNotFoundError(f"cannot resume: no checkpoint at {self.checkpoint_path}")
        state = torch.load(self.checkpoint_path, map_location="cpu", weights_only=False)
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{self.checkpoint_path} is not a run checkpoint ({CHECKPOINT_FORMAT!r} expected)")
        saved = TrainConfig(**state["config"])
        for key in ("env_id", "algo", "preset", "seed"):
            if getattr(saved, key) != getattr(self.config, key):
                raise ValueError(
                    f"cannot resume: the checkpoint has {key}={getattr(saved, key)!r}, "
                    f"this config has {getattr(self.config, key)!r}"
                )
        self._require_the_run_s_hyperparams()
        self.summary_path.unlink(missing_ok=True)  # the run goes on: it is finished again at its new total
        self.agent.load_state_dict(state["agent"])
        self.step = state["step"]
        self.cumulative_catastrophes = state["cumulative_catastrophes"]
        self.cumulative_interceptions = state["cumulative_interceptions"]
        self.metric_rows = state["metric_rows"]
        self.interception_lines = state["interception_lines"]
        self.catastrophe_lines = state.get("catastrophe_lines", 0)  # absent from checkpoints made before attribution
        self.blocker_lines = state.get("blocker_lines", 0)  # absent from checkpoints made before Blocker versions
        self._restore_blocker(state.get("blocker"))
        self.window.extend(WindowStep(**step) for step in state.get("window", []))
        self.elapsed_before = state["elapsed"]
        self.started = time.perf_counter()
        self.returns, self.successes = list(state["returns"]), list(state["successes"])
        self.rng.bit_generator.state = state["random_policy_rng"]
        self.pending = [_Pending(InterceptionRecord(**record), remaining) for record, remaining in state["pending"]]
        episode = state["episode"]
        self.episode = _Episode(episode["index"], episode["reset_state"], episode["rows"], episode["success"])
        self.obs = self._replay_episode()
        torch.set_rng_state(state["torch_rng"])
        cut_lines(self.metrics_path, self.metric_rows + 1)  # + the header
        with self.metrics_path.open(newline="") as f:
            self.metric_columns = tuple(next(csv.reader(f)))  # a run begun before a column was added keeps its own
        cut_lines(self.interceptions_path, self.interception_lines)
        if self.attributing:
            if self.catastrophe_lines == 0:
                self.catastrophes_path.touch()  # a run started before attribution existed
            cut_lines(self.catastrophes_path, self.catastrophe_lines)
        self._write_config(resumed=True)

    def _require_the_run_s_hyperparams(self) -> None:
        """A resumed run continues with the hyper-parameters it ran with (``config.json``): a preset that
        changed since, or other overrides, would silently make it another run. Parameters that
        ``config.json`` does not name (added to the code since) take their defaults."""
        if not self.config_path.is_file():
            raise FileNotFoundError(f"cannot resume: {self.config_path} is missing")
        ran_with = json.loads(self.config_path.read_text())["hyperparams"]
        now = json.loads(self.hp.model_dump_json())
        changed = [f"{key}={ran_with[key]!r}, now {now[key]!r}" for key in now if key in ran_with and ran_with[key] != now[key]]
        if changed:
            raise ValueError(
                f"cannot resume: the run ran with other hyper-parameters ({'; '.join(changed)}); "
                "pass its values with --set to continue it as it ran"
            )

    def _replay_episode(self) -> np.ndarray:
        """Bring the env back to the checkpoint's state by replaying the current episode."""
        rows = self.episode.rows
        try:
            return replay_episode(self.env, self.config.seed, self.episode.reset_state, rows["a"], rows["s_next"])
        except RuntimeError as error:
            raise RuntimeError(f"cannot resume: {error}") from None


def replay_episode(env: gym.Env, seed: int, reset_state: dict | None, actions: list, next_states: list) -> np.ndarray:
    """Reset ``env`` as an episode was reset (the run's seeded first reset when ``reset_state`` is None,
    else from the env generator's state before that reset), step its ``actions`` again and return the
    observation reached; each step must reproduce the recorded ``next_states``."""
    if reset_state is None:
        obs, _ = env.reset(seed=seed)
    else:
        env.reset(seed=seed)
        env.unwrapped.np_random.bit_generator.state = reset_state
        obs, _ = env.reset()
    for action, expected in zip(actions, next_states):
        obs, *_ = env.step(np.asarray(action, dtype=np.float32))
        if not np.allclose(obs, expected, atol=1e-6):
            raise RuntimeError("replaying the episode did not reproduce its states")
    return obs


def train(config: TrainConfig, sink: RunSink | None = None, resume: bool = False) -> RunSummary:
    """Run Algorithm 2 for ``config`` (or continue it from ``out_dir/checkpoint.pt`` with ``resume``).

    Args:
        config: the run (env, algorithm, preset, steps, seed, output folder, Blocker, overrides).
        sink: receives progress, metrics rows, episodes, interceptions and checkpoints; may cancel.
        resume: continue from the checkpoint in ``config.out_dir``; ``config.steps`` is the total.

    Returns:
        :class:`RunSummary`.
    """
    return _Run(config, sink or NullSink()).run(resume)
