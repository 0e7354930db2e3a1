"""benchmarks/envs.py: the throughput figures (their shape only; speeds are not asserted)."""

from __future__ import annotations

import pytest

import envs
from benchmarks import envs as bench


def test_figures_report_every_env_through_gymnasium_make():
    figures = bench.figures(quick=True)
    assert set(figures) == {"env_steps_per_s", "pybullet_ant_bare_steps_per_s"}
    assert set(figures["env_steps_per_s"]) == set(envs.ENV_IDS)
    assert all(v > 0 for v in figures["env_steps_per_s"].values())
    assert figures["pybullet_ant_bare_steps_per_s"] > 0


def test_steps_per_second_refuses_no_steps():
    with pytest.raises(ValueError, match="n_steps"):
        bench.steps_per_second(envs.PUCKWORLD_L, 0)
