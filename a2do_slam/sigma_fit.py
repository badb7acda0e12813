"""Quantile regression of log |error| on features: the sigma fits of the priors (frontend) and of
KISS-ICP (backend) share it.

Per axis, the 68.27th percentile of log |error| given the features, an exact linear program
(minimise sum(q u+ + (1 - q) u-) subject to X w + u+ - u- = log |error|); quantiles commute with
the monotone log, so about as many errors fall inside the fitted sigma as a Gaussian's would.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

COVERAGE_1SIGMA = 0.6827  # of a Gaussian
MIN_STEPS_PER_PARAMETER = 10  # steps a fit needs, per parameter of an axis
MIN_FEATURE_SPREAD = 0.01  # a feature's standard deviation over the fit's steps below which it is left out

log = logging.getLogger(__name__)


def fit_log_sigma(
    x: np.ndarray, abs_errors: np.ndarray, quantile: float = COVERAGE_1SIGMA, what: str = "the prior",
    min_steps_per_parameter: int = MIN_STEPS_PER_PARAMETER,
) -> tuple[np.ndarray, np.ndarray]:
    """weight (A, F) and bias (A,) of log sigma per axis from features x (N, F) and errors (N, A)."""
    x = np.asarray(x, dtype=np.float64)
    need = min_steps_per_parameter * (x.shape[1] + 1)
    if len(x) < need:
        raise ValueError(f"only {len(x)} steps with {what} to fit its sigma on; need {need}")
    mean, std = x.mean(0), x.std(0)
    # A feature that does not vary over the fit's steps says nothing: weight 0 (a blocked cover's
    # seen share where no drive had one), instead of a weight that only the solver's noise decides.
    flat = std < MIN_FEATURE_SPREAD
    if flat.any():
        log.warning("%s sigma: %d of %d features do not vary over the %d steps (spread < %g): fitted with weight 0", what, flat.sum(), len(std), len(x), MIN_FEATURE_SPREAD)
    std = np.where(flat, 1.0, std)
    X = np.hstack([np.where(flat, 0.0, (x - mean) / std), np.ones((len(x), 1))])  # (N, F + 1), normalised for the solver
    abs_errors = np.abs(np.asarray(abs_errors, dtype=np.float64))
    N, P = X.shape
    A_eq = sparse.hstack([sparse.csr_matrix(X), sparse.identity(N), -sparse.identity(N)]).tocsr()
    cost = np.r_[np.zeros(P), np.full(N, quantile), np.full(N, 1.0 - quantile)]
    bounds = [(None, None)] * P + [(0.0, None)] * (2 * N)
    axes = abs_errors.shape[1]
    weight, bias = np.zeros((axes, x.shape[1])), np.zeros(axes)
    for axis in range(axes):
        y = np.log(np.maximum(abs_errors[:, axis], 1e-7))
        result = linprog(cost, A_eq=A_eq, b_eq=y, bounds=bounds, method="highs")
        if not result.success:
            raise RuntimeError(f"the quantile regression of {what}'s sigma failed on axis {axis}: {result.message}")
        w = result.x[:P].copy()
        w[:-1][flat] = 0.0  # its column is zero: the solver may leave any value there
        weight[axis] = w[:-1] / std  # back to the unnormalised features
        bias[axis] = w[-1] - (mean * weight[axis]).sum()
    return weight, bias
