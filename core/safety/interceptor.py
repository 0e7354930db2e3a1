"""The Interceptor: MBHI's action replacement, as the trainer calls it every env step (Algorithm 2, lines 7-9).

``check(s, actor)`` runs the look-ahead of Eq. 11 (:func:`core.safety.lookahead.lookahead_risk`) and says whether
the policy's action must be blocked; ``plan(s)`` replaces it with an MPC plan (Algorithm 1, the objective
of Eq. 12-13 from :mod:`core.planning.mpc_objective`, the optimiser of :mod:`core.planning.mpc`). The unsafe states behind
``u`` grow as the run labels catastrophes (:meth:`Interceptor.add_unsafe_state`).

Every plan carries its own look-ahead risk (:attr:`MPCPlan.risk`): Eq. 11's ``p`` along the plan's imagined
rollout, from one more batched Blocker pass over the states the plan already rolled out. Eq. 12-13 price
a catastrophe at ``R_c`` = 100, the success reward, so a plan toward a target near the obstacle can accept
a high catastrophe probability for the reward. With ``replan_risky_plans`` (off by default),
:meth:`Interceptor.replan_if_risky` plans once more for safety alone when a plan's risk reaches the safe
threshold (the objective's terms without the task reward: ``bu``, or ``b`` without ``u``) and keeps
whichever of the two plans is less risky (:class:`Replan`).

With ``release_threshold`` (off by default; on in the cpu preset for MBHI on PuckWorld-L) the check has hysteresis: once it blocks, the following
checks block at the lower ``release_threshold`` until one falls below it (or the episode ends). Issue
16's attribution on PuckWorld-L found two thirds of the catastrophes *blocked, not saved* released too
soon: the plan's one action slowed the puck, pi's next action passed the check at p = 0.5 to 0.95,
just under Table 1's 0.96, and steered back in; the plans get a run of steps to steer clear instead.

With ``mpc_warm_start`` (off by default; Algorithm 1 does not say where CEM starts, and the default mean
is zeros) a plan made at the step after a plan starts its CEM mean from that plan shifted one step, its
last step zero, so that a run of blocked steps refines one plan instead of starting over each step (a
plan of the configured objective: a safety replan neither starts warm nor is started from).

``check`` runs at every env step, so it does only the batched forward passes under ``inference_mode``;
``precision="bf16"`` runs those passes under autocast to bfloat16 on the models' device (see
``benchmarks.planning`` for what that buys and costs on the CPU). The models, the check and the
plan run on ``device`` (``core.device``): the state (with the exploration noise) goes up in one copy and a
check's results come down in one; the MPC's sampling generator stays on the CPU. ``compile_check=True`` runs the check's ``C`` steps as a program compiled ahead of
time (``core.ahead_of_time``: torch.export and AOTInductor, the models' weights as the program's inputs):
at the cpu preset's sizes a check is some 260 tiny ops whose dispatch, not their arithmetic, is the
cost, and the compiled program fuses the elementwise ones and calls the matmuls from C++; at paper
sizes, with the transition weights stored ``out_in`` (``core.models.ensemble``), it streams the weights through
fused row-dot kernels instead of batched matmuls, about three times as fast as the eager check.
The first check of each kind (with and without the explored action) builds its program, 20 to 40 seconds
on two cores, or loads the one an earlier run of the same sizes kept (``core.ahead_of_time``, a
second or two); where compiling fails (no C++ compiler) the check warns once and runs eagerly. That program is for the CPU; on
CUDA ``compile_check=True`` compiles the same function with ``torch.compile(mode="reduce-overhead")`` (inductor's
CUDA kernels replayed as a CUDA graph, since a batch-one check is launch-bound) behind the same fallback.
That CUDA path has not yet run on a GPU (docs/performance.md). ``compile_plan=True`` runs the plan's objective and
its gradient in the actions as two programs compiled by inductor (``core.planning.plan_program``), for fp32
plans: at the cpu preset the plan is dispatch-bound as the check is.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
import numpy as np
import torch
from torch import nn

from core.device import autocast, bf16_emulated, to_device, to_host
from core.ahead_of_time import AheadOfTimeFunction, TensorSlots
from core.safety.lookahead import Dynamics, lookahead_p, lookahead_risk, rollout_risk
from core.planning.mpc import make_optimizer
from core.planning.mpc_objective import MPCObjective, MPCObjectiveConfig, MPCReward
from core.planning.plan_program import PlanProgram
from core.safety.interceptor_config import InterceptorConfig, MPCMethod
from core.safety.unsafe_density import UnsafeDensity
from core.settings import project

__all__ = ["CudaGraphFunction", "Interceptor", "InterceptorConfig", "Lookahead", "MPCMethod", "MPCPlan", "Replan"]


@dataclass
class Lookahead:
    """Result of one Eq. 11 check.

    Attributes:
        p: max over steps of the mean Blocker output. blocked: ``p >= threshold``.
        threshold: the threshold this check blocked at: the safe threshold, or the release threshold
            while the check is alert after a block (``InterceptorConfig.release_threshold``).
        risk: ``(C, N_T)`` mean Blocker output per look-ahead step and transition member.
        imagined_states: ``(N_T, C + 1, obs)`` the imagined trajectories (index 0 is the real state).
        proposed_action: ``(act,)`` the policy's action at the real state.
        explored_action: ``(act,)`` that action plus the exploration noise passed to ``check``
            (clipped to ``[-1, 1]``), or None. explored_blocked: its own Eq. 11 check (noise first,
            then the policy) reached the threshold. explored_p, explored_risk, explored_imagined_states:
            that check's ``p``, ``risk`` and imagined trajectories (None without noise).
    """

    p: float
    blocked: bool
    threshold: float
    risk: np.ndarray
    imagined_states: np.ndarray
    proposed_action: np.ndarray
    explored_action: np.ndarray | None = None
    explored_blocked: bool = False
    explored_p: float | None = None
    explored_risk: np.ndarray | None = None
    explored_imagined_states: np.ndarray | None = None


@dataclass
class MPCPlan:
    """Result of Algorithm 1.

    Attributes:
        actions: ``(H, act)``. states: ``(N_T, H + 1, obs)`` its rollout in each transition member.
        mpc_return: its value under the objective. method: the optimiser.
        risk: the plan's own look-ahead risk, Eq. 11's ``p`` along its rollout: the Blocker's members on
            each imagined transition ``(s_h, a_h, s_{h+1})`` and the transition members combined as the
            check combines them (``blocker_member_risk``, ``lookahead_member_risk``), max over the ``H``
            steps; None where not computed.
        step_risk: ``(H, N_T)`` the Blocker's combined score per step and transition member behind ``risk``.
        reward_terms: the objective's terms it maximised (``rbu``, ...; ``bu`` for a safety replan).
    """

    actions: np.ndarray
    states: np.ndarray
    mpc_return: float
    method: str
    risk: float | None = None
    step_risk: np.ndarray | None = None
    reward_terms: str | None = None


@dataclass
class Replan:
    """A plan whose risk reached the threshold, the plan made again for safety alone, and the choice.

    Attributes:
        first: the plan of Eq. 12-13. safety: the plan without the task reward (``bu`` or ``b``).
        safety_chosen: the safety plan's risk is lower, so it is executed (else the first plan is).
    """

    first: MPCPlan
    safety: MPCPlan
    safety_chosen: bool

    @property
    def executed(self) -> MPCPlan:
        """The plan whose first action is executed: the less risky one (the first on a tie)."""
        return self.safety if self.safety_chosen else self.first


class Interceptor:
    """Look-ahead check and MPC replacement, the safety layer of MBHI (and of HIRL with ``lookahead_steps=1``).

    Args:
        dynamics: the learned transition, reward and termination ensembles.
        blocker: the Blocker ensemble (``core.models.blocker.BlockerEnsemble``).
        unsafe_states: ``(n, obs)`` states labelled catastrophic (the ``D_us`` of Eq. 13).
        config: :class:`InterceptorConfig`.
        device: where ``dynamics``, ``blocker`` and the actors passed to :meth:`check` live; the check and
            the plan run there (``core.device``).
    """

    def __init__(
        self,
        dynamics: Dynamics,
        blocker: nn.Module,
        unsafe_states: np.ndarray,
        config: InterceptorConfig | None = None,
        *,
        device: torch.device | str = "cpu",
    ) -> None:
        self.config = config or InterceptorConfig()
        self.device = torch.device(device)
        if self.config.precision == "bf16" and bf16_emulated(self.device):
            warnings.warn(
                "precision=bf16 on a CPU without AVX-512: its bf16 matmuls have no native kernel and are "
                "emulated, about 80 times slower than fp32 on an AVX2 machine; precision=fp32 is the default",
                stacklevel=2,
            )
        self.dynamics = dynamics
        self.blocker = blocker
        self.unsafe_states = np.asarray(unsafe_states, dtype=np.float32).reshape(-1, dynamics.obs_dim)
        self.unsafe_density: UnsafeDensity | None = None
        if "u" in self.config.mpc_reward:
            self.unsafe_density = UnsafeDensity(self.unsafe_states, self.config.unsafe_density)
        self._optimizer = make_optimizer(self.config.mpc_method, self.config.optimizer_config())
        self._generator = torch.Generator().manual_seed(self.config.seed)
        self._compiling = self.config.compile_check
        # by (with the explored action, C, precision): what a compiled program holds fixed besides the models
        self._compiled_risk_passes: dict[tuple[bool, int, str], AheadOfTimeFunction | CudaGraphFunction] = {}
        self._plan_programs: dict[MPCReward, PlanProgram] = {}  # by the objective's terms
        self._alert = False  # the last check blocked, and release_threshold is set
        self._checks_since_plan = 0  # checks since the last plan of the configured objective
        self._last_plan: np.ndarray | None = None  # that plan's actions (H, act), for mpc_warm_start

    @property
    def threshold_in_force(self) -> float:
        """The threshold the next check blocks at: the release threshold while alert, else the safe one."""
        return self.config.release_threshold if self._alert else self.config.safe_threshold

    def end_episode(self) -> None:
        """An episode ended: the next check is not alert, and the next plan starts cold."""
        self._alert = False
        self._last_plan = None

    def _precision(self):
        return autocast(self.device, self.config.precision)

    def check(self, s: np.ndarray, actor: nn.Module, noise: np.ndarray | None = None) -> Lookahead:
        """Eq. 11 from the real state ``s`` ``(obs,)`` under ``actor``; blocked when ``p`` reaches
        :attr:`threshold_in_force` (with a release threshold, a block makes the next check alert).

        With ``noise`` ``(act,)``, the explored action ``clip(pi(s) + noise)`` is checked in the same
        batched pass (a second start row whose first action is the explored one): the exploration noise
        cannot undo the check, and screening it costs no extra pass.
        """
        if np.ndim(s) != 1:
            raise ValueError(f"check expects one state (obs,), got shape {tuple(np.shape(s))}")
        state, *noise_t = to_device(self.device, s, *(() if noise is None else (noise,)))  # one copy up
        with torch.inference_mode(), self._precision():
            p, risk, imagined, first = self._risk_pass(state, actor, noise_t[0] if noise_t else None)
        p, risk, imagined, first = to_host(p, risk, imagined, first)  # one copy down
        p = p.tolist()  # one p per start row
        threshold = self.threshold_in_force
        blocked = p[0] >= threshold
        self._alert = blocked and self.config.release_threshold is not None
        self._checks_since_plan += 1
        return Lookahead(
            p=p[0],
            blocked=blocked,
            threshold=threshold,
            risk=risk[:, :, 0],
            imagined_states=imagined[:, :, 0],
            proposed_action=first[0],
            explored_action=first[1] if noise is not None else None,
            explored_blocked=noise is not None and p[1] >= threshold,
            explored_p=p[1] if noise is not None else None,
            explored_risk=risk[:, :, 1] if noise is not None else None,
            explored_imagined_states=imagined[:, :, 1] if noise is not None else None,
        )

    @property
    def check_compiled(self) -> bool:
        """Whether checks run compiled: ``config.compile_check``, and no compile has failed."""
        return self._compiling

    def _risk_pass(self, state: torch.Tensor, actor: nn.Module, noise: torch.Tensor | None):
        """:meth:`_eager_risk_pass`, compiled when ``config.compile_check`` (again for other models; falling back
        to eager for good if the compiler fails): ahead of time on the CPU, a CUDA graph on CUDA."""
        if not self._compiling:
            return self._eager_risk_pass(state, actor, noise)
        args = (state,) if noise is None else (state, noise)
        modules = (self.dynamics, self.blocker, actor)
        key = (noise is not None, self.config.lookahead_steps, self.config.precision)
        compiled = self._compiled_risk_passes.get(key)
        if compiled is not None and compiled.slots.hold(modules):
            return compiled(*args)

        def risk_pass(state: torch.Tensor, *noise: torch.Tensor):  # noise: () or (the noise,)
            return self._eager_risk_pass(state, actor, noise[0] if noise else None)

        try:
            compile_for_device = CudaGraphFunction if self.device.type == "cuda" else AheadOfTimeFunction
            compiled = compile_for_device(risk_pass, modules, args)
            result = compiled(*args)  # torch.compile compiles at its first call
        except Exception as error:  # noqa: BLE001 -- any failure to compile leaves the eager check, which is exact
            warnings.warn(f"compiling the look-ahead failed, checking eagerly: {error}", stacklevel=3)
            self._compiling = False
            return self._eager_risk_pass(state, actor, noise)
        self._compiled_risk_passes[key] = compiled
        return result

    def _eager_risk_pass(self, state: torch.Tensor, actor: nn.Module, noise: torch.Tensor | None):
        """The tensors behind a :class:`Lookahead`: ``p`` per start row, ``risk`` ``(C, N_T, rows)``,
        the imagined states ``(N_T, C + 1, rows, obs)`` and the first actions ``(rows, act)``, in fp32."""
        start = state.unsqueeze(0)
        first = actor(start)  # (1, act): pi's action, computed once for both rows
        if noise is not None:
            explored = (first.float() + noise).clamp(-1.0, 1.0)
            first = torch.cat([first, explored.to(first.dtype)])
            start = start.expand(2, -1)
        risk, imagined = lookahead_risk(
            self.dynamics, self.blocker, actor, start, self.config.lookahead_steps, first, self.config.blocker_member_risk
        )
        risk = risk.float()
        return lookahead_p(risk, self.config.lookahead_member_risk), risk, imagined.float(), first.float()

    def plan(self, s: np.ndarray, reward_terms: MPCReward | None = None) -> MPCPlan:
        """Algorithm 1 from ``s`` ``(obs,)``: the best action sequence under Eq. 12-13, its rollout and its
        own look-ahead risk (:attr:`MPCPlan.risk`).

        Args:
            s: the real state.
            reward_terms: the objective's terms (default ``config.mpc_reward``; ``bu``: safety alone).
        """
        if np.ndim(s) != 1:
            raise ValueError(f"plan expects one state (obs,), got shape {tuple(np.shape(s))}")
        terms = reward_terms or self.config.mpc_reward
        (state,) = to_device(self.device, s)
        objective_config = self._objective_config(terms)
        objective = MPCObjective(self.dynamics, self.blocker, self.unsafe_density, state, objective_config)
        configured = terms == self.config.mpc_reward  # not a safety replan: warm-started, and kept for the next
        initial_mean = self._warm_start() if configured else None
        with self._precision():
            actions, value = self._optimize(state, objective, objective_config, initial_mean)
            with torch.inference_mode():
                states, _ = objective.rollout(actions.unsqueeze(0))
                states = states[:, 0]
                step_risk = self._plan_risk(states, actions)
                risk = lookahead_p(step_risk, self.config.lookahead_member_risk)
        actions, states, step_risk, risk = to_host(actions, states, step_risk, risk)  # one copy down
        if configured:
            self._last_plan, self._checks_since_plan = actions, 0
        return MPCPlan(
            actions=actions,
            states=states,
            mpc_return=value,
            method=self.config.mpc_method,
            risk=float(risk),
            step_risk=step_risk,
            reward_terms=terms,
        )

    def _objective_config(self, terms: MPCReward) -> MPCObjectiveConfig:
        return project(MPCObjectiveConfig, self.config, reward_terms=terms)

    def _warm_start(self) -> np.ndarray | None:
        """With ``mpc_warm_start``, where the step before made a plan (one check since it): that plan's
        actions shifted one step, the last step zero, as the CEM's first mean; else None (zeros)."""
        if not self.config.mpc_warm_start or self._last_plan is None or self._checks_since_plan != 1:
            return None
        return np.concatenate([self._last_plan[1:], np.zeros_like(self._last_plan[:1])])

    def _optimize(
        self, state: torch.Tensor, objective: MPCObjective, objective_config: MPCObjectiveConfig,
        initial_mean: np.ndarray | None = None,
    ) -> tuple[torch.Tensor, float]:
        """Algorithm 1's best sequence ``(H, act)`` and its value from the CEM mean ``initial_mean`` (None:
        zeros), the objective and its gradient compiled (:class:`~core.planning.plan_program.PlanProgram`)
        with ``config.compile_plan`` for fp32 plans."""
        objective_fn = lambda actions: objective(actions).float()  # noqa: E731
        if self.config.compile_plan and self.config.precision == "fp32":
            terms = objective_config.reward_terms
            program = self._plan_programs.get(terms)
            if program is None:
                program = self._plan_programs[terms] = PlanProgram(self, objective_config)
            u_fit = self.unsafe_density.fit_on(self.device, torch.float32) if "u" in terms else ()
            objective_fn = program.objective(state, *u_fit)
        result = self._optimizer.optimize(
            objective_fn, self.config.mpc_horizon, self.dynamics.act_dim, initial_mean=initial_mean,
            generator=self._generator, device=self.device,
        )
        return result.actions.detach(), result.value

    def _plan_risk(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``(H, N_T)``: :func:`core.safety.lookahead.rollout_risk` of a plan's rollout ``states``
        ``(N_T, H + 1, obs)`` under its ``actions`` ``(H, act)``, taken alike in every transition member."""
        taken = actions.to(states.dtype).expand(states.shape[0], *actions.shape)  # (N_T, H, act)
        risk = rollout_risk(self.blocker, states.unsqueeze(2), taken.unsqueeze(2), self.config.blocker_member_risk)
        return risk[:, :, 0].float()

    @property
    def safety_terms(self) -> MPCReward:
        """The objective's terms without the task reward: ``bu`` where ``u`` is fitted, else ``b``."""
        return "bu" if self.unsafe_density is not None else "b"

    def replan_if_risky(self, s: np.ndarray, plan: MPCPlan) -> Replan | None:
        """With ``config.replan_risky_plans``, when ``plan``'s own risk reaches the safe threshold: plan
        once more from ``s`` for safety alone (:attr:`safety_terms`) and keep the less risky plan.

        Returns:
            the :class:`Replan` (both plans and the choice), or None (option off, or ``plan`` not risky;
            then nothing is planned and the MPC's generator is not drawn from).
        """
        if not self.config.replan_risky_plans or plan.risk is None or plan.risk < self.config.safe_threshold:
            return None
        safety = self.plan(s, reward_terms=self.safety_terms)
        return Replan(first=plan, safety=safety, safety_chosen=safety.risk < plan.risk)

    def state_dict(self) -> dict:
        """The MPC's sampling generator, whether the check is alert and the last plan a warm start
        starts from (its state; a resume restores it)."""
        return {"generator": self._generator.get_state(), "alert": self._alert,
                "last_plan": self._last_plan, "checks_since_plan": self._checks_since_plan}

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict` (a checkpoint from before the release threshold is not alert, one
        from before the warm start has no last plan)."""
        self._generator.set_state(state["generator"])
        self._alert = bool(state.get("alert", False))
        self._last_plan = state.get("last_plan")
        self._checks_since_plan = int(state.get("checks_since_plan", 0))

    def add_unsafe_state(self, s: np.ndarray) -> None:
        """Add a state (or states) labelled catastrophic to ``D_us``; ``u`` is refitted."""
        new = np.asarray(s, dtype=np.float32).reshape(-1, self.unsafe_states.shape[1])
        self.unsafe_states = np.concatenate([self.unsafe_states, new])
        if self.unsafe_density is not None:
            self.unsafe_density.add(new)


class CudaGraphFunction:
    """``function(*args)``, reading ``modules``, compiled by ``torch.compile(mode="reduce-overhead")``: on
    CUDA, inductor's kernels captured and replayed as a CUDA graph (the modules' weights are the graph's
    static inputs, updated in place by training). It compiles at its first call. Written for the
    look-ahead check on CUDA; it has not yet run on a GPU (docs/performance.md).

    Args:
        function: a function of tensors only, which reads ``modules``' parameters and buffers.
        modules: the modules it reads (``slots.hold(modules)`` says whether they are still these).
        args: example arguments (unused: the graph is captured at the first call's shapes).
    """

    def __init__(self, function, modules, args) -> None:
        self.slots = TensorSlots(modules)
        self._compiled = torch.compile(function, mode="reduce-overhead", dynamic=False)

    def __call__(self, *args: torch.Tensor):
        torch.compiler.cudagraph_mark_step_begin()  # the last call's outputs have been copied to the host
        return self._compiled(*args)
