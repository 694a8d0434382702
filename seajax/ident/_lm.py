r"""Levenberg-Marquardt with early stopping on a validation block (MATLAB `trainlm` rules).

One loop, shared by the network identifiers (`ident.nn`, `ident.nss`): at each epoch the
Gauss-Newton system $(J^\top J + \mu I)\,d = J^\top r$ is solved by Cholesky (lineax),
$\mu$ is multiplied by 10 until the step lowers the cost (up to $\mu = 10^{10}$) and
divided by 10 after an accepted step; the validation criterion is evaluated after every
epoch, the best parameters are kept, and training stops after `max_fail` epochs without
a validation improvement, when no step lowers the cost, when $\|J^\top r\| <$ `min_grad`,
or after `epochs` epochs. `optimistix.least_squares` does not offer early stopping on a
separate block between steps, hence this loop (written as one `lax.while_loop`); its
stopping state is the `EarlyStopping` record that the Adam loop of `nn` carries too.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array, Float

from ._early_stopping import EarlyStopping

__all__ = ["trainlm"]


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
