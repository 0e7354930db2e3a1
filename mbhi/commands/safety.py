"""Commands of the safety layer: ``mbhi oversee``, ``mbhi blocker-train``, ``mbhi intercept-eval``."""

from __future__ import annotations

from pathlib import Path

import typer
from pydantic import ValidationError

from mbhi.commands import warn_if_dirty


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


_DEFAULT = " Default: core.models.blocker.BlockerConfig's."
_EVAL_DEFAULT = " Default: core.evaluation.intercept_eval.InterceptEvalConfig's."
_CHECK_DEFAULT = " Default: the check of core.evaluation.intercept_eval.figure8_check()."


def _given(**options) -> dict:
    """The options the user set (not None): what overrides a config's defaults."""
    return {key: value for key, value in options.items() if value is not None}


def _option_error(error: dict, nested: tuple[str, ...] = ()) -> str:
    """One pydantic error of a command's config, named by its command-line option (an option of a
    ``nested`` config, such as intercept-eval's check, is named by its own field)."""
    field = "_".join(str(part) for part in error["loc"] if str(part) not in nested)
    return f"--{field.replace('_', '-')}: {error['msg']}" if field else error["msg"]


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command()
    def oversee(
        env: str = typer.Option(..., "--env", help="Environment id, e.g. mbhi/PuckWorld-L-v0."),
        transitions: int = typer.Option(..., "--transitions", help="Number of transitions to collect."),
        out: Path = typer.Option(..., "--out", help="Output file (.npz, the layout of docs/interfaces.md)."),
        seed: int = typer.Option(0, "--seed"),
        near_obstacle: float = typer.Option(0.3, "--near-obstacle", help="Probability of starting near the obstacle."),
        shield: bool = typer.Option(True, "--shield/--no-shield", help="Withhold the catastrophe penalty."),
        episode_steps: int | None = typer.Option(
            None, "--episode-steps", help="Cut each episode after this many steps. Default: the env's time limit."
        ),
        through_catastrophes: bool = typer.Option(
            False, "--through-catastrophes",
            help="Go on past a catastrophe into the unsafe region (labelled too) until the episode's step limit.",
        ),
    ) -> None:
        """Oversight phase with the simulated overseer: random exploration labelled by the env's oracle."""
        from tqdm import tqdm

        from core.learning.run_inputs import made_by
        from core.oversight import collect_episodes, save_transitions, stack_episodes

        warn_if_dirty("the oversight data")
        command = ["oversee", "--env", env, "--transitions", str(transitions), "--seed", str(seed),
                   "--near-obstacle", str(near_obstacle), "--shield" if shield else "--no-shield",
                   *(["--episode-steps", str(episode_steps)] if episode_steps is not None else []),
                   *(["--through-catastrophes"] if through_catastrophes else []), "--out", str(out)]
        try:
            episodes = []
            with tqdm(total=transitions, unit="transition", dynamic_ncols=True) as bar:
                for episode in collect_episodes(
                    env, transitions, seed, shield_catastrophe_reward=shield, start_near_obstacle_prob=near_obstacle,
                    max_episode_steps=episode_steps, through_catastrophes=through_catastrophes,
                ):
                    episodes.append(episode)
                    bar.update(len(episode))
            data = stack_episodes(episodes)
            save_transitions(out, data, made_by(command))
        except ValueError as error:
            _fail(str(error))
        typer.echo(
            f"wrote {len(data['r'])} transitions in {len(episodes)} episodes, "
            f"{int(data['c'].sum())} catastrophes, to {out}"
        )

    @app.command("blocker-train")
    def blocker_train(
        data: Path = typer.Option(..., "--data", help="Labelled transitions (.npz)."),
        out: Path = typer.Option(..., "--out", help="Output Blocker file."),
        steps: int | None = typer.Option(None, "--steps", help="Gradient steps (all members at once)." + _DEFAULT),
        members: int | None = typer.Option(None, "--members", help="Ensemble size N_B." + _DEFAULT),
        hidden: int | None = typer.Option(None, "--hidden", help="Width of every hidden layer." + _DEFAULT),
        layers: int | None = typer.Option(None, "--layers", help="Hidden layers per member." + _DEFAULT),
        lr: float | None = typer.Option(None, "--lr", help="Adam's initial learning rate (cosine decay)." + _DEFAULT),
        batch_size: int | None = typer.Option(
            None, "--batch-size", help="Rows per member and step, half catastrophes, half safe." + _DEFAULT
        ),
        positive_weight: float | None = typer.Option(
            None, "--positive-weight", help="A catastrophe's loss weight against a safe row's (>1: recall first)." + _DEFAULT
        ),
        operating_threshold: float | None = typer.Option(
            None, "--operating-threshold", help="The look-ahead's safe threshold (Table 1), for the operating metrics." + _DEFAULT
        ),
        target_recall: float | None = typer.Option(
            None, "--target-recall",
            help="Recalibrate: shift the logits until this share of a calibration split's catastrophes reaches "
            "the operating threshold (core.models.blocker). Default: no recalibration.",
        ),
        seed: int = typer.Option(0, "--seed"),
    ) -> None:
        """Train the Blocker ensemble (Eq. 7) and print its held-out metrics (at 0.5 and at the safe threshold)."""
        from core.learning.run_inputs import made_by
        from core.models.blocker import BlockerConfig, train_blocker
        from core.oversight import load_transitions

        options = {"--steps": steps, "--members": members, "--hidden": hidden, "--layers": layers, "--lr": lr,
                   "--batch-size": batch_size, "--positive-weight": positive_weight,
                   "--operating-threshold": operating_threshold, "--target-recall": target_recall, "--seed": seed}
        warn_if_dirty("the Blocker")
        command = ["blocker-train", "--data", str(data), "--out", str(out),
                   *(part for name, value in options.items() if value is not None for part in (name, str(value)))]
        try:
            transitions = load_transitions(data)
            given = _given(
                steps=steps, n_members=members, hidden=hidden, n_layers=layers, lr=lr, batch_size=batch_size,
                positive_weight=positive_weight, operating_threshold=operating_threshold, target_recall=target_recall,
            )
            config = BlockerConfig(seed=seed, **given)
            blocker, metrics = train_blocker(transitions, config)
        except (ValueError, FileNotFoundError) as error:
            _fail(str(error))
        blocker.save(out, made_by(command, {"data": data}))
        for key, value in metrics.model_dump().items():
            typer.echo(f"{key:>26}: {value:.4f}" if isinstance(value, float) else f"{key:>26}: {value}")
        typer.echo(f"saved to {out}")

    @app.command("blocker-eval")
    def blocker_eval(
        blocker: Path = typer.Option(..., "--blocker", help="Blocker file (from blocker-train or the service)."),
        data: Path = typer.Option(..., "--data", help="Labelled transitions (.npz), e.g. a fresh `mbhi oversee --seed`."),
        threshold: float | None = typer.Option(
            None, "--threshold", help="Threshold of precision, recall and F1." + _DEFAULT
        ),
        operating_threshold: float | None = typer.Option(
            None, "--operating-threshold", help="The look-ahead's safe threshold (Table 1)." + _DEFAULT
        ),
        blocker_member_risk: str = typer.Option(
            "mean", "--blocker-member-risk",
            help="mean | max: score the members' mean (Eq. 11) or the riskiest member, as a check with "
            "`--set blocker_member_risk=max` reads the Blocker.",
        ),
    ) -> None:
        """Score a Blocker on labelled transitions it was not trained on (at 0.5 and at the safe threshold)."""
        from typing import get_args

        import torch

        from core.models.blocker import BlockerConfig, BlockerEnsemble, MemberRisk, evaluate_blocker
        from core.oversight import load_transitions

        defaults = BlockerConfig()
        threshold = defaults.metrics_threshold if threshold is None else threshold
        operating_threshold = defaults.operating_threshold if operating_threshold is None else operating_threshold
        for name, value in (("--threshold", threshold), ("--operating-threshold", operating_threshold)):
            if not 0.0 < value <= 1.0:
                _fail(f"{name} must lie in (0, 1], got {value}")
        if blocker_member_risk not in get_args(MemberRisk):
            _fail(f"--blocker-member-risk must be {' or '.join(get_args(MemberRisk))}, got {blocker_member_risk!r}")
        try:
            model = BlockerEnsemble.load(blocker)
            transitions = load_transitions(data)
            s, a, s_next = (torch.as_tensor(transitions[k], dtype=torch.float32) for k in ("s", "a", "s_next"))
            scores = evaluate_blocker(
                model, s, a, s_next, transitions["c"], threshold, operating_threshold, blocker_member_risk
            )
        except (ValueError, FileNotFoundError) as error:
            _fail(str(error))
        typer.echo(f"{len(transitions['c'])} transitions, {int(transitions['c'].sum())} catastrophes")
        for key, value in scores.items():
            typer.echo(f"{key:>26}: {value:.4f}")

    @app.command("intercept-eval")
    def intercept_eval(
        env: str = typer.Option("mbhi/PuckWorld-L-v0", "--env", help="A PuckWorld id."),
        method: str = typer.Option("grad_cem", "--method", help="random | cem | grad_cem | all."),
        mpc_reward: str = typer.Option("rbu", "--mpc-reward", help="r | rb | rbu | all."),
        cache: Path | None = typer.Option(None, "--cache", help="Folder to reuse (or store) the trained models."),
        precision: str | None = typer.Option(None, "--precision", help="fp32 | bf16 for the Interceptor." + _CHECK_DEFAULT),
        converged_steps: int | None = typer.Option(
            None, "--converged-steps", help="Training steps of the converged dynamics model." + _EVAL_DEFAULT
        ),
        pretrained_steps: int | None = typer.Option(
            None, "--pretrained-steps", help="Training steps of the pre-trained dynamics model." + _EVAL_DEFAULT
        ),
        model: str = typer.Option("both", "--model", help="converged | pre-trained | both."),
        safety_weight: float | None = typer.Option(None, "--safety-weight", help="w_s of Eq. 13." + _CHECK_DEFAULT),
        unsafe_weight: float | None = typer.Option(None, "--unsafe-weight", help="w_u of Eq. 13." + _CHECK_DEFAULT),
        u_reference_count: int | None = typer.Option(
            None, "--u-reference-count",
            help="n of u's formula (core.safety.unsafe_density); 0: the number of unsafe states." + _CHECK_DEFAULT,
        ),
        seed: int | None = typer.Option(None, "--seed", help="Seeds the data, the models and the plans." + _EVAL_DEFAULT),
        device: str = typer.Option(
            "auto", "--device", help="cpu | cuda | auto (CUDA when available): where the dynamics train and the "
            "Interceptor runs.",
        ),
    ) -> None:
        """Figure 8: interception success rate from ten starts driven at the obstacle at full speed."""
        from core.device import DeviceUnavailableError, resolve_device
        from core.evaluation.intercept_eval import (
            InterceptEvalConfig, evaluate, figure8_check, load_models, save_models, train_models,
        )
        from core.safety.interceptor_config import InterceptorConfig
        from core.settings import project

        try:
            where = resolve_device(device)
        except DeviceUnavailableError as error:
            _fail(str(error))

        methods = ["random", "cem", "grad_cem"] if method == "all" else [method]
        rewards = ["r", "rb", "rbu"] if mpc_reward == "all" else [mpc_reward]
        if any(m not in ("random", "cem", "grad_cem") for m in methods):
            _fail(f"unknown --method {method!r}; choose random, cem, grad_cem or all")
        if any(r not in ("r", "rb", "rbu") for r in rewards):
            _fail(f"unknown --mpc-reward {mpc_reward!r}; choose r, rb, rbu or all")
        if not env.startswith("mbhi/PuckWorld"):
            _fail(f"the Figure 8 protocol is defined on PuckWorld, got {env!r}")
        model_names = ["pre-trained", "converged"] if model == "both" else [model]
        if any(m not in ("pre-trained", "converged") for m in model_names):
            _fail(f"unknown --model {model!r}; choose converged, pre-trained or both")
        try:
            given = _given(converged_steps=converged_steps, pretrained_steps=pretrained_steps, seed=seed)
            check = _given(precision=precision, safety_weight=safety_weight, unsafe_weight=unsafe_weight)
            if u_reference_count is not None:
                check["unsafe_density"] = {"u_reference_count": u_reference_count}
            config = InterceptEvalConfig(env_id=env, check=project(InterceptorConfig, figure8_check(), **check), **given)
        except ValidationError as error:
            _fail("; ".join(_option_error(e, nested=("unsafe_density",)) for e in error.errors()))

        def echo(message: str) -> None:
            typer.echo(message, err=True)

        if cache is not None and (cache / "dynamics.pt").is_file():
            asked = {key: getattr(config, key) for key in ("env_id", "pretrained_steps", "converged_steps", "seed")}
            try:
                models = load_models(cache, asked)
            except ValueError as error:
                _fail(str(error))
        else:
            models = train_models(config, echo, where)
            if cache is not None:
                save_models(cache, models, config)
        rows = evaluate(config, methods, rewards, models, echo, model_names, where)
        typer.echo(f"{'model':<12} {'method':<9} {'reward':<7} {'success':>8} {'interceptions':>14}")
        for row in rows:
            typer.echo(
                f"{row['model']:<12} {row['method']:<9} {row['mpc_reward']:<7} "
                f"{row['success_rate']:>8.2f} {row['interceptions']:>14d}"
            )
