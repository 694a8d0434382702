r"""Gradient refinement of LQR weights with optax, through `lqr` and the closed-loop cost.

The swarm finds the basin; gradients finish the job. The fitness is differentiable:
`seajax.lqr` differentiates the CARE implicitly (one adjoint Lyapunov solve), the exact
cost differentiates through one matrix exponential and the doubling, and the diffrax
closed loop through the adjoint of the integrator. The weights are optimised in
$\log_{10}$ (positive, and scale-free: `K` depends on ratios of weights).

The whole loop is one compiled `lax.while_loop` of optimizer steps, stopped when the
cost changes by less than `tol` (relative) for `patience` steps, the gradient is below
`gtol`, or after `max_steps`. The best point seen is returned (Adam is not monotone).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, Int

from .task import LQRTask

__all__ = ["RefineResult", "refine", "refine_lqr"]


class RefineResult(eqx.Module):
    """Result of `refine`.

    **Fields:** `x` (best point, the optimised variable), `cost` (its cost), `history`
    `(max_steps,)` (the cost at each step's point; NaN after the stop), `n_steps` (steps
    taken), `n_evaluations` (cost-and-gradient evaluations, line-search ones included),
    `x0`, `cost0` (the start), `converged` (a tolerance stopped it, not `max_steps`),
    `failed` (a non-finite cost or gradient stopped it).
    """

    x: Float[Array, " n"]
    cost: Float[Array, ""]
    history: Float[Array, " max_steps"]
    n_steps: Int[Array, ""]
    n_evaluations: Int[Array, ""]
    x0: Float[Array, " n"]
    cost0: Float[Array, ""]
    converged: Bool[Array, ""]
    failed: Bool[Array, ""]


def _is_lbfgs(opt) -> bool:
    return isinstance(opt, optax.GradientTransformationExtraArgs)


@eqx.filter_jit
def _refine_loop(fn, x0, optimizer, max_steps, tol, gtol, patience, lower, upper):
    vg = jax.value_and_grad(fn)
    extra = _is_lbfgs(optimizer)
    f0, g0 = vg(x0)
    state0 = optimizer.init(x0)
    hist0 = jnp.full((max_steps,), jnp.nan, f0.dtype)
    i32 = jnp.int32

    def ls_count(state):
        try:
            return jnp.asarray(optax.tree_utils.tree_get(state, "num_linesearch_steps"), i32)
        except Exception:  # optimizers without a line search
            return jnp.zeros((), i32)

    def cond(c):
        i, x, f, g, st, best_x, best_f, stall, nev, hist, bad = c
        gn = jnp.sqrt(jnp.sum(g**2))
        return (i < max_steps) & (stall < patience) & (gn > gtol) & ~bad

    def body(c):
        i, x, f, g, st, best_x, best_f, stall, nev, hist, bad = c
        if extra:
            upd, st = optimizer.update(g, st, x, value=f, grad=g, value_fn=fn)
            nev_ls = ls_count(st)
        else:
            upd, st = optimizer.update(g, st, x)
            nev_ls = jnp.zeros((), i32)
        x_new = optax.apply_updates(x, upd)
        if lower is not None:
            x_new = jnp.clip(x_new, lower, upper)
        f_new, g_new = vg(x_new)
        bad_new = ~(jnp.isfinite(f_new) & jnp.all(jnp.isfinite(g_new)))
        better = (f_new < best_f) & ~bad_new
        flat = jnp.abs(f_new - f) <= tol * jnp.abs(f_new)
        stall = jnp.where(flat, stall + 1, 0)
        return (
            i + 1, x_new, f_new, g_new, st,
            jnp.where(better, x_new, best_x), jnp.where(better, f_new, best_f),
            stall, nev + 1 + nev_ls, hist.at[i].set(f_new), bad_new,
        )  # fmt: skip

    c0 = (
        jnp.zeros((), i32), x0, f0, g0, state0, x0, f0, jnp.zeros((), i32),
        jnp.ones((), i32), hist0, ~jnp.isfinite(f0),
    )  # fmt: skip
    i, x, f, g, st, best_x, best_f, stall, nev, hist, bad = jax.lax.while_loop(cond, body, c0)
    gn = jnp.sqrt(jnp.sum(g**2))
    converged = ((stall >= patience) | (gn <= gtol)) & ~bad
    return RefineResult(
        x=best_x,
        cost=best_f,
        history=hist,
        n_steps=i,
        n_evaluations=nev,
        x0=x0,
        cost0=f0,
        converged=converged,
        failed=bad,
    )


def refine(
    cost: Callable[[Array], Array],
    x0: Float[Array, " n"],
    *,
    optimizer: optax.GradientTransformation | None = None,
    max_steps: int = 200,
    tol: float = 1e-9,
    gtol: float = 0.0,
    patience: int = 5,
    lower: Float[Array, " n"] | None = None,
    upper: Float[Array, " n"] | None = None,
) -> RefineResult:
    r"""Minimise a differentiable scalar `cost(x)` from `x0` with an optax optimizer.

    **Arguments:**

    - `cost`: `x -> scalar`, differentiable (e.g. `lambda x: task.fitness(10**x)`).
    - `x0`: the start `(n,)`.
    - `optimizer`: any optax transformation; default `optax.adam(0.05)`. An
      `optax.lbfgs()` gets the value, gradient and `value_fn` its line search needs.
    - `max_steps`, `tol`, `patience`: stop when
      $|f_{k+1} - f_k| \le tol\,|f_{k+1}|$ in `patience` consecutive steps;
      `gtol`: stop when $\|\nabla f\|_2 \le gtol$.
    - `lower`, `upper`: optional box, enforced by projection after each step.

    **Returns:** a `RefineResult` (best point, its cost, the cost history, step and
    evaluation counts).
    """
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    if x0.ndim != 1:
        raise ValueError(f"`x0` must be a 1-D array; got shape {x0.shape}")
    if not isinstance(max_steps, int | np.integer) or max_steps < 1:
        raise ValueError(f"`max_steps` must be a positive int; got {max_steps!r}")
    if not isinstance(patience, int | np.integer) or patience < 1:
        raise ValueError(f"`patience` must be a positive int; got {patience!r}")
    if (lower is None) != (upper is None):
        raise ValueError("`lower` and `upper` must be given together; got only one of them")
    if lower is not None:
        lower = jnp.asarray(lower, x0.dtype)
        upper = jnp.asarray(upper, x0.dtype)
    optimizer = optax.adam(0.05) if optimizer is None else optimizer
    return _refine_loop(
        cost, x0, optimizer, int(max_steps), float(tol), float(gtol), int(patience), lower, upper
    )


class _LogCost(eqx.Module):
    task: LQRTask
    path: str = eqx.field(static=True)

    def __call__(self, x):
        if self.path == "exact":
            return self.task.fitness(self._particle(x))
        res = self.task.gain(self._particle(x))
        J = self.task.cost_closed_loop(res.K, method="diffrax")
        return jnp.where(res.ok, J, jnp.inf)

    def _particle(self, x):
        return 10.0**x if self.task.parametrisation == "paper" else x


def refine_lqr(
    task: LQRTask,
    p0: Float[Array, " n_dims"],
    *,
    cost: str = "exact",
    optimizer: optax.GradientTransformation | None = None,
    max_steps: int = 200,
    tol: float = 1e-9,
    gtol: float = 0.0,
    patience: int = 5,
) -> tuple[Float[Array, " n_dims"], RefineResult]:
    r"""Refine the LQR weights of `task` from the particle `p0` (e.g. the PSO's best).

    Optimises $\log_{10}$ of the weights: for the `"paper"` parametrisation
    $x = \log_{10}(q, r_w)$, for `"log_diag"` the particle already is. `cost="exact"`
    differentiates `task.fitness` (CARE implicit gradient + the exact Stein-sum cost);
    `cost="diffrax"` the diffrax closed loop (`task.cost_closed_loop`), slower, the
    general path. Unbounded: refinement may leave the PSO box.

    **Returns:** `(p, result)`: the refined particle (in `task`'s parametrisation) and
    the `RefineResult` (in log-space).
    """
    if cost not in ("exact", "diffrax"):
        raise ValueError(f"`cost` must be 'exact' or 'diffrax'; got {cost!r}")
    p0 = jnp.asarray(p0, task.A.dtype)
    if p0.shape != (task.n_dims,):
        raise ValueError(f"`p0` must have shape ({task.n_dims},); got {p0.shape}")
    x0 = jnp.log10(p0) if task.parametrisation == "paper" else p0
    fn = _LogCost(task=task, path=cost)
    res = refine(
        fn, x0, optimizer=optimizer, max_steps=max_steps, tol=tol, gtol=gtol, patience=patience
    )
    p = 10.0**res.x if task.parametrisation == "paper" else res.x
    return p, res
