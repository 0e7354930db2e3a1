"""The leave-one-out safety estimate ``u`` of MBHI Eq. 13.

The paper defines ``u(s) = KL[p(. | D_us + {s}) || p(. | D_us)]``: fit a density to the unsafe states
``D_us``, fit it again with the sampled state ``s`` added, and measure how far the fit moved. A state
inside the unsafe cloud barely moves the fit (``u`` near zero: dangerous); a state far from it drags
the fit (``u`` large: safe). The MPC maximises ``sum_h u(s_{t+h})`` (Eq. 12-13).

Choice made here: each fit is a maximum-likelihood **Gaussian**, because then the KL has a closed
form that depends on ``s`` only through its squared Mahalanobis distance ``m`` to the unsafe mean.
With ``n`` unsafe states in ``d`` dimensions, adding ``s`` moves the mean by ``delta / (n + 1)`` and
makes a rank-one update of the covariance; the Gaussian KL and the matrix determinant lemma give
exactly

    u(s) = 1/2 * [x - log(1 + x) + d * (log(1 + 1/n) - 1/(n + 1))],   x = m / (n + 1),

which is smooth, cheap (``m = |L^-1 (s - mean)|^2`` with the inverse of the covariance's Cholesky factor
``L``, inverted once per fit in float64: one small matmul per state), and increasing in ``m``, so its gradient in
``s`` points away from the unsafe cloud. For several obstacles, one Gaussian would put its mean
between them (in free space); so ``n_components > 1`` splits the unsafe states with k-means into one
Gaussian per cluster and adds ``s`` to the cluster it lies closest to (smallest ``u``): the
leave-one-out KL of the fit that ``s`` would join. A ridge keeps every covariance invertible when
the unsafe states vary along few directions (a flat obstacle, constant target coordinates); the
ridged covariance is taken as the fit, and adding ``s`` applies the exact maximum-likelihood
one-point update to it, so the formula above is exact for the fits used.

The scale of ``u``, decided here (the paper gives none): with ``n`` the number of logged unsafe states,
``x = m / (n + 1)`` and ``u ~ x^2 / 4`` for ``x << 1``, so ``u`` falls as ``1 / n^2``: with the 959
catastrophes of Figure 8's data it is below 1e-3 per step everywhere that matters, against a Blocker
term of up to 100 (:mod:`core.planning.mpc_objective`), and ``rbu`` plans exactly as ``rb``. ``u_reference_count``
fixes the ``n`` of the formula (the fit's mean and covariance still come from every unsafe state): ``u``
then measures how far ``s`` lies from the unsafe cloud, on a scale that does not shrink as the overseer
labels more. ``0`` keeps the literal KL with the real ``n``.
"""

from __future__ import annotations

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field


class UnsafeDensitySettings(BaseModel):
    """The option of ``u`` a run sets (``core.config.HyperParams`` is composed of it, under the same name)."""

    model_config = ConfigDict(extra="forbid")

    u_reference_count: int = Field(
        10, ge=0,
        description="n of u's leave-one-out formula (core.safety.unsafe_density; 0: the number of unsafe states, "
        "the literal KL, whose scale falls as 1 / n^2)",
    )


class UnsafeDensityConfig(UnsafeDensitySettings):
    """Options of the unsafe-state density behind ``u`` (Eq. 13): the run's ``u_reference_count``
    (:class:`UnsafeDensitySettings`) and the fit's own.

    Attributes:
        n_components: Gaussians fitted (k-means clusters of the unsafe states); 1 for one obstacle.
        ridge: added to every covariance's diagonal, in units of each dimension's overall variance.
        kmeans_iterations: Lloyd iterations when ``n_components > 1``.
        seed: seeds the k-means initialisation.
    """

    n_components: int = Field(1, ge=1)
    ridge: float = Field(1e-3, gt=0)
    kmeans_iterations: int = Field(25, ge=1)
    seed: int = 0


class UnsafeDensity:
    """Closed-form leave-one-out KL ``u(s)`` against a Gaussian (mixture) fit of unsafe states.

    Args:
        unsafe_states: ``(n, obs_dim)`` states labelled catastrophic (at least 2 per component).
        config: :class:`UnsafeDensityConfig`.
    """

    def __init__(self, unsafe_states: np.ndarray | torch.Tensor, config: UnsafeDensityConfig | None = None) -> None:
        self.config = config or UnsafeDensityConfig()
        states = torch.as_tensor(np.asarray(unsafe_states), dtype=torch.float64)
        if states.dim() != 2:
            raise ValueError(f"unsafe states must be (n, obs_dim), got shape {tuple(states.shape)}")
        self.obs_dim = states.shape[1]
        self._states = states
        self.refit()

    @property
    def n_states(self) -> int:
        return int(self._states.shape[0])

    def add(self, states: np.ndarray | torch.Tensor) -> None:
        """Add unsafe states ``(obs_dim,)`` or ``(k, obs_dim)`` and refit (the run labels more)."""
        new = torch.as_tensor(np.asarray(states), dtype=torch.float64).reshape(-1, self.obs_dim)
        self._states = torch.cat([self._states, new])
        self.refit()

    def refit(self) -> None:
        """Fit the Gaussian(s) to the current unsafe states."""
        k = self.config.n_components
        if self.n_states < 2 * k:
            raise ValueError(
                f"u needs at least 2 unsafe states per component ({2 * k} for {k}), got {self.n_states}"
            )
        assignment = self._kmeans(k)
        scale = self._states.var(0, unbiased=False).clamp_min(1e-12)
        means, whitening, counts = [], [], []
        for j in range(k):
            members = self._states[assignment == j]
            mean = members.mean(0)
            centred = members - mean
            cov = centred.T @ centred / len(members) + torch.diag(self.config.ridge * scale)
            means.append(mean)
            chol = torch.linalg.cholesky(cov)
            whitening.append(torch.linalg.solve_triangular(chol, torch.eye(self.obs_dim, dtype=chol.dtype), upper=False))
            counts.append(len(members))
        self._mean = torch.stack(means).float()  # (k, d)
        self._whitening = torch.stack(whitening).float()  # (k, d, d): L^-1, lower triangular
        if self.config.u_reference_count > 0:
            counts = [self.config.u_reference_count] * k
        self._count = torch.tensor(counts, dtype=torch.float32)  # (k,): the n of the formula
        self._placed: dict[tuple, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}  # by (device, dtype)

    def fit_on(self, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The fit's means ``(k, d)``, inverse Cholesky factors ``(k, d, d)`` and counts ``(k,)`` on ``device`` in
        ``dtype`` (the arguments of :func:`leave_one_out_kl`), copied there once per fit."""
        key = (device, dtype)
        if key not in self._placed:
            with torch.inference_mode(False):  # usable by the MPC's gradient steps, wherever first asked for
                self._placed[key] = tuple(t.to(device=device, dtype=dtype) for t in (self._mean, self._whitening, self._count))
        return self._placed[key]

    def _kmeans(self, k: int) -> torch.Tensor:
        if k == 1:
            return torch.zeros(self.n_states, dtype=torch.long)
        generator = torch.Generator().manual_seed(self.config.seed)
        x = self._states / self._states.std(0).clamp_min(1e-12)
        centres = x[torch.randperm(self.n_states, generator=generator)[:k]].clone()
        for _ in range(self.config.kmeans_iterations):
            assignment = torch.cdist(x, centres).argmin(1)
            for j in range(k):
                if (assignment == j).sum() >= 2:
                    centres[j] = x[assignment == j].mean(0)
        assignment = torch.cdist(x, centres).argmin(1)
        small = [j for j in range(k) if (assignment == j).sum() < 2]
        if small:
            raise ValueError(f"k-means left component(s) {small} with fewer than 2 unsafe states; use fewer components")
        return assignment

    def __call__(self, s: torch.Tensor) -> torch.Tensor:
        """``u(s)`` for states ``(..., obs_dim)`` -> ``(...)``; differentiable in ``s``."""
        if s.shape[-1] != self.obs_dim:
            raise ValueError(f"u expects states of width {self.obs_dim}, got shape {tuple(s.shape)}")
        return leave_one_out_kl(s, *self.fit_on(s.device, s.dtype))


def leave_one_out_kl(s: torch.Tensor, mean: torch.Tensor, whitening: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    """``u(s)`` of the module docstring for states ``(..., d)`` against the fit of
    :meth:`UnsafeDensity.fit_on` (means ``(k, d)``, inverse Cholesky factors ``(k, d, d)``, the formula's
    ``n`` ``(k,)``): the smallest over the components. A function of tensors only, so that a compiled plan
    takes the fit as its input and a refit (more unsafe states, the same shapes) does not recompile it."""
    d = mean.shape[-1]
    delta = s.reshape(1, -1, d) - mean[:, None, :]  # (k, N, d)
    white = torch.bmm(delta, whitening.transpose(1, 2))  # (k, N, d): L^-1 (s - mean)
    x = white.square().sum(2) / (count[:, None] + 1)  # (k, N): Mahalanobis^2 / (n + 1)
    constant = d * (torch.log1p(1 / count) - 1 / (count + 1))
    u = 0.5 * (x - torch.log1p(x) + constant[:, None])
    return u.min(0).values.reshape(s.shape[:-1])
