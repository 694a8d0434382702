r"""The neural-network model of `nn`: an equinox MLP, static (the paper's 2-15-2) or NARX.

- `structure="static"`: $\hat y(t) = f(u(t))$, the paper's network with 2 inputs, one
  hidden layer of 15 tanh neurons and 2 linear outputs (Table 4, Fig. 9; "15 hidden
  layers" read as 15 neurons, paper_notes.md item 12). It has no memory, so it cannot represent
  dynamics; it is kept because the paper used it.
- `structure="narx"`: $\hat y(t) = f(y(t-1..t-n_a), u(t-n_k..t-n_k-n_b+1))$, trained
  one step ahead (series-parallel) and simulated in free run (parallel), the regressors
  the paper leaves open (paper_notes.md item 12).

Inputs and outputs are standardised with the estimation-block mean and standard
deviation (MATLAB's `mapminmax` scales to [-1, 1]; either makes tanh units well posed);
an optional linear bypass adds $W\varphi$. This module holds the model, its regressors
and its $k$-step prediction; the training is `_nn.nn`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._data import IOData, float_array

__all__ = ["NNModel", "initial_model", "narx_predict", "one_step_data"]


class NNModel(eqx.Module):
    r"""An identified MLP model. `predict(data, horizon=...)` as the linear models.

    **Fields:** `mlp` (eqx.nn.MLP on standardised regressors), `linear` (the linear
    bypass `W` of $\hat y = \mathrm{MLP}(\varphi) + W\varphi$, or `None`), `x_mean`, `x_std`,
    `y_mean`, `y_std` (standardisation), `structure` ("static" | "narx"), `na`, `nb`,
    `nk` (lags; NARX), `dt` (s).
    """

    mlp: eqx.nn.MLP
    linear: Float[Array, "n_y n_in"] | None
    x_mean: Float[Array, " n_in"] = eqx.field(converter=float_array)
    x_std: Float[Array, " n_in"] = eqx.field(converter=float_array)
    y_mean: Float[Array, " n_y"] = eqx.field(converter=float_array)
    y_std: Float[Array, " n_y"] = eqx.field(converter=float_array)
    structure: str = eqx.field(static=True)
    na: int = eqx.field(static=True)
    nb: int = eqx.field(static=True)
    nk: int = eqx.field(static=True)
    n_u: int = eqx.field(static=True)
    n_y: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    n_mlp_in: int = eqx.field(static=True, default=-1)

    @property
    def n_initial(self) -> int:
        """Samples taken from the data as initial lags before the model runs."""
        return 0 if self.structure == "static" else max(self.na, self.nk + self.nb - 1)

    def __call__(self, phi: Float[Array, " n_in"]) -> Float[Array, " n_y"]:
        xn = (phi - self.x_mean) / self.x_std
        z = self.mlp(xn if self.n_mlp_in < 0 else xn[: self.n_mlp_in])
        if self.linear is not None:
            z = z + self.linear @ xn
        return self.y_mean + self.y_std * z

    def predict(self, data: IOData, *, horizon: int | None = 1, x0="data") -> Array:
        """Output on `data`: `horizon=None` free run, `1` one-step, `k` k-step ahead.

        NARX: the first `n_initial` samples are the measured outputs (the initial lags,
        `x0="data"`, the only option); `compare` scores from sample `n_initial` on. A
        static network has no state: every horizon gives the same output.
        """
        if not (isinstance(x0, str) and x0 == "data"):
            raise ValueError(f"`x0` for an NNModel must be 'data' (initial lags); got {x0!r}")
        if data.n_u != self.n_u or data.n_y != self.n_y:
            raise ValueError(
                f"`data` must have n_u={self.n_u}, n_y={self.n_y}; got {data.n_u}, {data.n_y}"
            )
        if self.structure == "static":
            return jax.vmap(self)(data.u)
        n = data.n_samples
        k = n if horizon is None else int(horizon)
        return narx_predict(self, data.u, data.y, min(k, n))

    def simulate(self, data: IOData) -> Array:
        """Free-run output (NARX fed back its own outputs), initial lags from `data`."""
        return self.predict(data, horizon=None)


def _regressor(model_na, model_nb, model_nk, ypast, u, t):
    """phi(t) from a window ypast (rows t-1, t-2, ...) and inputs u."""
    parts = [ypast[:model_na].reshape(-1)]
    idx = t - model_nk - jnp.arange(model_nb)
    parts.append(u[idx].reshape(-1))
    return jnp.concatenate(parts)


@eqx.filter_jit
def narx_predict(model: NNModel, u, y, k: int):
    """k-step predictions: from each start, k model steps fed back, measured lags before."""
    n = y.shape[0]
    t0 = model.n_initial
    L = max(model.na, 1)
    ts = jnp.arange(t0, n)

    # window of the L most recent outputs (most recent first), measured at the start
    def start_window(t):
        s = jnp.maximum(t - k + 1, t0)  # first model step of the chain that predicts y(t)
        idx = s - 1 - jnp.arange(L)
        return s, y[jnp.clip(idx, 0, n - 1)]

    starts, wins = jax.vmap(start_window)(ts)

    def body(j, carry):
        wins, out = carry
        tt = jnp.minimum(starts + j, ts)
        phi = jax.vmap(lambda w, t: _regressor(model.na, model.nb, model.nk, w, u, t))(wins, tt)
        yh = jax.vmap(model)(phi)
        active = (starts + j) <= ts
        new = jnp.concatenate([yh[:, None, :], wins[:, :-1, :]], axis=1)
        wins = jnp.where(active[:, None, None], new, wins)
        out = jnp.where(active[:, None], yh, out)
        return wins, out

    if k >= n:  # free run: one chain, a scan

        def step(win, t):
            phi = _regressor(model.na, model.nb, model.nk, win, u, t)
            yh = model(phi)
            return jnp.concatenate([yh[None], win[:-1]], axis=0), yh

        w0 = y[t0 - 1 - jnp.arange(L)] if t0 > 0 else jnp.zeros((L, y.shape[1]), y.dtype)
        _, out = jax.lax.scan(step, w0, ts)
    else:
        _, out = jax.lax.fori_loop(
            0, k, body, (wins, jnp.zeros((ts.shape[0], y.shape[1]), y.dtype))
        )
    return jnp.concatenate([y[:t0], out], axis=0)


def one_step_data(exps, structure, na, nb, nk):
    """Regressors and targets (one-step, measured lags) of all experiments."""
    X, T = [], []
    for d in exps:
        u, y = np.asarray(d.u), np.asarray(d.y)
        if structure == "static":
            X.append(u)
            T.append(y)
            continue
        t0 = max(na, nk + nb - 1)
        n = y.shape[0]
        cols = [y[t0 - k : n - k] for k in range(1, na + 1)]
        cols += [u[t0 - nk - k : n - nk - k] for k in range(nb)]
        X.append(np.concatenate(cols, axis=1))
        T.append(y[t0:])
    return np.concatenate(X), np.concatenate(T)


def initial_model(
    X: np.ndarray,
    T: np.ndarray,
    record: IOData,
    *,
    key: PRNGKeyArray,
    structure: str,
    na: int,
    nb: int,
    nk: int,
    hidden: int,
    linear_bypass: bool,
    n_mlp_in: int,
) -> NNModel:
    """The network before training, from the one-step regressors `X` and targets `T`
    of the estimation data (`one_step_data`; `record`: one of its experiments, for
    `n_u`, `n_y`, `dt`): standardised by their mean and standard deviation, an
    `eqx.nn.MLP` with one tanh hidden layer of `hidden` units initialised from `key`
    (`n_mlp_in >= 0`: it sees only the first `n_mlp_in` regressors) and, with
    `linear_bypass`, the least-squares `W` and the output layer scaled by 0.1 (see `nn`).
    """
    xm, xs = X.mean(0), X.std(0)
    ym, ys = T.mean(0), T.std(0)
    xs = np.where(xs > 0, xs, 1.0)
    ys = np.where(ys > 0, ys, 1.0)
    mlp = eqx.nn.MLP(
        X.shape[1] if n_mlp_in < 0 else n_mlp_in,
        T.shape[1],
        hidden,
        1,
        activation=jnp.tanh,
        key=key,
    )
    mlp = jax.tree_util.tree_map(
        lambda a: a.astype(jnp.result_type(float)) if eqx.is_inexact_array(a) else a, mlp
    )
    lin = None
    if linear_bypass:
        Xs, Ts = (X - xm) / xs, (T - ym) / ys
        W, *_ = np.linalg.lstsq(Xs, Ts, rcond=None)
        lin = jnp.asarray(W.T)
        mlp = eqx.tree_at(
            lambda m: (m.layers[-1].weight, m.layers[-1].bias),
            mlp,
            (0.1 * mlp.layers[-1].weight, 0.1 * mlp.layers[-1].bias),
        )
    narx = structure == "narx"
    return NNModel(
        mlp=mlp, linear=lin, x_mean=xm, x_std=xs, y_mean=ym, y_std=ys, structure=structure,
        na=na if narx else 0, nb=nb if narx else 1, nk=nk if narx else 0,
        n_u=record.n_u, n_y=record.n_y, dt=record.dt, n_mlp_in=n_mlp_in,
    )  # fmt: skip
