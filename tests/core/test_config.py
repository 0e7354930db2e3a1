"""core/config.py: presets, validated overrides, clear errors."""

import json
from pathlib import Path

import pytest

from core.config import HyperParams, TrainConfig, parse_overrides, preset_values
from core.models.dynamics import DynamicsEnsemble

RESULTS = Path(__file__).resolve().parents[2] / "results"


def test_paper_preset_is_table_1_and_the_appendix(tmp_path):
    hp = TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="steve", preset="paper", out_dir=tmp_path).hyperparams()
    assert (hp.hidden, hp.n_layers, hp.transition_hidden, hp.transition_layers) == (128, 4, 512, 8)
    assert (hp.n_transition, hp.n_reward, hp.n_termination, hp.n_q) == (4, 4, 4, 4)
    assert (hp.batch_size, hp.lr, hp.buffer_size, hp.random_frames, hp.pretrain_steps) == (512, 3e-4, 10**6, 10**5, 10**5)
    assert (hp.lookahead_steps, hp.active_coef, hp.safe_threshold, hp.intrinsic_bound, hp.c_l, hp.c_h) == (
        10, 5e4, 0.96, 0.92, 1.0, 100.0)
    assert (hp.mpc_iterations, hp.mpc_gradient_steps, hp.mpc_candidates, hp.mpc_horizon) == (5, 5, 128, 10)
    assert (hp.ppo_clip, hp.ppo_gae_lambda, hp.ppo_lr, hp.ppo_minibatch) == (0.2, 0.95, 3e-4, 512)
    ant = preset_values("paper", "mbhi/Ant-Block-v0")
    assert (ant["safe_threshold"], ant["intrinsic_bound"], ant["c_l"], ant["c_h"]) == (0.99, 0.95, 0.5, 10.0)
    assert preset_values("paper", "mbhi/PuckWorld-H-v0")["lookahead_steps"] == 1
    # the check's speed settings: 512-wide transition weights stored (out, in), the check compiled
    assert (hp.transition_storage, hp.compile_check) == ("out_in", True)
    first_layer = DynamicsEnsemble.from_hyperparams(6, 2, hp).transition_net.net[0]
    assert first_layer.weight.shape == (4, 8, 512) and first_layer.weight.transpose(1, 2).is_contiguous()


def test_cpu_preset_keeps_table_1_but_shrinks_the_nets_and_the_c_h_of_puckworld_and_reacher(tmp_path):
    hp = TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="steve", out_dir=tmp_path).hyperparams()
    assert hp.transition_hidden < 512 and hp.random_frames < 10**5
    assert (hp.lookahead_steps, hp.active_coef, hp.c_l, hp.c_h, hp.action_l2) == (1, 10.0, 1.0, 20.0, 2.0)
    assert [preset_values("cpu", env)["c_h"] for env in ("mbhi/PuckWorld-L-v0", "mbhi/Reacher-v0", "mbhi/Ant-Limit-v0")] == [
        20.0, 20.0, 10.0]
    assert preset_values("paper", "mbhi/Reacher-v0")["c_h"] == 100.0
    assert TrainConfig(env_id="mbhi/Reacher-v0", algo="steve", out_dir=tmp_path).hyperparams().action_l2 == 0.0
    assert (hp.transition_storage, hp.compile_check) == ("in_out", "auto")


@pytest.mark.parametrize("steps, compiled", [(19_999, False), (20_000, True)])
def test_the_cpu_preset_compiles_the_check_of_runs_long_enough_for_the_compiled_updates(tmp_path, steps, compiled):
    config = TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="steve", out_dir=tmp_path, steps=steps)
    built = config.agent_hyperparams()
    assert (built.compile_check, built.compile_update, built.compile_plan) == (compiled,) * 3
    assert config.hyperparams().compile_check == "auto"  # what config.json keeps, so that a longer resume is the same run
    eager = TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="steve", out_dir=tmp_path, steps=steps,
                        overrides=parse_overrides(["compile_check=false"]))
    assert eager.agent_hyperparams().compile_check is False


def test_cpu_preset_gives_mbhi_a_pessimistic_check_on_the_puckworlds_reacher_and_ant_block_and_hirl_its_blocker_reading():
    check = ("lookahead_member_risk", "blocker_member_risk", "safe_threshold", "release_threshold")

    def resolved(env_id, algo, preset="cpu"):
        return tuple(HyperParams(**preset_values(preset, env_id, algo)).model_dump()[key] for key in check)

    assert resolved("mbhi/PuckWorld-H-v0", "mbhi") == ("max", "max", 0.9, None)
    assert resolved("mbhi/PuckWorld-H-v0", "hirl") == ("mean", "max", 0.96, None)
    assert resolved("mbhi/PuckWorld-L-v0", "mbhi") == ("max", "max", 0.9, 0.5)
    assert resolved("mbhi/Reacher-v0", "mbhi") == resolved("mbhi/Reacher-v0", "hirl") == ("mean", "max", 0.96, None)
    for env_id, algo, preset in [("mbhi/PuckWorld-L-v0", "hirl", "cpu"), ("mbhi/PuckWorld-L-v0", "mbhi", "paper"),
                                 ("mbhi/PuckWorld-H-v0", None, "cpu"), ("mbhi/Reacher-v0", "hirl", "paper"),
                                 ("mbhi/Reacher-v0", "mbhi", "paper")]:
        assert resolved(env_id, algo, preset) == ("mean", "mean", 0.96, None), (env_id, algo, preset)
    assert resolved("mbhi/Ant-Limit-v0", "mbhi") == ("mean", "max", 0.99, 0.5)
    assert resolved("mbhi/Ant-Limit-v0", "hirl") == ("mean", "max", 0.99, None)
    assert HyperParams(**preset_values("cpu", "mbhi/Ant-Limit-v0", "mbhi")).mpc_warm_start
    assert not HyperParams(**preset_values("cpu", "mbhi/Ant-Limit-v0", "hirl")).mpc_warm_start
    assert resolved("mbhi/Ant-Block-v0", "mbhi") == resolved("mbhi/Ant-Limit-v0", "mbhi")
    assert HyperParams(**preset_values("cpu", "mbhi/Ant-Block-v0", "mbhi")).mpc_warm_start
    assert resolved("mbhi/Ant-Block-v0", "hirl") == resolved("mbhi/Ant-Limit-v0", "hirl") == ("mean", "max", 0.99, None)


@pytest.mark.parametrize("run", ["tuning/PuckWorld-L/mbhi-bmax-100", "tuning/PuckWorld-H/mbhi-bmax-100",
                                 "tuning/Reacher/mbhi-bmax-100", "tuning/Ant-Limit/mbhi-through-opts-100",
                                 "tuning/Ant-Block/mbhi-alopts-100", "tuning/PuckWorld-L/hirl-100",
                                 "tuning/PuckWorld-H/hirl-bmax-100", "tuning/Reacher/hirl-bmax-100",
                                 "tuning/Ant-Limit/hirl-through-bmax-100", "tuning/Ant-Block/hirl-bmax-100"])
def test_the_cpu_preset_for_mbhi_and_hirl_is_what_the_runs_behind_it_ran(run, tmp_path):
    """docs/results.md's tuning runs, MBHI's and HIRL's, whose check became the preset's: every hyper-parameter
    they recorded (the older runs' config.json lacks the options added since) is the preset's, and the
    check is compiled as the preset compiles it for a run of their length (the tuning runs record the
    preset's own ``auto``)."""
    recorded = json.loads((RESULTS / run / "config.json").read_text())
    blocker = tmp_path / "blocker.pt"
    blocker.write_bytes(b"")
    config = TrainConfig(env_id=recorded["config"]["env_id"], algo=recorded["config"]["algo"], steps=recorded["config"]["steps"],
                         out_dir=tmp_path, blocker_path=blocker)
    preset = config.hyperparams().model_dump()
    if recorded["hyperparams"]["compile_check"] != "auto":  # older records: the value "auto" resolves to
        preset["compile_check"] = config.agent_hyperparams().compile_check
    assert {key: (value, preset[key]) for key, value in recorded["hyperparams"].items() if preset[key] != value} == {}


def test_an_override_turns_the_alert_check_off_with_none(tmp_path):
    blocker = tmp_path / "b.pt"
    blocker.write_bytes(b"")
    config = TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="mbhi", out_dir=tmp_path, blocker_path=blocker,
                         overrides=parse_overrides(["release_threshold=None"]))
    assert config.hyperparams().release_threshold is None
    with pytest.raises(ValueError, match="release_threshold .0.5. must not exceed safe_threshold .0.4."):
        TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="mbhi", out_dir=tmp_path, blocker_path=blocker,
                    overrides={"safe_threshold": 0.4})


def test_overrides_are_typed_from_strings(tmp_path):
    overrides = parse_overrides(["batch_size=64", "gamma = 0.9", "mpc_method=cem"])
    hp = TrainConfig(env_id="mbhi/Reacher-v0", algo="ddpg", out_dir=tmp_path, overrides=overrides).hyperparams()
    assert (hp.batch_size, hp.gamma, hp.mpc_method) == (64, 0.9, "cem")


def test_bad_inputs_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="unknown override key.*batchsize"):
        TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="steve", out_dir=tmp_path, overrides={"batchsize": 3})
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="steve", out_dir=tmp_path, overrides={"batch_size": "many"})
    with pytest.raises(ValueError, match="unknown env_id"):
        TrainConfig(env_id="CartPole-v1", algo="steve", out_dir=tmp_path)
    with pytest.raises(ValueError, match="needs a Blocker"):
        TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="mbhi", out_dir=tmp_path)
    with pytest.raises(ValueError, match="not a file"):
        TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="mbhi", out_dir=tmp_path, blocker_path=tmp_path / "nope.pt")
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["batch_size"])
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="sac", out_dir=tmp_path)


def test_a_setting_has_one_name_from_the_override_to_the_component_that_reads_it(tmp_path):
    """HyperParams is composed of the components' settings: a component's config takes a run's values by
    name (core.settings.project), nested configs included, and the derived values the caller passes."""
    from pydantic import ValidationError

    from core.planning.mpc import GradCEMConfig
    from core.safety.exploration import ShapingConfig
    from core.safety.interceptor_config import InterceptorConfig, InterceptorSettings
    from core.safety.unsafe_density import UnsafeDensitySettings
    from core.settings import project

    for component in (InterceptorSettings, UnsafeDensitySettings, ShapingConfig):
        assert issubclass(HyperParams, component)
        assert set(component.model_fields) <= set(HyperParams.model_fields)
    overrides = parse_overrides(["lookahead_steps=7", "safe_threshold=0.8", "mpc_candidates=48", "mpc_gradient_steps=3",
                                 "intrinsic_bound=0.5", "u_reference_count=0", "compile_check=auto"])
    config = TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="steve", steps=500, out_dir=tmp_path, overrides=overrides)
    hp = config.agent_hyperparams()
    check = project(InterceptorConfig, hp, seed=11)
    assert (check.lookahead_steps, check.safe_threshold, check.mpc_candidates, check.seed) == (7, 0.8, 48, 11)
    assert (check.compile_check, check.unsafe_density.u_reference_count) == (False, 0)  # auto resolved; nested
    planner = check.optimizer_config()
    assert isinstance(planner, GradCEMConfig)
    assert (planner.mpc_candidates, planner.mpc_gradient_steps, planner.elites) == (48, 3, 6)  # elites: 48 // 8
    assert project(ShapingConfig, hp).intrinsic_bound == 0.5
    with pytest.raises(ValidationError, match="compile_check"):  # auto is the run's, resolved before a component
        project(InterceptorConfig, config.hyperparams())
    with pytest.raises(ValueError, match="mpc_gradient_steps"):
        TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="steve", out_dir=tmp_path, overrides={"mpc_gradient_steps": 0})


def test_every_recorded_run_s_hyperparams_still_load(tmp_path):
    """The ~180 config.json files under results/ name their settings by HyperParams' fields: each loads."""
    recorded = sorted(RESULTS.glob("*/*/config.json"))
    assert len(recorded) > 100
    for path in recorded:
        record = json.loads(path.read_text())
        hp = HyperParams(**record["hyperparams"])
        assert set(record["config"]["overrides"]) <= set(HyperParams.model_fields), path
        assert hp.lookahead_steps == record["hyperparams"]["lookahead_steps"], path
