r"""Neural-network identifier: an equinox MLP, static (the paper's 2-15-2) or NARX.

- `structure="static"`: $\hat y(t) = f(u(t))$, the paper's network with 2 inputs, one
  hidden layer of 15 tanh neurons and 2 linear outputs (Table 4, Fig. 9; "15 hidden
  layers" read as 15 neurons, paper_notes.md item 12). It has no memory, so it cannot represent
  dynamics; it is kept because the paper used it.
- `structure="narx"`: $\hat y(t) = f(y(t-1..t-n_a), u(t-n_k..t-n_k-n_b+1))$, trained
  one step ahead (series-parallel) and simulated in free run (parallel), the regressors
  the paper leaves open (paper_notes.md item 12).

Training is full-batch on the estimation block with early stopping on the validation
block (MATLAB `trainlm`: stop after `max_fail` consecutive epochs without a new best
validation error, return the best-validation weights):

- `optimizer="lm"`: Levenberg-Marquardt as MATLAB's `trainlm` (the paper's choice):
  $\delta = (J^TJ + \mu I)^{-1}J^Tr$, $\mu$ times 10 until the cost falls, divided by 10
  after each accepted step. Written here with a `lax.while_loop` over epochs and a
  Cholesky solve from lineax, because early stopping on a validation set is not
  something `optimistix.LevenbergMarquardt` can do between its steps; the whole run
  (up to `epochs` epochs) is one jitted call.
- `optimizer="adam"`: optax Adam on the mean squared one-step error, same early stopping.

Inputs and outputs are standardised with the estimation-block mean and standard
deviation (MATLAB's `mapminmax` scales to [-1, 1]; either makes tanh units well posed).
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float, PRNGKeyArray

from ._data import IOData, experiments
from ._lm import STOP_CODES, trainlm

__all__ = ["NNModel", "NNFit", "nn"]


def _f(x) -> Array:
    return jnp.asarray(x, dtype=jnp.result_type(float))


class NNModel(eqx.Module):
    r"""An identified MLP model. `predict(data, horizon=...)` as the linear models.

    **Fields:** `mlp` (eqx.nn.MLP on standardised regressors), `linear` (the linear
    bypass `W` of $\hat y = \mathrm{MLP}(\varphi) + W\varphi$, or `None`), `x_mean`, `x_std`,
    `y_mean`, `y_std` (standardisation), `structure` ("static" | "narx"), `na`, `nb`,
    `nk` (lags; NARX), `dt` (s).
    """

    mlp: eqx.nn.MLP
    linear: Float[Array, "n_y n_in"] | None
    x_mean: Float[Array, " n_in"] = eqx.field(converter=_f)
    x_std: Float[Array, " n_in"] = eqx.field(converter=_f)
    y_mean: Float[Array, " n_y"] = eqx.field(converter=_f)
    y_std: Float[Array, " n_y"] = eqx.field(converter=_f)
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
        return _narx_predict(self, data.u, data.y, min(k, n))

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
def _narx_predict(model: NNModel, u, y, k: int):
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


def _design(exps, structure, na, nb, nk):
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


class NNFit(eqx.Module):
    """Result of `nn`: the model (best validation weights) and the training history.

    `train_loss`, `val_loss`: per-epoch mean squared error in standardised units of the
    training criterion and of the validation criterion (NaN after the stop);
    `epochs_run`, `best_epoch`, `stop_reason` ("max_epochs", "validation" (`max_fail`
    epochs without a new best validation error), "mu_max" (LM could not decrease the
    cost), "min_grad").
    """

    model: NNModel
    train_loss: Float[Array, " epochs"]
    val_loss: Float[Array, " epochs"]
    epochs_run: Array
    best_epoch: Array
    stop_code: Array
    optimizer: str = eqx.field(static=True)
    loss: str = eqx.field(static=True)
    validate_on: str = eqx.field(static=True)

    @property
    def stop_reason(self) -> str:
        return STOP_CODES[int(self.stop_code)]


def nn(
    train: IOData | Sequence[IOData],
    validation: IOData | Sequence[IOData] | None = None,
    *,
    key: PRNGKeyArray,
    structure: str = "narx",
    na: int = 2,
    nb: int = 2,
    nk: int = 1,
    hidden: int = 15,
    optimizer: str = "lm",
    loss: str = "one-step",
    validate_on: str | None = None,
    epochs: int = 3000,
    max_fail: int = 6,
    mu: float = 1e-3,
    learning_rate: float = 1e-2,
    min_grad: float = 1e-10,
    linear_bypass: bool = False,
    weight_decay: float = 0.0,
    nonlinear: str = "all",
) -> NNFit:
    r"""Train an MLP identifier (see the module docstring for the method).

    **Arguments:**

    - `train`: estimation block(s); `validation`: early-stopping block(s) (`None`: no
      early stopping, all `epochs` run); `key`: weight initialisation (explicit).
    - `structure`: "narx" | "static"; lags `na` (outputs), `nb` (inputs), delay `nk`.
    - `hidden`: neurons of the one tanh hidden layer (15, Table 4).
    - `optimizer`: "lm" (Levenberg-Marquardt, Table 4) | "adam" (optax).
    - `loss`: "one-step" (series-parallel, the usual NARX training and MATLAB's) or
      "simulation" (NARX only: the free-run simulation error, i.e. a nonlinear
      output-error model; the Jacobian goes through the whole simulated trajectory).
    - `validate_on`: "one-step" | "free-run" criterion on `validation`; default: the
      same kind as `loss`.
    - `epochs` (3000, Table 4), `max_fail` (6, MATLAB's default; Adam counts it in
      tens of steps), `mu` (initial LM damping), `learning_rate` (Adam), `min_grad`.
    - `linear_bypass`: add a linear term, $\hat y = \mathrm{MLP}(\varphi) + W\varphi$
      (in standardised units), started at the least-squares (ARX) `W`, with the output
      layer started 10x smaller. The network then only models what the linear part
      misses and extrapolates beyond the training range like the linear model (tanh
      units saturate), which matters on short records such as the cascaded tanks.
    - `weight_decay`: $\lambda$ of an L2 penalty $\lambda\|\theta\|^2$ on the network
      weights (standardised units), added to the squared-error loss as extra residuals
      $\sqrt{\lambda}\,\theta$ (LM) or to the loss (Adam); a fixed-$\lambda$ cousin of
      MATLAB's `trainbr`. Default 0.
    - `nonlinear`: "all" (the MLP sees every regressor) or "outputs" (NARX with
      `linear_bypass` only: the MLP sees the output lags, the inputs enter through the
      linear term alone: a model linear in `u`, nonlinear in `y`, which extrapolates in
      the input as a linear model does).

    **Returns:** an `NNFit`.
    """
    if structure not in ("narx", "static"):
        raise ValueError(f"`structure` must be 'narx' or 'static'; got {structure!r}")
    if optimizer not in ("lm", "adam"):
        raise ValueError(f"`optimizer` must be 'lm' or 'adam'; got {optimizer!r}")
    if loss not in ("one-step", "simulation"):
        raise ValueError(f"`loss` must be 'one-step' or 'simulation'; got {loss!r}")
    if validate_on is None:
        validate_on = "one-step" if loss == "one-step" else "free-run"
    if validate_on not in ("one-step", "free-run"):
        raise ValueError(f"`validate_on` must be 'one-step' or 'free-run'; got {validate_on!r}")
    if structure == "static" and (loss, validate_on) != ("one-step", "one-step"):
        raise ValueError("a static network has no dynamics: use loss='one-step' (the default)")
    for name, v, lo in (
        ("na", na, 0),
        ("nb", nb, 1),
        ("nk", nk, 0),
        ("hidden", hidden, 1),
        ("epochs", epochs, 1),
        ("max_fail", max_fail, 1),
    ):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"`{name}` must be an int >= {lo}; got {v!r}")
    exps = experiments(train)
    vexps = experiments(validation) if validation is not None else exps[:1]
    X, T = _design(exps, structure, na, nb, nk)
    Xv, Tv = _design(vexps, structure, na, nb, nk)
    xm, xs = X.mean(0), X.std(0)
    ym, ys = T.mean(0), T.std(0)
    xs = np.where(xs > 0, xs, 1.0)
    ys = np.where(ys > 0, ys, 1.0)
    if nonlinear not in ("all", "outputs"):
        raise ValueError(f"`nonlinear` must be 'all' or 'outputs'; got {nonlinear!r}")
    n_mlp_in = -1
    if nonlinear == "outputs":
        if structure != "narx" or not linear_bypass or na < 1:
            raise ValueError(
                "`nonlinear='outputs'` needs structure='narx', na >= 1 and linear_bypass=True"
            )
        n_mlp_in = na * exps[0].n_y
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
    model = NNModel(
        mlp=mlp,
        linear=lin,
        x_mean=xm,
        x_std=xs,
        y_mean=ym,
        y_std=ys,
        structure=structure,
        na=na if structure == "narx" else 0,
        nb=nb if structure == "narx" else 1,
        nk=nk if structure == "narx" else 0,
        n_u=exps[0].n_u,
        n_y=exps[0].n_y,
        dt=exps[0].dt,
        n_mlp_in=n_mlp_in,
    )
    data = dict(
        X=jnp.asarray(X),
        T=jnp.asarray(T),
        Xv=jnp.asarray(Xv),
        Tv=jnp.asarray(Tv),
        sims=tuple((d.u, d.y) for d in exps),
        vsims=tuple((d.u, d.y) for d in vexps),
    )
    use_val = validation is not None
    if optimizer == "lm":
        out = _train_lm(
            model, data, loss, validate_on, epochs, max_fail, mu, min_grad, use_val, weight_decay
        )
    else:
        out = _train_adam(
            model, data, loss, validate_on, epochs, max_fail, learning_rate, use_val, weight_decay
        )
    best, tr, va, n_run, best_ep, code = out
    return NNFit(
        model=best,
        train_loss=tr,
        val_loss=va,
        epochs_run=n_run,
        best_epoch=best_ep,
        stop_code=code,
        optimizer=optimizer,
        loss=loss,
        validate_on=validate_on,
    )


def _trainable(model: NNModel):
    return (model.mlp,) if model.linear is None else (model.mlp, model.linear)


def _with_trainable(model: NNModel, parts):
    if model.linear is None:
        return eqx.tree_at(lambda m: m.mlp, model, parts[0])
    return eqx.tree_at(lambda m: (m.mlp, m.linear), model, parts)


def _onestep_jacobian(model: NNModel, X) -> Array:
    """Analytic Jacobian of the one-step residuals (standardised) in `ravel_pytree` order.

    For $z = W_2 \tanh(W_1 x' + b_1) + b_2 + L x$ (one hidden layer): 77 columns for the
    2-15-2 net. Materialised directly: `jax.jacfwd` would push one tangent per parameter
    through the network, about 50x slower on CPU for this size.
    """
    xn = (X - model.x_mean) / model.x_std
    xi = xn if model.n_mlp_in < 0 else xn[:, : model.n_mlp_in]
    l1, l2 = model.mlp.layers
    H = jnp.tanh(xi @ l1.weight.T + l1.bias)
    G = 1.0 - H**2
    n, n_out = X.shape[0], l2.weight.shape[0]
    eye = jnp.eye(n_out, dtype=X.dtype)
    gw = G[:, None, :] * l2.weight[None, :, :]  # (n, out, hidden)
    parts = [
        (gw[:, :, :, None] * xi[:, None, None, :]).reshape(n, n_out, -1),  # W1, row-major
        gw,  # b1
        (eye[None, :, :, None] * H[:, None, None, :]).reshape(n, n_out, -1),  # W2
        jnp.broadcast_to(eye, (n, n_out, n_out)),  # b2
    ]
    if model.linear is not None:
        parts.append((eye[None, :, :, None] * xn[:, None, None, :]).reshape(n, n_out, -1))
    return jnp.concatenate(parts, axis=2).reshape(n * n_out, -1)


def _residuals(model: NNModel, X, T, sims, kind: str):
    """Training/validation residuals in standardised output units."""
    if kind == "one-step":
        return ((jax.vmap(model)(X) - T) / model.y_std).reshape(-1)
    t0 = model.n_initial
    out = []
    for u, y in sims:
        yh = _narx_predict(model, u, y, y.shape[0])
        out.append(((yh[t0:] - y[t0:]) / model.y_std).reshape(-1))
    return jnp.concatenate(out)


@eqx.filter_jit
def _train_lm(
    model,
    data,
    loss: str,
    validate_on: str,
    epochs: int,
    max_fail: int,
    mu0,
    min_grad,
    use_val: bool,
    weight_decay,
):
    params, static = eqx.partition(_trainable(model), eqx.is_inexact_array)
    theta0, unravel = ravel_pytree(params)
    P = theta0.shape[0]

    def net(theta):
        return _with_trainable(model, eqx.combine(unravel(theta), static))

    n_res = _residuals(model, data["X"], data["T"], data["sims"], loss).shape[0]

    def resid(theta):
        r = _residuals(net(theta), data["X"], data["T"], data["sims"], loss)
        # L2 penalty as extra residuals, scaled so that lambda is per mean squared error
        return jnp.concatenate([r, jnp.sqrt(weight_decay * n_res) * theta])

    def val_loss(theta):
        r = _residuals(net(theta), data["Xv"], data["Tv"], data["vsims"], validate_on)
        return jnp.mean(r**2)

    def jacobian(theta):
        if loss == "one-step" and len(model.mlp.layers) == 2:
            J = _onestep_jacobian(net(theta), data["X"]) / 1.0
            return jnp.concatenate([J, jnp.sqrt(weight_decay * n_res) * jnp.eye(P, dtype=J.dtype)])
        return jax.jacfwd(resid)(theta)

    s = trainlm(
        resid, theta0, val=val_loss, epochs=epochs, max_fail=max_fail, mu0=mu0,
        min_grad=min_grad, n_res=n_res, train_metric=lambda c: c / n_res, jacobian=jacobian,
        use_val=use_val,
    )  # fmt: skip
    final = s["best_theta"] if use_val else s["theta"]
    return net(final), s["tr"], s["va"], s["epoch"], s["best_epoch"], s["code"]


@eqx.filter_jit
def _train_adam(
    model,
    data,
    loss: str,
    validate_on: str,
    epochs: int,
    max_fail: int,
    lr,
    use_val: bool,
    weight_decay,
):
    params, static = eqx.partition(_trainable(model), eqx.is_inexact_array)
    opt = optax.adam(lr)
    # Adam improves slowly per step, so the validation patience is counted in units of
    # 10 * max_fail steps (a 6-step patience would stop Adam almost at once).
    patience = 10 * max_fail

    def net(p):
        return _with_trainable(model, eqx.combine(p, static))

    def train_loss(p):
        r = _residuals(net(p), data["X"], data["T"], data["sims"], loss)
        th = ravel_pytree(p)[0]
        return jnp.mean(r**2) + weight_decay * jnp.sum(th**2)

    def val_loss(p):
        return jnp.mean(_residuals(net(p), data["Xv"], data["Tv"], data["vsims"], validate_on) ** 2)

    def cond(s):
        return (s["epoch"] < epochs) & (s["code"] < 0)

    def body(s):
        tr, g = jax.value_and_grad(train_loss)(s["p"])
        upd, st = opt.update(g, s["st"], s["p"])
        p = optax.apply_updates(s["p"], upd)
        va = val_loss(p)
        improved = va < s["best_val"]
        best_p = jax.tree_util.tree_map(lambda a, b: jnp.where(improved, a, b), p, s["best_p"])
        fails = jnp.where(improved, 0, s["fails"] + 1)
        code = jnp.where(use_val & (fails >= patience), 1, -1)
        return dict(
            p=p,
            st=st,
            epoch=s["epoch"] + 1,
            best_p=best_p,
            best_val=jnp.where(improved, va, s["best_val"]),
            best_epoch=jnp.where(improved, s["epoch"] + 1, s["best_epoch"]),
            fails=fails,
            code=code,
            tr=s["tr"].at[s["epoch"]].set(tr),
            va=s["va"].at[s["epoch"]].set(va),
        )

    dtype = data["X"].dtype
    nan = jnp.full(epochs, jnp.nan, dtype)
    s0 = dict(
        p=params,
        st=opt.init(params),
        epoch=jnp.asarray(0),
        best_p=params,
        best_val=jnp.asarray(jnp.inf, dtype),
        best_epoch=jnp.asarray(0),
        fails=jnp.asarray(0),
        code=jnp.asarray(-1),
        tr=nan,
        va=nan,
    )
    s = jax.lax.while_loop(cond, body, s0)
    final = s["best_p"] if use_val else s["p"]
    code = jnp.where(s["code"] < 0, 0, s["code"])
    return net(final), s["tr"], s["va"], s["epoch"], s["best_epoch"], code
