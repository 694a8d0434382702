r"""Levenberg-Marquardt with early stopping on a validation block (MATLAB `trainlm` rules).

One loop, shared by the network identifiers (`ident.nn`, `ident.nss`, `ident.neural_ss`):
at each epoch the
Gauss-Newton system $(J^\top J + \mu I)\,d = J^\top r$ is solved by Cholesky (lineax),
$\mu$ is multiplied by 10 until the step lowers the cost (up to $\mu = 10^{10}$) and
divided by 10 after an accepted step; the validation criterion is evaluated after every
epoch, the best parameters are kept, and training stops after `max_fail` epochs without
a validation improvement, when no step lowers the cost, when $\|J^\top r\| <$ `min_grad`,
or after `epochs` epochs. `optimistix.least_squares` does not offer early stopping on a
separate block between steps, hence this loop (written as one `lax.while_loop`); its
stopping state is the `EarlyStopping` record that the Adam loop of `nn` carries too.

`train_output_error` is that loop over a state-space model's `params` and its estimation
block's initial state together (the output-error fits of `nss` and `neural_ss`), and
`check_blocks` / `check_init_window` the checks of their two training blocks.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float

from ._data import IOData
from ._early_stopping import EarlyStopping

__all__ = ["trainlm", "train_output_error", "check_blocks", "check_init_window"]


def check_blocks(train, validation, *, siso: bool = False) -> None:
    """`train` and `validation` are `IOData` (SISO each with `siso`) with the same signals
    and sample time; `ValueError` naming the block otherwise."""
    for name, d in (("train", train), ("validation", validation)):
        if not isinstance(d, IOData):
            raise ValueError(f"`{name}` must be one IOData; got {type(d).__name__}")
        if siso and (d.n_u != 1 or d.n_y != 1):
            raise ValueError(f"`{name}` must be SISO (n_u=1, n_y=1); got {d.n_u}, {d.n_y}")
    if (train.n_u, train.n_y) != (validation.n_u, validation.n_y):
        raise ValueError(
            f"`train` and `validation` must have the same inputs and outputs; got "
            f"{train.n_u}x{train.n_y} and {validation.n_u}x{validation.n_y}"
        )
    if not np.isclose(train.dt, validation.dt):
        raise ValueError(
            f"`train` and `validation` must have the same dt; got {train.dt} and {validation.dt}"
        )


def check_init_window(init_samples: int, validation) -> None:
    """The validation block's initial-state window must leave samples to score."""
    if init_samples >= validation.n_samples:
        raise ValueError(
            f"`init_samples` must be < the validation length {validation.n_samples}; "
            f"got {init_samples}"
        )


def train_output_error(model, x0, resid, val, *, n_res: int, train_metric, epochs: int,
                       max_fail, mu0, min_grad):  # fmt: skip
    """`trainlm` over `(model.params, x0)`: `resid(m, x0)` the estimation residuals of the
    model `m` from the initial state `x0`, `val(m)` its validation criterion.

    **Returns:** `(best model, its x0, EarlyStopping record)`.
    """
    theta0, unravel = ravel_pytree((model.params, x0))

    def split(theta):
        p, x = unravel(theta)
        return eqx.tree_at(lambda m: m.params, model, p), x

    def val_theta(theta):
        return val(split(theta)[0])

    _, es = trainlm(
        lambda theta: resid(*split(theta)), theta0, val=val_theta, epochs=epochs,
        max_fail=max_fail, mu0=mu0, min_grad=min_grad, n_res=n_res,
        train_metric=train_metric, best_val0=val_theta(theta0),
    )  # fmt: skip
    best, xb = split(es.best)
    return best, xb, es


def trainlm(
    resid: Callable[[Array], Array],
    theta0: Float[Array, " P"],
    *,
    val: Callable[[Array], Array],
    epochs: int,
    max_fail,
    mu0,
    min_grad,
    n_res: int,
    train_metric: Callable[[Array], Array],
    jacobian: Callable[[Array], Array] | None = None,
    use_val=True,
    best_val0=None,
) -> tuple[Array, EarlyStopping]:
    """Run the loop from `theta0`; `resid(theta)` the residual vector, `val(theta)` the
    validation criterion (lower is better), `train_metric(cost)` what the training
    history records.

    **Returns:** `(theta, stopping)`: the last parameters and the finished
    `EarlyStopping` record (`best` the best parameters on validation, the histories,
    `epoch`, `best_epoch` and `code`, see `_early_stopping.STOP_CODES`).
    """
    P = theta0.shape[0]
    jac = jax.jacfwd(resid) if jacobian is None else jacobian

    def cond(carry):
        return carry[2].running(epochs)

    def body(carry):
        theta, mu, es = carry
        r = resid(theta)
        cost = jnp.sum(r**2)
        J = jac(theta)
        g = J.T @ r
        H = J.T @ J

        def try_step(mu_c):
            op = lx.MatrixLinearOperator(H + mu_c * jnp.eye(P), lx.positive_semidefinite_tag)
            d = lx.linear_solve(op, g, lx.Cholesky(), throw=False).value
            th_new = theta - d
            c_new = jnp.sum(resid(th_new) ** 2)
            return mu_c, th_new, c_new

        def inner_cond(c):
            mu_c, _, c_new = c
            return ((c_new >= cost) | ~jnp.isfinite(c_new)) & (mu_c <= 1e10)

        mu_c, th_new, c_new = jax.lax.while_loop(
            inner_cond, lambda c: try_step(c[0] * 10.0), try_step(mu)
        )
        ok = (c_new < cost) & jnp.isfinite(c_new)
        theta = jnp.where(ok, th_new, theta)
        mu = jnp.where(ok, mu_c * 0.1, mu_c)
        tr = train_metric(jnp.where(ok, c_new, cost))
        es = es.record(theta, tr, val(theta), patience=max_fail, use_val=use_val)
        es = es.stop(~ok, 2).stop(jnp.linalg.norm(g) < min_grad, 3)
        return theta, mu, es

    es0 = EarlyStopping.start(theta0, epochs, theta0.dtype, best_val0)
    theta, _, es = jax.lax.while_loop(cond, body, (theta0, jnp.asarray(mu0, theta0.dtype), es0))
    return theta, es.finish()
