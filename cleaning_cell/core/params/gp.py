"""Gaussian-process regression of cleaning performance over the operation parameters (§VIII),
and the selection of the next experiment.

The GP works on the unit cube (inputs scaled to their bounds): scikit-learn's
GaussianProcessRegressor with a constant x anisotropic Matern(nu = 5/2) kernel (one length scale
per parameter, at least :data:`MIN_LENGTH_SCALE`) plus a WhiteKernel (the run-to-run noise of an
experiment), normalised targets, hyperparameters by maximum likelihood with seeded restarts.

Exploration: a seeded Latin hypercube (scipy.stats.qmc) of ``n_explore`` points.
Exploitation (the paper's rule): of a dense candidate set, keep those whose probability of
reaching the desired performance, P(C_p >= Y_th) = 1 - Phi((Y_th - mu) / sigma), is at least
P_th; of those, run the one with the largest **expected improvement** over the best predicted
value so far. Why EI and not the expected cleaning rate: P_th already restricts the choice to
candidates that plausibly clean well enough; EI then trades the mean against the uncertainty, so
the N exploitation experiments both refine the optimum and do not all sit on one point, and it
needs no model of time. When the user asks for the cleaning rate as the objective, EI is taken
on a second GP of the rate (area per second), the P_th filter still on C_p.
If no candidate reaches P_th (early, or Y_th out of reach), the filter is dropped and the
candidate of largest EI is run (pure expected improvement until the GP believes Y_th reachable).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import norm, qmc


def latin_hypercube(n: int, dim: int, seed: int) -> NDArray[np.float64]:
    """(n, dim) seeded Latin hypercube in the unit cube (scipy.stats.qmc, scrambled)."""
    if n < 0 or dim < 1:
        raise ValueError(f'latin_hypercube: n >= 0 and dim >= 1, got n={n}, dim={dim}')
    if n == 0:
        return np.zeros((0, dim))
    return qmc.LatinHypercube(d=dim, seed=np.random.default_rng(seed)).random(n)


def candidate_set(n: int, dim: int, seed: int, around: ArrayLike | None = None,
                  local_fraction: float = 0.3, local_scale: float = 0.08
                  ) -> NDArray[np.float64]:
    """(n, dim) dense candidates in the unit cube: a seeded scrambled Sobol set, plus a
    fraction of Gaussian perturbations (sigma ``local_scale``) of the points ``around``
    ((k, dim), e.g. the best experiments), clipped into the cube."""
    rng = np.random.default_rng(seed)
    n_local = 0 if around is None or len(np.atleast_2d(around)) == 0 else int(n * local_fraction)
    m = int(2 ** np.ceil(np.log2(max(n - n_local, 2))))
    glob = qmc.Sobol(d=dim, seed=rng).random(m)[:n - n_local]
    if not n_local:
        return glob
    a = np.atleast_2d(np.asarray(around, float))
    loc = a[rng.integers(0, len(a), n_local)] + rng.normal(0.0, local_scale, (n_local, dim))
    return np.vstack([glob, np.clip(loc, 0.0, 1.0)])


#: Least length scale (unit cube). With ~10-20 noisy experiments in 5 dimensions, maximum
#: likelihood otherwise explains the run-to-run noise by a length scale of a few hundredths
#: in one parameter with the white noise at its lower bound (seen on the coupon: 0.048 in
#: stiffness, noise 1e-4): the GP then predicts the prior mean between the experiments and
#: exploitation wanders. 0.1 (a tenth of a bound's range) keeps it from fitting the noise.
MIN_LENGTH_SCALE = 0.1


class PerformanceGP:
    """GP of one objective over the unit cube (d,). ``fit`` then ``predict``."""

    def __init__(self, dim: int, seed: int, restarts: int = 4):
        from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: PLC0415
        from sklearn.gaussian_process.kernels import (  # noqa: PLC0415
            ConstantKernel,
            Matern,
            WhiteKernel,
        )

        kernel = (ConstantKernel(1.0, (1e-2, 1e2))
                  * Matern(length_scale=np.full(dim, 0.3),
                           length_scale_bounds=(MIN_LENGTH_SCALE, 20.0), nu=2.5)
                  + WhiteKernel(noise_level=1e-2, noise_level_bounds=(1e-4, 1.0)))
        self.dim = dim
        self.gp = GaussianProcessRegressor(kernel=kernel, normalize_y=True,
                                           n_restarts_optimizer=restarts,
                                           random_state=int(seed))
        self.fitted = False

    def fit(self, U: ArrayLike, y: ArrayLike) -> PerformanceGP:
        """U (n, d) unit-cube inputs, y (n,) observed values (n >= 2)."""
        U = np.asarray(U, float)
        y = np.asarray(y, float).reshape(-1)
        if U.ndim != 2 or U.shape[1] != self.dim or len(U) != len(y) or len(y) < 2:
            raise ValueError(f'PerformanceGP.fit: need (n, {self.dim}) inputs and (n,) values, '
                             f'n >= 2; got {U.shape}, {y.shape}')
        if not np.isfinite(y).all():
            raise ValueError('PerformanceGP.fit: values must be finite')
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')   # ConvergenceWarning at a bound: harmless here
            self.gp.fit(U, y)
        self.fitted = True
        return self

    def predict(self, U: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(mean (n,), std (n,)) at U (n, d); the std includes the experiment noise."""
        mean, std = self.gp.predict(np.atleast_2d(np.asarray(U, float)), return_std=True)
        return mean, np.maximum(std, 1e-9)

    def length_scales(self) -> NDArray[np.float64]:
        """(d,) fitted length scales (unit-cube units)."""
        return np.asarray(self.gp.kernel_.k1.k2.length_scale, float).reshape(-1)

    def noise_level(self) -> float:
        """Fitted white-noise variance (in normalised-target units x the target variance)."""
        return float(self.gp.kernel_.k2.noise_level) * float(self.gp._y_train_std) ** 2


def probability_at_least(mean: ArrayLike, std: ArrayLike, threshold: float
                         ) -> NDArray[np.float64]:
    """P(y >= threshold) under N(mean, std^2), elementwise."""
    return norm.sf((threshold - np.asarray(mean, float)) / np.asarray(std, float))


def expected_improvement(mean: ArrayLike, std: ArrayLike, best: float, xi: float = 0.01
                         ) -> NDArray[np.float64]:
    """EI = (mu - best - xi) Phi(z) + sigma phi(z), z = (mu - best - xi) / sigma."""
    mu, s = np.asarray(mean, float), np.asarray(std, float)
    d = mu - best - xi
    z = d / s
    return d * norm.cdf(z) + s * norm.pdf(z)


@dataclass(frozen=True)
class Selection:
    """The chosen candidate u (d,) and why: predicted C_p mean / std, P(C_p >= Y_th), EI, how
    many candidates passed P_th (of how many), the rule used."""

    u: NDArray[np.float64]
    mean: float
    std: float
    probability: float
    ei: float
    n_feasible: int
    n_candidates: int
    rule: str


def select_next(gp_cp: PerformanceGP, candidates: ArrayLike, y_th: float, p_th: float,
                best: float, gp_objective: PerformanceGP | None = None) -> Selection:
    """The paper's exploitation rule (module docstring) over ``candidates`` (n, d).

    ``best``: the best predicted objective value among the experiments so far (the incumbent
    EI improves on); ``gp_objective``: the objective's GP when it is not C_p."""
    C = np.atleast_2d(np.asarray(candidates, float))
    mu, sd = gp_cp.predict(C)
    prob = probability_at_least(mu, sd, y_th)
    if gp_objective is None:
        mo, so = mu, sd
    else:
        mo, so = gp_objective.predict(C)
    ei = expected_improvement(mo, so, best)
    feasible = prob >= p_th
    if feasible.any():
        idx = np.flatnonzero(feasible)
        k = int(idx[np.argmax(ei[idx])])
        rule = f'max EI of the {int(feasible.sum())} with P(C_p >= {y_th:g}) >= {p_th:g}'
    else:
        k = int(np.argmax(ei))
        rule = f'no candidate has P(C_p >= {y_th:g}) >= {p_th:g}: max EI of all'
    return Selection(C[k].copy(), float(mu[k]), float(sd[k]), float(prob[k]), float(ei[k]),
                     int(feasible.sum()), len(C), rule)
