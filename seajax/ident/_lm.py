r"""Levenberg-Marquardt with early stopping on a validation block (MATLAB `trainlm` rules).

One loop, shared by the network identifiers (`ident.nn`, `ident.nss`): at each epoch the
Gauss-Newton system $(J^\top J + \mu I)\,d = J^\top r$ is solved by Cholesky (lineax),
$\mu$ is multiplied by 10 until the step lowers the cost (up to $\mu = 10^{10}$) and
divided by 10 after an accepted step; the validation criterion is evaluated after every
epoch, the best parameters are kept, and training stops after `max_fail` epochs without
a validation improvement, when no step lowers the cost, when $\|J^\top r\| <$ `min_grad`,
or after `epochs` epochs. `optimistix.least_squares` does not offer early stopping on a
separate block between steps, hence this loop (written as one `lax.while_loop`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array, Float

__all__ = ["trainlm", "STOP_CODES"]

STOP_CODES = ("max_epochs", "validation", "mu_max", "min_grad")  # by stop code 0-3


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
) -> dict:
    """Run the loop from `theta0`; `resid(theta)` the residual vector, `val(theta)` the
    validation criterion (lower is better), `train_metric(cost)` what `tr` records.

    **Returns:** a dict with `theta` (last), `best_theta` (best on validation), `tr`, `va`
    (per-epoch histories, NaN after the stop), `epoch` (epochs run), `best_epoch` and
    `code` (see `STOP_CODES`).
    """
    P = theta0.shape[0]
    jac = jax.jacfwd(resid) if jacobian is None else jacobian

    def cond(s):
        return (s["epoch"] < epochs) & (s["code"] < 0)

    def body(s):
        theta, mu = s["theta"], s["mu"]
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
        va = val(theta)
        improved = va < s["best_val"]
        fails = jnp.where(improved, 0, s["fails"] + 1)
        code = jnp.where(use_val & (fails >= max_fail), 1, -1)
        code = jnp.where(~ok, 2, code)
        code = jnp.where(jnp.linalg.norm(g) < min_grad, 3, code)
        return dict(
            theta=theta,
            mu=mu,
            epoch=s["epoch"] + 1,
            best_theta=jnp.where(improved, theta, s["best_theta"]),
            best_val=jnp.where(improved, va, s["best_val"]),
            best_epoch=jnp.where(improved, s["epoch"] + 1, s["best_epoch"]),
            fails=fails,
            code=code,
            tr=s["tr"].at[s["epoch"]].set(tr),
            va=s["va"].at[s["epoch"]].set(va),
        )

    nan = jnp.full(epochs, jnp.nan, theta0.dtype)
    best0 = jnp.asarray(jnp.inf, theta0.dtype) if best_val0 is None else best_val0
    s0 = dict(
        theta=theta0,
        mu=jnp.asarray(mu0, theta0.dtype),
        epoch=jnp.asarray(0),
        best_theta=theta0,
        best_val=best0,
        best_epoch=jnp.asarray(0),
        fails=jnp.asarray(0),
        code=jnp.asarray(-1),
        tr=nan,
        va=nan,
    )
    s = jax.lax.while_loop(cond, body, s0)
    s["code"] = jnp.where(s["code"] < 0, 0, s["code"])
    return s
