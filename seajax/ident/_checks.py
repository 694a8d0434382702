r"""Checks of what a record can identify: warning categories, persistent excitation.

**Warnings** (all subclasses of `IdentificationWarning`, itself a `UserWarning`, so one
`warnings.simplefilter("error", IdentificationWarning)` turns them all into errors):

- `ExcitationWarning`: an input is not persistently exciting of the order a model family
  needs (its input-dependent parameters are then not determined by the data).
- `ConstantOutputWarning`: an output is constant over the estimation block (the models
  can only predict that constant).
- `UndefinedScoreWarning`: a score is undefined (a fit % of a constant measured output,
  a correlation with a constant or diverged model output); it is reported as `None`
  with its reason, never as NaN.
- `ShortRecordWarning`: fewer than `MIN_SCORED` (50) scored samples, or fewer than
  `SAMPLES_PER_PARAMETER` (10) estimation samples per model parameter.

**Persistent excitation.** An input $u$ (after removing its mean when the identifier
detrends) is persistently exciting of order $n$ if its $n$-row Hankel matrix
$H_n = [u(t), u(t-1), \dots, u(t-n+1)]$ over the record has full rank $n$ (for $m$
inputs jointly: the block Hankel matrix with $n$ block rows has rank $nm$), i.e. the
sample covariance $R_n = H_n H_n^T / N$ (the Toeplitz matrix of the input's
autocorrelation) is nonsingular. Numerically: the smallest singular value of $H_n$ is
above `PE_RTOL` $=\sqrt{\varepsilon_{64}} \approx 1.5\cdot10^{-8}$ of its largest, so
that $\mathrm{cond}(R_n) < 1/\varepsilon_{64}$ and the normal equations of the input
regressors are not singular in float64. Each input column is scaled to unit RMS first
(the joint rank does not depend on units). Noise counts as excitation: a sine stored
with 6 significant digits is "exciting" at the quantisation level; the check catches
signals that are exactly too poor (constants, a few sines, periodic signals of short
period, collinear inputs), not a low signal-to-noise ratio.

Orders the families need (on the fitted model): ARX and ARMAX `nb` (the input lags they
regress on: those regressors are linearly independent only if $u$ is persistently
exciting of order `nb`, the classical condition for the least-squares ARX estimate);
a state-space model of order $n_x$: $2 n_x$ (an order-$n_x$ transfer function has
$2 n_x$ free coefficients: the usual sufficient condition for an informative open-loop
experiment, Ljung, *System Identification*, 1999, ch. 13); NARX networks `nb`, a
necessary condition only (the network's nonlinear terms need more).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._data import experiments

__all__ = [
    "IdentificationWarning",
    "ExcitationWarning",
    "ConstantOutputWarning",
    "UndefinedScoreWarning",
    "ShortRecordWarning",
    "excitation_order",
    "is_int",
    "require_ints",
    "PE_RTOL",
    "MIN_SCORED",
    "SAMPLES_PER_PARAMETER",
]

PE_RTOL = float(np.sqrt(np.finfo(np.float64).eps))
MIN_SCORED = 50
SAMPLES_PER_PARAMETER = 10


class IdentificationWarning(UserWarning):
    """Base class of the warnings of `seajax.ident` about what a record can identify."""


class ExcitationWarning(IdentificationWarning):
    """An input is not persistently exciting of the order a model family needs."""


class ConstantOutputWarning(IdentificationWarning):
    """An output is constant over the estimation data: there is no response to identify."""


class UndefinedScoreWarning(IdentificationWarning):
    """A score is undefined (e.g. the fit % of a constant output) and reported as None."""


class ShortRecordWarning(IdentificationWarning):
    """Too few scored samples, or too few estimation samples per parameter."""


def is_int(value, minimum: int) -> bool:
    """`value` is an int (a Python or NumPy integer, not a bool) >= `minimum`."""
    return not isinstance(value, bool) and isinstance(value, (int, np.integer)) and value >= minimum


NONLINEAR_INPUTS = ("all", "outputs")
"""What the network of `nn` and of `neural_ss` sees (their `nonlinear`): every input of
the model, or only the outputs (the model linear in the input)."""


def check_nonlinear(nonlinear) -> None:
    """`ValueError` unless `nonlinear` is one of `NONLINEAR_INPUTS`."""
    if nonlinear not in NONLINEAR_INPUTS:
        raise ValueError(f"`nonlinear` must be one of {NONLINEAR_INPUTS}; got {nonlinear!r}")


def require_ints(*checks: tuple[str, object, int]) -> None:
    """`ValueError` naming the first `(name, value, minimum)` whose value is not an int >=
    its minimum (the check of every count and order argument in `seajax.ident`)."""
    for name, value, minimum in checks:
        if not is_int(value, minimum):
            raise ValueError(f"`{name}` must be an int >= {minimum}; got {value!r}")


def _windows(U: Sequence[np.ndarray], k: int) -> int:
    return sum(max(u.shape[0] - k + 1, 0) for u in U)


def _lags(U: Sequence[np.ndarray], cols: Sequence[int], k: int) -> np.ndarray:
    """Rows [u(t), u(t-1), ..., u(t-k+1)] (lag-major) of every experiment, stacked."""
    blocks = [
        np.concatenate([u[k - 1 - j : u.shape[0] - j][:, cols] for j in range(k)], axis=1)
        for u in U
        if u.shape[0] >= k
    ]
    return np.concatenate(blocks)


def _pe_order(Ht: np.ndarray, k: int, m: int, rtol: float) -> tuple[int, float]:
    """Largest n <= k whose n-block-row Hankel matrix (first n m columns of `Ht`) has full
    rank, and s_min / s_max of the first one that has not (1.0 if none up to k).

    One QR of `Ht`; the singular values of its leading n m columns are those of
    R[:nm, :nm]. Columns are scaled to unit RMS first.
    """
    scale = np.sqrt(np.mean(Ht[:, :m] ** 2, axis=0))
    if np.any(scale == 0):
        return 0, 0.0
    R = np.linalg.qr(Ht / np.tile(scale, k), mode="r")
    for n in range(1, k + 1):
        s = np.linalg.svd(R[: n * m, : n * m], compute_uv=False)
        ratio = float(s[-1] / s[0]) if s[0] > 0 else 0.0
        if not ratio > rtol:
            return n - 1, ratio
    return k, 1.0


def excitation_order(
    data,
    *,
    max_order: int,
    detrend: bool = True,
    rtol: float = PE_RTOL,
) -> dict:
    """Orders of persistent excitation of the inputs of `data` (see the module docstring).

    **Arguments:** `data`: an `IOData` or a sequence of them (experiments: their windows
    are pooled, none straddles two experiments); `max_order`: the largest order checked;
    `detrend`: remove each input's mean first (as the identifiers with `detrend=True`
    do; then a constant input is of order 0); `rtol`: the rank tolerance.

    **Returns:** `{"inputs": {name: order}, "joint": order, "checked_up_to": k, "ratio":
    {name: r}, "joint_ratio": r}`: each order is the largest `n <= k` the input (all
    inputs together for `"joint"`) is persistently exciting of, `r` the s_min / s_max of
    the first rank-deficient Hankel matrix (1.0 if none up to `k`). `k` is `max_order`,
    or less on a record too short for a full-rank Hankel matrix of that many block rows.
    """
    require_ints(("max_order", max_order, 1))
    if not (isinstance(rtol, (int, float, np.floating)) and 0 < rtol < 1):
        raise ValueError(f"`rtol` must be a number in (0, 1); got {rtol!r}")
    exps = experiments(data)
    U = [np.asarray(d.u, dtype=float) for d in exps]
    if detrend:
        mean = np.concatenate(U).mean(0)
        U = [u - mean for u in U]
    names = exps[0].input_names
    m = U[0].shape[1]
    k = int(max_order)
    while k > 0 and _windows(U, k) < k * m:
        k -= 1
    if k == 0:
        zero = {nm: 0 for nm in names}
        return {
            "inputs": zero,
            "joint": 0,
            "checked_up_to": 0,
            "ratio": {nm: 0.0 for nm in names},
            "joint_ratio": 0.0,
        }
    per, ratio = {}, {}
    for j, nm in enumerate(names):
        per[nm], ratio[nm] = _pe_order(_lags(U, [j], k), k, 1, rtol)
    if m > 1:
        joint, jratio = _pe_order(_lags(U, list(range(m)), k), k, m, rtol)
    else:
        joint, jratio = per[names[0]], ratio[names[0]]
    return {
        "inputs": per,
        "joint": int(joint),
        "checked_up_to": k,
        "ratio": ratio,
        "joint_ratio": jratio,
    }
