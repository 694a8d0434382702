"""Models of `identify` chosen for free-run use on the order-selection block.

`identify` scores every family in free run (simulation), so that is how its subspace and
NARX models are chosen, as its ARX orders already are (`select_order`):

- `select_n4sid`: `n4sid` of every order `1..max_order` (stable `A`), the one with the
  lowest free-run error on the validation block. The largest singular-value gap, the
  usual automatic rule, can pick far too low an order on a short record of slow
  dynamics: on the cascaded tanks (700 estimation samples) it gives `n_x = 1` and a free
  run no better than the mean, where orders 2-4 are as good as ARX.
- `select_narx`: NARX networks trained on the **simulation** error (an output-error
  model: what a free run needs), for output/input lags `lags` and `n_starts` keys, the
  one with the lowest free-run error on the validation block.

The free-run error of a model is the RMSE over the output's standard deviation
(`nrmse_std`), averaged over the outputs, with the initial state estimated on the
block's first `init_samples` samples (the rule of `compare`, which scores them); a model
whose simulation diverges or is undefined counts as infinitely bad.
"""

from __future__ import annotations

import jax.random as jr
import numpy as np

from ._compare import compare
from ._data import IOData
from ._nn import nn
from ._subspace import n4sid

__all__ = ["free_run_error", "select_n4sid", "select_narx"]


def free_run_error(model, data: IOData, init_samples: int) -> float:
    """Mean over the outputs of the free-run RMSE / std of `data` (`inf` if undefined)."""
    c = compare(model, data, horizon=None, init_samples=init_samples, warn=False)
    vals = [c.scores.value("nrmse_std", i) for i in range(data.n_y)]
    if any(v is None or not np.isfinite(v) for v in vals):
        return float("inf")
    return float(np.mean(vals))


def select_n4sid(train: IOData, validation: IOData, *, max_order: int, detrend: bool,
                 init_samples: int):  # fmt: skip
    """The `n4sid` model (stable `A`) of the order in `1..max_order` that simulates the
    validation block best; `(model, {order: error})`."""
    errors, models = {}, {}
    for n in range(1, max_order + 1):
        try:
            m = n4sid(train, n, stable=True, detrend=detrend)
        except (ValueError, np.linalg.LinAlgError):
            continue
        models[n], errors[n] = m, free_run_error(m, validation, init_samples)
    finite = {n: e for n, e in errors.items() if np.isfinite(e)}
    if not finite:  # nothing simulates: the singular-value rule, as n4sid alone would
        return n4sid(train, max_order=max_order, stable=True, detrend=detrend), errors
    return models[min(finite, key=finite.get)], errors


def select_narx(train: IOData, validation: IOData, *, key, lags=(1, 2), n_starts: int = 2,
                hidden: int = 10, epochs: int = 3000, init_samples: int):  # fmt: skip
    """The NARX network (linear bypass, simulation-error training, early stopping on the
    validation block's free run) of the lags and start that simulates the validation
    block best; `(model, {(lag, start): error})`."""
    errors, models = {}, {}
    keys = jr.split(key, n_starts)
    for lag in lags:
        for s, k in enumerate(keys):
            m = nn(train, validation, key=k, na=lag, nb=lag, hidden=hidden, epochs=epochs,
                   linear_bypass=True, loss="simulation").model  # fmt: skip
            models[lag, s], errors[lag, s] = m, free_run_error(m, validation, init_samples)
    best = min(errors, key=errors.get)
    return models[best], errors
