r"""Identification of the two shipped measured records, scored on a held-back last block.

Both studies split the record 70/15/15 in time order (estimation / validation / test):
every choice (orders, network configuration and seed, the early-stopping epoch) is made
on the validation block, and the test block (the last 15 %) is touched once, for the
reported scores. Every model starts from the same information: the first
`init_samples` samples of a scored block set the initial state (least squares for the
linear models, measured lags for NARX) and are not scored.

- **Cascaded tanks** (dt = 4 s): free-run simulation RMSE and fit, next to the
  published baselines (on the benchmark's separate validation record, which seajax does
  not ship: linear ARX about 0.69 V, polynomial NARX 0.41 V, GRU 0.40 V).
- **EMPS** (dt = 1 ms): the drive is a double integrator with friction, so an open-loop
  simulation drifts. It is judged two ways: k-step-ahead prediction (k = 10 and 100
  samples, 10 and 100 ms), and a closed-loop simulation in which the identified
  linear model from `vir` to `qm` is driven by the known position controller
  `vir = kv (kp (qg - q) - dq/dt)` fed with the reference `qg` (the benchmark's own way
  of simulating a model of this drive).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import PRNGKeyArray

from ._arx import armax, arx
from ._checks import require_ints
from ._compare import compare
from ._data import split
from ._datasets import load_cascaded_tanks, load_emps
from ._metrics import fit_percent, rmse
from ._nn import nn
from ._nss import nss
from ._subspace import n4sid

__all__ = ["cascaded_tanks_study", "emps_study", "closed_loop_pd", "TANKS_PUBLISHED_RMSE"]

TANKS_PUBLISHED_RMSE = {"linear ARX": 0.69, "polynomial NARX": 0.41, "GRU": 0.40}  # V

TANKS_NN_CONFIGS = (
    dict(na=2, nb=2, hidden=10, linear_bypass=True),
    dict(na=4, nb=4, hidden=15, linear_bypass=True),
    dict(na=2, nb=8, hidden=10, linear_bypass=True, nonlinear="outputs"),
)


def _best(cands):
    """The candidate with the smallest validation score (NaN/inf last)."""
    return min(cands, key=lambda c: c["val"] if np.isfinite(c["val"]) else np.inf)


def cascaded_tanks_study(*, key: PRNGKeyArray, n_seeds: int = 3, init_samples: int = 15,
                         epochs: int | None = None) -> dict:
    """Identify the cascaded tanks with ARX, ARMAX, N4SID, NARX nets and the two-tank NSS.

    ARX orders from (na, nb) in {(2,2), (3,3), (4,4), (2,8), (3,10), (2,15)}, N4SID
    orders 2-5 (stable A), ARMAX (na, nb, nc) in {(2,2,1), (3,3,2)}, the NARX
    networks `TANKS_NN_CONFIGS` x `n_seeds` seeds (Levenberg-Marquardt on the free-run
    simulation error, early stopping on the validation free-run error), and the
    two-tank neural state-space model `nss(hidden=8, activation="mixed")` from both
    pump-gain starts (`init="unit"`, `"steady-state"`) x `min(n_seeds, 2)` seeds (the
    same training criterion and early stopping; two seeds per start keep the study near
    100 s), each family's member picked by its validation free-run RMSE. Every model's
    initial state comes from the first `init_samples` samples of the scored block
    (`compare(..., init_samples=)`). `epochs` caps each network's training (default:
    `nn`'s and `nss`'s own; a small cap is for a quick run, not for its numbers).

    **Returns:** a dict: per family ("arx", "armax", "n4sid", "nn", "nss") the chosen
    configuration, validation and test RMSE (V) and fit (%), all NN and NSS candidates
    (so the seed spread is visible), and the published baselines.
    """
    require_ints(("n_seeds", n_seeds, 1), ("init_samples", init_samples, 1))
    if epochs is not None:
        require_ints(("epochs", epochs, 1))
    cap = {} if epochs is None else {"epochs": int(epochs)}
    data = load_cascaded_tanks()
    tr, va, te = split(data)

    def score(model):
        cv = compare(model, va, horizon=None, init_samples=init_samples)
        ct = compare(model, te, horizon=None, init_samples=init_samples)
        return dict(
            val=float(cv.scores.rmse[0]),
            test=float(ct.scores.rmse[0]),
            val_fit=float(cv.scores.fit[0]),
            test_fit=float(ct.scores.fit[0]),
            initial=ct.scores.initial,
            horizon=ct.scores.horizon,
        )

    out = {
        "published_rmse_V": dict(TANKS_PUBLISHED_RMSE),
        "init_samples": init_samples,
        "split": [tr.n_samples, va.n_samples, te.n_samples],
    }
    cands = []
    for na, nb in ((2, 2), (3, 3), (4, 4), (2, 8), (3, 10), (2, 15)):
        cands.append(dict(config=dict(na=na, nb=nb), **score(arx(tr, na=na, nb=nb, detrend=True))))
    out["arx"] = dict(_best(cands), candidates=cands)
    cands = []
    for na, nb, nc in ((2, 2, 1), (3, 3, 2)):
        m = armax(tr, na=na, nb=nb, nc=nc, detrend=True)
        cands.append(dict(config=dict(na=na, nb=nb, nc=nc), **score(m)))
    out["armax"] = dict(_best(cands), candidates=cands)
    cands = []
    for order in (2, 3, 4, 5):
        cands.append(
            dict(config=dict(order=order), **score(n4sid(tr, order, detrend=True, stable=True)))
        )
    out["n4sid"] = dict(_best(cands), candidates=cands)
    cands = []
    for cfg in TANKS_NN_CONFIGS:
        for s, k in enumerate(jr.split(key, n_seeds)):
            f = nn(tr, va, key=k, loss="simulation", validate_on="free-run", max_fail=20,
                   **cfg, **cap)  # fmt: skip
            cands.append(dict(config=dict(cfg, seed=s), epochs=int(f.best_epoch), **score(f.model)))
    out["nn"] = dict(
        _best(cands), candidates=cands, median_test=float(np.median([c["test"] for c in cands]))
    )
    # the two-tank neural state space: 8 monotone units per outflow, "mixed" activations
    # (chosen over 4 / 6 units and "tanh" on the validation block), both pump-gain starts
    nss_config = dict(hidden=8, activation="mixed")
    cands = []
    for init in ("unit", "steady-state"):
        for s, k in enumerate(jr.split(jr.fold_in(key, 1), min(n_seeds, 2))):
            f = nss(tr, va, key=k, init=init, init_samples=init_samples, **nss_config, **cap)
            cfg = dict(nss_config, init=init, seed=s)
            cands.append(dict(config=cfg, epochs=int(f.best_epoch), **score(f.model)))
    out["nss"] = dict(
        _best(cands), candidates=cands, median_test=float(np.median([c["test"] for c in cands]))
    )
    return out


@eqx.filter_jit
def _closed_loop(A, B, C, u0, y0, qg, kp, kv, dt, q0):
    def step(carry, r):
        x, q_prev = carry
        q = y0[0] + C[0] @ x
        v = kv * (kp * (r - q) - (q - q_prev) / dt)
        return (A @ x + B[:, 0] * (v - u0[0]), q), (q, v)

    x0 = jnp.linalg.pinv(C) @ (q0 - y0)
    _, (q, v) = jax.lax.scan(step, (x0, q0), qg)
    return q, v


def closed_loop_pd(model, qg, *, kp: float, kv: float, q0: float):
    """Simulate a SISO linear model (`vir` -> `qm`, `D = 0`) under `vir = kv (kp (qg - q) - dq/dt)`.

    The velocity is the backward difference of the simulated position; the initial state
    is the minimum-norm state with output `q0`. **Returns:** `(q, vir)` arrays (m, V).
    """
    ss = model.to_ss() if hasattr(model, "to_ss") else model
    if ss.B.shape[1] != 1 or ss.C.shape[0] != 1 or float(jnp.max(jnp.abs(ss.D))) > 0:
        raise ValueError("`model` must be SISO with D = 0 for a closed-loop simulation")
    q, v = _closed_loop(
        ss.A, ss.B, ss.C, ss.u0, ss.y0, jnp.asarray(qg), kp, kv, ss.dt, jnp.asarray(q0, ss.A.dtype)
    )
    return q, v


def emps_study(*, key: PRNGKeyArray, horizons=(10, 100), nn_epochs: int = 300) -> dict:
    """Identify EMPS (`vir` -> `qm`) with N4SID, ARX, ARMAX and a NARX network.

    Scores on the held-back last 15 %: k-step-ahead prediction fit and RMSE for each
    `horizons` entry (x0 estimated on the first 50 samples, not scored; NARX from
    measured lags), and for the linear models the closed-loop simulation with the known
    PD controller (RMSE of `qm` in m, fit %). Orders: N4SID 2-4, ARX (2,2), (3,3), ARMAX
    (2,2,2), picked on the validation block's 100-step fit.
    """
    rec = load_emps()
    d = rec.data
    tr, va, te = split(d)
    n0 = tr.n_samples + va.n_samples
    qg_te = rec.qg[n0:]
    init = 50
    out = {
        "dt_s": d.dt,
        "split": [tr.n_samples, va.n_samples, te.n_samples],
        "closed_loop_controller": "vir = kv (kp (qg - q) - dq/dt)",
        "horizons": list(horizons),
    }

    def kstep(model, block):
        res = {}
        for k in horizons:
            c = compare(model, block, horizon=int(k), init_samples=init)
            res[f"{k}-step"] = dict(fit=float(c.scores.fit[0]), rmse=float(c.scores.rmse[0]))
        return res

    def cl(model):
        q, _ = closed_loop_pd(model, qg_te, kp=rec.kp, kv=rec.kv, q0=float(te.y[0, 0]))
        y = te.y[:, 0]
        return dict(fit=float(fit_percent(y, q)), rmse=float(rmse(y, q)))

    fams = {}
    cands = [(f"n4sid order {o}", n4sid(tr, o, detrend=True)) for o in (2, 3, 4)]
    cands += [(f"arx na={a} nb={a}", arx(tr, na=a, nb=a, detrend=True)) for a in (2, 3)]
    cands += [("armax na=2 nb=2 nc=2", armax(tr, na=2, nb=2, nc=2, detrend=True))]
    for name, m in cands:
        val = compare(m, va, horizon=max(horizons), init_samples=init).scores.fit[0]
        fams[name] = dict(val_fit=float(val), test=kstep(m, te), closed_loop=cl(m))
    f = nn(tr, va, key=key, na=2, nb=2, hidden=10, epochs=nn_epochs, linear_bypass=True)
    fams["nn narx na=2 nb=2 (one-step LM)"] = dict(
        val_fit=float(compare(f.model, va, horizon=max(horizons), init_samples=init).scores.fit[0]),
        test=kstep(f.model, te),
        closed_loop=None,
        epochs=int(f.best_epoch),
    )
    out["models"] = fams
    return out
