"""Models of `identify` chosen for free-run use on the order-selection block.

`identify` scores every family in free run (simulation), so that is how its subspace and
NARX models are chosen, as its ARX orders already are (`select_order`):

- `select_n4sid`: `n4sid` of every order `1..max_order` (stable `A`), the one with the
  lowest free-run error on the validation block. The largest singular-value gap, the
  usual automatic rule, can pick far too low an order on a short record of slow
  dynamics: on the cascaded tanks (700 estimation samples) it gives `n_x = 1` and a free
  run no better than the mean, where orders 2-4 are as good as ARX.
- `select_narx`: NARX networks trained on the **simulation** error (an output-error
  model: what a free run needs), for the structures `NARX_CANDIDATES` (lags, and the
  network on every regressor or on the output lags only) and `n_starts` keys, the one
  with the lowest free-run error on the validation block. A simulation-error fit has
  local minima and a network's free run varies with its start far more than a linear
  model's (on the cascaded tanks, one start of a structure simulates to 0.3 V and
  another of the same structure diverges), so several structures and starts are tried.

The free-run error of a model is the RMSE over the output's standard deviation
(`nrmse_std`), averaged over the outputs, with the initial state estimated on the
block's first `init_samples` samples (the rule of `compare`, which scores them); a model
whose simulation diverges or is undefined counts as infinitely bad.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.random as jr
import numpy as np

from ._arx import armax, select_order
from ._compare import compare
from ._data import IOData
from ._ensemble import MedianEnsemble
from ._neural_ss import neural_ss
from ._nn import nn
from ._nss import NSSModel, nss
from ._subspace import n4sid

__all__ = ["mean_nrmse", "free_run_error", "select_n4sid", "select_narx", "select_nss",
           "nss_orders", "NSS_STRUCTURES", "NSS_MEMBERS", "fit_families"]


def mean_nrmse(scores) -> float:
    """The selection criterion: RMSE over each output's std (`nrmse_std`) of `Scores`,
    averaged over the outputs; `inf` where any is undefined."""
    vals = [scores.value("nrmse_std", i) for i in range(len(scores.output_names))]
    if not vals or any(v is None or not np.isfinite(v) for v in vals):
        return float("inf")
    return float(np.mean(vals))


def free_run_error(model, data: IOData, init_samples: int) -> float:
    """`mean_nrmse` of the free run of `model` on `data` (x0 from `init_samples`)."""
    c = compare(model, data, horizon=None, init_samples=init_samples, warn=False)
    return mean_nrmse(c.scores)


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


NARX_CANDIDATES = ((1, 1, "all"), (2, 2, "all"), (2, 2, "outputs"), (2, 4, "outputs"))
"""The NARX structures `identify` tries, `(na, nb, nonlinear)`: the network on every
regressor, or on the output lags only with the inputs entering linearly (a model
nonlinear in `y`, linear in `u`: a tank's outflow against its pump)."""


def select_narx(train: IOData, validation: IOData, *, key, candidates=NARX_CANDIDATES,
                n_starts: int = 3, hidden: int = 10, epochs: int = 3000, init_samples: int,
                progress=None):  # fmt: skip
    """The NARX network (linear bypass started at least squares, simulation-error
    training, early stopping on the validation block's free run) of the structure
    (`candidates`) and start that simulates the validation block best;
    `(model, {(na, nb, nonlinear, start): error})`. A structure too large for the record
    is skipped."""
    errors, models = {}, {}
    keys = jr.split(key, n_starts)
    total, i = len(candidates) * n_starts, 0
    for na, nb, nonlin in candidates:
        for s, k in enumerate(keys):
            i += 1
            if progress is not None:
                progress(f"  network {i}/{total}: na {na}, nb {nb}, nonlinear in {nonlin}, "
                         f"start {s} ...")  # fmt: skip
            try:
                m = nn(train, validation, key=k, na=na, nb=nb, hidden=hidden, epochs=epochs,
                       linear_bypass=True, loss="simulation", nonlinear=nonlin).model  # fmt: skip
            except ValueError:
                if (na, nb) == (1, 1):
                    raise
                break  # this structure needs more samples than the record has
            models[na, nb, nonlin, s] = m
            errors[na, nb, nonlin, s] = free_run_error(m, validation, init_samples)
    best = min(errors, key=errors.get)
    return models[best], errors


NSS_STRUCTURES = ("general", "full", "cascade")
"""The neural state-space forms `identify` offers: `"general"` (`neural_ss` with the
state network on the model's output, `nonlinear="outputs"`: any inputs and outputs,
linear in the input), `"full"` (`neural_ss`, the network on the state and the input) and
`"cascade"` (`nss`: two tanks in series, SISO)."""

_NONLINEAR = {"general": "outputs", "full": "all"}  # the `neural_ss` forms by structure

NSS_MEMBERS = 7
"""How many of the general and full forms' nine candidates (`n_x` 2-4, three starts)
`select_nss` keeps, best on validation first: the model is the median of their free runs
(`MedianEnsemble`), which up to three starts that extrapolate badly do not move. On the
cascaded tanks' test block, through `identify` over seeds 0-13, the median of the seven
best gave 0.63-0.84 V, of the five best 0.62-0.93 V (the same mean, 0.71 V), and one best
start alone may give 2.3 V (DESIGN.md, "Identification"). The two-tank cascade, whose
physics fixes its extrapolation, keeps its single best (0.284 V)."""


def select_nss(train: IOData, validation: IOData, *, key, structure: str = "general",
               n_starts: int = 3, init_samples: int, progress=None):  # fmt: skip
    """The neural state-space model of `structure` (`NSS_STRUCTURES`) chosen on the free
    run on the validation block: `"general"` and `"full"` try `n_x` in 2..4 with
    `n_starts` keys each and return the `MedianEnsemble` of the `NSS_MEMBERS` best;
    `"cascade"` tries both pump-gain starts (`nss(init=...)`) with `n_starts` keys each and
    returns the best; `(model, {candidate: error})`, the ensemble's own error under
    `"median"`."""
    if structure not in NSS_STRUCTURES:
        raise ValueError(f"`nss_structure` must be one of {NSS_STRUCTURES}; got {structure!r}")
    if structure == "cascade":
        cands = [("init", v) for v in ("unit", "steady-state")]
    else:
        cands = [("n_x", n) for n in (2, 3, 4)]
    errors, models = {}, {}
    keys = jr.split(key, n_starts)
    total, i = len(cands) * n_starts, 0
    for name, v in cands:
        for s, k in enumerate(keys):
            i += 1
            if progress is not None:
                progress(f"  nss {structure} {i}/{total}: {name} {v}, start {s} ...")
            if structure == "cascade":
                m = nss(train, validation, key=k, init=v, init_samples=init_samples, hidden=8).model
            else:
                m = neural_ss(train, validation, key=k, n_x=v, init_samples=init_samples,
                              nonlinear=_NONLINEAR[structure]).model  # fmt: skip
            models[v, s], errors[v, s] = m, free_run_error(m, validation, init_samples)
    ranked = sorted(errors, key=errors.get)
    if structure == "cascade":
        return models[ranked[0]], errors
    ens = MedianEnsemble(tuple(models[c] for c in ranked[:NSS_MEMBERS]))
    errors["median"] = free_run_error(ens, validation, init_samples)
    return ens, errors


def nss_orders(m) -> dict:
    """What `identify` reports of a neural state-space model: structure, states, units,
    trained parameters (of an ensemble: its members' states and count, the largest
    member's states and parameters, since each member is fitted alone)."""
    members = m.members if isinstance(m, MedianEnsemble) else (m,)
    n_params = max(sum(int(x.size) for x in jax.tree_util.tree_leaves(
        eqx.filter(e.params, eqx.is_inexact_array))) for e in members)  # fmt: skip
    if isinstance(m, NSSModel):  # the two-tank cascade
        return {"structure": "cascade", "n_x": 2, "hidden": int(m.params.bias.shape[1]),
                "n_params": n_params}  # fmt: skip
    first = members[0]
    structure = next(s for s, nl in _NONLINEAR.items() if nl == first.nonlinear)
    out = {"structure": structure,
           "n_x": max(int(e.n_x) for e in members), "hidden": int(first.params.b1.shape[0]),
           "n_params": n_params}  # fmt: skip
    if isinstance(m, MedianEnsemble):
        out.update(members=len(members), member_n_x=[int(e.n_x) for e in members])
    return out


def fit_families(
    train: IOData,
    validation: IOData,
    *,
    models: Sequence[str],
    orders: Sequence[int],
    max_order: int,
    detrend: bool,
    key,
    nn_epochs: int,
    hidden: int,
    init_samples: int,
    nss_structure: str = "general",
    progress: Callable[[str], None] | None = None,
) -> dict:
    """`{family: model}` of `identify`'s families (its docstring), each chosen on
    `validation`; `progress` gets a line as each family starts and ends."""
    say = progress or (lambda line: None)
    t0 = time.perf_counter()

    def done(what: str) -> None:
        nonlocal t0
        say(f"{what} done ({time.perf_counter() - t0:.1f} s)")
        t0 = time.perf_counter()

    out: dict = {}
    arx_orders = None
    if "arx" in models or "armax" in models:
        say(f"arx: orders na, nb in {list(orders)} chosen on the order-selection block ...")
        search = select_order(train, validation, na=orders, nb=orders, criterion="fit",
                              detrend=detrend)  # fmt: skip
        arx_orders = search.orders
        if "arx" in models:
            out["arx"] = search.model
        done("arx")
    if "ss" in models:
        say(f"ss: n4sid of orders 1..{max_order}, the best free run chosen ...")
        out["ss"], _ = select_n4sid(train, validation, max_order=max_order, detrend=detrend,
                                    init_samples=init_samples)  # fmt: skip
        done("ss")
    if "armax" in models:
        say("armax: prediction-error fit ...")
        o = arx_orders
        out["armax"] = armax(train, na=o["na"], nb=o["nb"], nc=1, nk=o["nk"], detrend=detrend)
        done("armax")
    if "nn" in models:
        say(f"nn: NARX networks ({nn_epochs} epochs at most each), the best free run chosen")
        out["nn"], _ = select_narx(train, validation, key=key, hidden=hidden, epochs=nn_epochs,
                                   init_samples=init_samples, progress=say)  # fmt: skip
        done("nn")
    if "nss" in models:
        say(f"nss: neural state space ({nss_structure}), the best free run chosen")
        out["nss"], _ = select_nss(train, validation, key=jr.fold_in(key, 7),
                                   structure=nss_structure, init_samples=init_samples,
                                   progress=say)  # fmt: skip
        done("nss")
    return out
