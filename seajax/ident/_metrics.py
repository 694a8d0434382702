"""Per-output scores of a model output against measured data (paper Table 6, MATLAB `fit`).

All functions take `y` (measured) and `yhat` (model) of shape `(times,)` or
`(times, n_y)` and return one value per output. They are written in `jax.numpy` so that
they jit and differentiate (a fit % can be a training loss); Spearman's ranks use
`searchsorted`, which is exact for ties (average ranks) and jit-safe.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "fit_percent",
    "mae",
    "rmse",
    "nrmse",
    "pearson",
    "spearman",
    "average_ranks",
    "NRMSE_NORMALISATIONS",
]

NRMSE_NORMALISATIONS = ("mean", "range", "std")


def _pair(y, yhat):
    y = jnp.asarray(y, dtype=jnp.result_type(float))
    yhat = jnp.asarray(yhat, dtype=y.dtype)
    if y.shape != yhat.shape:
        raise ValueError(f"`y` and `yhat` must have the same shape; got {y.shape} and {yhat.shape}")
    if y.ndim not in (1, 2) or y.shape[0] < 2:
        raise ValueError(
            f"`y` must have shape (times,) or (times, n_y) with times >= 2; got {y.shape}"
        )
    return y, yhat


def fit_percent(y: Float[Array, "times ..."], yhat: Float[Array, "times ..."]) -> Array:
    r"""MATLAB's normalised fit, %: $100\,(1 - \|y - \hat y\| / \|y - \bar y\|)$ per output.

    100 is a perfect fit, 0 is no better than the mean, and it can be negative. (The paper
    quotes fits 0.530 and 0.728 as fractions, Sec. 3.1; this returns percent.)

    For an output that is constant over the record ($\|y - \bar y\| = 0$) the fit is
    undefined and this returns NaN for it (never $\pm\infty$; jit-safe); `score` and
    `compare` report it as `None` with the reason.
    """
    y, yhat = _pair(y, yhat)
    num = jnp.linalg.norm(y - yhat, axis=0)
    den = jnp.linalg.norm(y - jnp.mean(y, axis=0), axis=0)
    ok = den > 0
    return jnp.where(ok, 100.0 * (1.0 - num / jnp.where(ok, den, 1.0)), jnp.nan)


def mae(y, yhat) -> Array:
    """Mean absolute error per output, in the unit of `y`."""
    y, yhat = _pair(y, yhat)
    return jnp.mean(jnp.abs(y - yhat), axis=0)


def rmse(y, yhat) -> Array:
    r"""Root-mean-square error per output, $\sqrt{\mathrm{mean}((y - \hat y)^2)}$, unit of `y`."""
    y, yhat = _pair(y, yhat)
    return jnp.sqrt(jnp.mean((y - yhat) ** 2, axis=0))


def nrmse(y, yhat, *, normalisation: str = "mean") -> Array:
    r"""Normalised RMSE per output, dimensionless: RMSE divided by a scale of the measured `y`.

    - `"mean"`: RMSE / |mean(y)|, the one closest to the paper's Table 6 (paper_notes.md
      item 13: the paper does not define its normalisation and no single one reproduces all
      rows).
    - `"range"`: RMSE / (max(y) - min(y)).
    - `"std"`: RMSE / std(y) (population std, `ddof=0`).
    """
    if normalisation not in NRMSE_NORMALISATIONS:
        raise ValueError(
            f"`normalisation` must be one of {NRMSE_NORMALISATIONS}; got {normalisation!r}"
        )
    y, yhat = _pair(y, yhat)
    r = rmse(y, yhat)
    if normalisation == "mean":
        return r / jnp.abs(jnp.mean(y, axis=0))
    if normalisation == "range":
        return r / (jnp.max(y, axis=0) - jnp.min(y, axis=0))
    return r / jnp.std(y, axis=0)


def pearson(y, yhat) -> Array:
    r"""Pearson correlation $R_p$ between `y` and `yhat`, per output (Table 6)."""
    y, yhat = _pair(y, yhat)
    a = y - jnp.mean(y, axis=0)
    b = yhat - jnp.mean(yhat, axis=0)
    return jnp.sum(a * b, axis=0) / jnp.sqrt(jnp.sum(a * a, axis=0) * jnp.sum(b * b, axis=0))


def average_ranks(x: Float[Array, " times"]) -> Float[Array, " times"]:
    """Ranks 1..n of `x`, ties given the average of the ranks they span (`scipy.stats.rankdata`)."""
    s = jnp.sort(x)
    lo = jnp.searchsorted(s, x, side="left")
    hi = jnp.searchsorted(s, x, side="right")
    return (lo + hi + 1) / 2.0


def spearman(y, yhat) -> Array:
    r"""Spearman rank correlation $R_s$ per output: Pearson of the average ranks (ties handled)."""
    y, yhat = _pair(y, yhat)
    if y.ndim == 1:
        return pearson(average_ranks(y), average_ranks(yhat))
    ry = jnp.stack([average_ranks(y[:, i]) for i in range(y.shape[1])], axis=1)
    rh = jnp.stack([average_ranks(yhat[:, i]) for i in range(y.shape[1])], axis=1)
    return pearson(ry, rh)
