"""Tests of core/safety/unsafe_density.py: the leave-one-out KL u of Eq. 13."""

import numpy as np
import pytest
import torch

from core.safety.unsafe_density import UnsafeDensity, UnsafeDensityConfig


def _cloud(center, n=400, seed=0, scale=0.05):
    rng = np.random.default_rng(seed)
    return (np.asarray(center) + scale * rng.normal(size=(n, len(center)))).astype(np.float32)


def _kl_by_refitting(states, s, ridge):
    """Eq. 13 the long way: fit, refit with s, Gaussian KL (no closed form used)."""
    def fit(x):
        mean = x.mean(0)
        return mean, (x - mean).T @ (x - mean) / len(x) + np.diag(ridge)

    mu0, cov0 = fit(states)
    mu1, cov1 = fit(np.vstack([states, s[None]]))
    inv0 = np.linalg.inv(cov0)
    diff = mu0 - mu1
    return 0.5 * (np.trace(inv0 @ cov1) + diff @ inv0 @ diff - len(mu0)
                  + np.linalg.slogdet(cov0)[1] - np.linalg.slogdet(cov1)[1])


def test_closed_form_matches_the_kl_of_refitted_gaussians():
    states = _cloud([0.5, 0.5, 0.0], n=200).astype(np.float64)
    u = UnsafeDensity(states, UnsafeDensityConfig(ridge=1e-9, u_reference_count=0))
    for s in ([0.5, 0.5, 0.0], [0.7, 0.4, 0.1], [2.0, -1.0, 0.5]):
        s = np.asarray(s)
        expected = _kl_by_refitting(states, s, 1e-9 * states.var(0))
        assert float(u(torch.tensor(s, dtype=torch.float64))) == pytest.approx(expected, rel=1e-3, abs=1e-7)


def test_u_is_near_zero_inside_the_cloud_and_grows_away_from_it():
    u = UnsafeDensity(_cloud([0.5, 0.5]))
    distances = torch.linspace(0.0, 1.0, 11)
    values = u(torch.stack([0.5 + distances, torch.full_like(distances, 0.5)], dim=1))
    assert float(values[0]) < 1e-2 and float(values[-1]) > 1.0
    assert bool((values.diff() > 0).all())
    assert float(values[-1]) > 100 * float(values[1])


def test_u_reference_count_keeps_the_scale_of_u_as_more_unsafe_states_are_logged():
    probes = torch.tensor([[0.6, 0.5], [0.8, 0.5], [1.5, 0.5]])
    few, many = _cloud([0.5, 0.5], n=200, seed=4), _cloud([0.5, 0.5], n=4000, seed=5)
    fixed = [UnsafeDensity(states)(probes) for states in (few, many)]
    assert torch.allclose(fixed[0], fixed[1], rtol=0.3)  # the fits differ by sampling only
    literal = [UnsafeDensity(states, UnsafeDensityConfig(u_reference_count=0))(probes) for states in (few, many)]
    assert bool((literal[0] > 100 * literal[1]).all())  # the literal KL falls as 1 / n^2


def test_gradient_points_away_from_the_cloud():
    u = UnsafeDensity(_cloud([0.5, 0.5]))
    points = torch.tensor([[0.7, 0.5], [0.5, 0.2], [0.3, 0.8], [0.6, 0.6]], requires_grad=True)
    u(points).sum().backward()
    outward = points.detach() - torch.tensor([0.5, 0.5])
    cosine = torch.nn.functional.cosine_similarity(points.grad, outward, dim=1)
    assert bool((cosine > 0.9).all())


def test_mixture_keeps_u_small_at_every_obstacle_and_large_between_them():
    states = np.vstack([_cloud([0.2, 0.5], seed=1), _cloud([0.8, 0.5], seed=2)])
    single = UnsafeDensity(states)
    mixture = UnsafeDensity(states, UnsafeDensityConfig(n_components=2))
    obstacles, between = torch.tensor([[0.2, 0.5], [0.8, 0.5]]), torch.tensor([0.5, 0.5])
    assert float(mixture(obstacles).max()) < 1e-2
    assert float(mixture(between)) > 10 * float(mixture(obstacles).max())
    assert float(single(between)) < float(single(obstacles).min())  # why one Gaussian is not enough


def test_adding_unsafe_states_moves_the_fit():
    u = UnsafeDensity(_cloud([0.5, 0.5]))
    far = torch.tensor([1.5, 0.5])
    before = float(u(far))
    u.add(_cloud([1.5, 0.5], n=400, seed=3))
    assert u.n_states == 800 and float(u(far)) < before


def test_bad_inputs_give_clear_errors():
    with pytest.raises(ValueError, match="at least 2 unsafe states"):
        UnsafeDensity(np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"\(n, obs_dim\)"):
        UnsafeDensity(np.zeros(5))
    with pytest.raises(ValueError, match="width 2"):
        UnsafeDensity(_cloud([0.5, 0.5]))(torch.zeros(3))
