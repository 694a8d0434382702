r"""`nn`: training of the neural-network identifier (`NNModel`, see `_network`).

Training is full-batch on the estimation block with early stopping on the validation
block (MATLAB `trainlm`: stop after `max_fail` consecutive epochs without a new best
validation error, return the best-validation weights; the `EarlyStopping` record):

- `optimizer="lm"`: Levenberg-Marquardt as MATLAB's `trainlm` (the paper's choice):
  $\delta = (J^TJ + \mu I)^{-1}J^Tr$, $\mu$ times 10 until the cost falls, divided by 10
  after each accepted step. Written here with a `lax.while_loop` over epochs and a
  Cholesky solve from lineax, because early stopping on a validation set is not
  something `optimistix.LevenbergMarquardt` can do between its steps; the whole run
  (up to `epochs` epochs) is one jitted call.
- `optimizer="adam"`: optax Adam on the mean squared one-step error, same early stopping.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float, PRNGKeyArray

from ._checks import check_nonlinear, require_ints
from ._data import IOData, experiments
from ._early_stopping import EarlyStopping, TrainingResult
from ._lm import trainlm
from ._network import NNModel, initial_model, narx_predict, one_step_data

__all__ = ["NNFit", "nn"]


class NNFit(TrainingResult):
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
    r"""Train an MLP identifier (the method: see the module docstrings of `_nn` and `_network`).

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
    require_ints(
        ("na", na, 0), ("nb", nb, 1), ("nk", nk, 0), ("hidden", hidden, 1), ("epochs", epochs, 1),
        ("max_fail", max_fail, 1),
    )  # fmt: skip
    exps = experiments(train)
    vexps = experiments(validation) if validation is not None else exps[:1]
    X, T = one_step_data(exps, structure, na, nb, nk)
    Xv, Tv = one_step_data(vexps, structure, na, nb, nk)
    check_nonlinear(nonlinear)
    n_mlp_in = -1
    if nonlinear == "outputs":
        if structure != "narx" or not linear_bypass or na < 1:
            raise ValueError(
                "`nonlinear='outputs'` needs structure='narx', na >= 1 and linear_bypass=True"
            )
        n_mlp_in = na * exps[0].n_y
    model = initial_model(
        X, T, exps[0], key=key, structure=structure, na=na, nb=nb, nk=nk, hidden=hidden,
        linear_bypass=linear_bypass, n_mlp_in=n_mlp_in,
    )  # fmt: skip
    data = dict(
        X=jnp.asarray(X),
        T=jnp.asarray(T),
        Xv=jnp.asarray(Xv),
        Tv=jnp.asarray(Tv),
        sims=tuple((d.u, d.y) for d in exps),
        vsims=tuple((d.u, d.y) for d in vexps),
    )
    step_size = mu if optimizer == "lm" else learning_rate
    trained, es = _train(
        model, data, optimizer, loss, validate_on, epochs, max_fail, step_size, min_grad,
        validation is not None, weight_decay,
    )  # fmt: skip
    return NNFit(
        model=trained,
        train_loss=es.train,
        val_loss=es.val,
        **es.result_fields(),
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
        yh = narx_predict(model, u, y, y.shape[0])
        out.append(((yh[t0:] - y[t0:]) / model.y_std).reshape(-1))
    return jnp.concatenate(out)


@eqx.filter_jit
def _train(
    model: NNModel,
    data: dict,
    optimizer: str,
    loss: str,
    validate_on: str,
    epochs: int,
    max_fail: int,
    step_size,
    min_grad,
    use_val: bool,
    weight_decay,
) -> tuple[NNModel, EarlyStopping]:
    r"""Train the network (and the linear bypass) of `model` on `data` by `optimizer`
    ("lm": `step_size` is the initial damping $\mu$; "adam": the learning rate), early
    stopping on the validation criterion. **Returns:** the trained model (best
    validation weights if `use_val`, else the last) and the `EarlyStopping` record."""
    params, static = eqx.partition(_trainable(model), eqx.is_inexact_array)

    def net(p):
        return _with_trainable(model, eqx.combine(p, static))

    def errors(p):
        return _residuals(net(p), data["X"], data["T"], data["sims"], loss)

    def val_loss(p):
        return jnp.mean(_residuals(net(p), data["Xv"], data["Tv"], data["vsims"], validate_on) ** 2)

    if optimizer == "adam":
        # Adam improves slowly per step, so the validation patience is counted in units of
        # 10 * max_fail steps (a 6-step patience would stop Adam almost at once).
        last, es = _adam(params, errors, val_loss, epochs, 10 * max_fail, step_size, use_val,
                         weight_decay, data["X"].dtype)  # fmt: skip
        return net(es.best if use_val else last), es
    theta0, unravel = ravel_pytree(params)
    n_res = errors(params).shape[0]
    # L2 penalty as extra residuals, scaled so that lambda is per mean squared error
    penalty = jnp.sqrt(weight_decay * n_res)

    def resid(theta):
        return jnp.concatenate([errors(unravel(theta)), penalty * theta])

    def jacobian(theta):
        if loss == "one-step" and len(model.mlp.layers) == 2:
            J = _onestep_jacobian(net(unravel(theta)), data["X"])
            return jnp.concatenate([J, penalty * jnp.eye(theta.shape[0], dtype=J.dtype)])
        return jax.jacfwd(resid)(theta)

    last, es = trainlm(
        resid, theta0, val=lambda theta: val_loss(unravel(theta)), epochs=epochs,
        max_fail=max_fail, mu0=step_size, min_grad=min_grad, n_res=n_res,
        train_metric=lambda c: c / n_res, jacobian=jacobian, use_val=use_val,
    )  # fmt: skip
    return net(unravel(es.best if use_val else last)), es


def _adam(params, errors, val_loss, epochs, patience, lr, use_val, weight_decay, dtype):
    """optax Adam on the mean squared `errors` plus the L2 penalty, with early stopping."""
    opt = optax.adam(lr)

    def train_loss(p):
        return jnp.mean(errors(p) ** 2) + weight_decay * jnp.sum(ravel_pytree(p)[0] ** 2)

    def body(carry):
        p, st, es = carry
        tr, g = jax.value_and_grad(train_loss)(p)
        upd, st = opt.update(g, st, p)
        p = optax.apply_updates(p, upd)
        return p, st, es.record(p, tr, val_loss(p), patience=patience, use_val=use_val)

    es0 = EarlyStopping.start(params, epochs, dtype)
    p, _, es = jax.lax.while_loop(
        lambda carry: carry[2].running(epochs), body, (params, opt.init(params), es0)
    )
    return p, es.finish()
