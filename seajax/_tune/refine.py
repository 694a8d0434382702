r"""Gradient refinement of LQR weights with optax, through `lqr` and the closed-loop cost.

The swarm finds the basin; gradients finish the job. The fitness is differentiable:
`seajax.lqr` differentiates the CARE implicitly (one adjoint Lyapunov solve), the exact
cost differentiates through one matrix exponential and the doubling, and the diffrax
closed loop through the adjoint of the integrator. The weights are optimised in
$\log_{10}$ (positive, and scale-free: `K` depends on ratios of weights).

The whole loop is one compiled `lax.while_loop` of optimizer steps, stopped when the
cost changes by less than `tol` (relative) for `patience` steps, the gradient is below
`gtol`, or after `max_steps`. The best point seen is returned (Adam is not monotone).
With a checkpoint, progress or `stop_after`, the same loop runs in compiled chunks, with
the same result bit for bit (`seajax.refine_resumable` is the same function).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, Int

from .checkpoint import corrupt_checkpoint, load_checkpoint, progress_reporter, save_checkpoint
from .checks import check_count
from .task import LQRTask

__all__ = ["RefineResult", "refine", "refine_resumable", "refine_lqr"]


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


class _RefineState(NamedTuple):
    """The optimizer loop's state (also what a refinement checkpoint holds)."""

    i: Array  # steps taken
    x: Array
    f: Array
    g: Array
    opt_state: Any
    best_x: Array
    best_f: Array
    stall: Array  # consecutive steps with a relative change below `tol`
    n_evaluations: Array
    history: Array
    bad: Array  # a non-finite cost or gradient stopped it
    cost0: Array


def _start(fn, x0, optimizer, max_steps) -> _RefineState:
    f0, g0 = jax.value_and_grad(fn)(x0)
    i32 = jnp.int32
    return _RefineState(
        i=jnp.zeros((), i32), x=x0, f=f0, g=g0, opt_state=optimizer.init(x0), best_x=x0,
        best_f=f0, stall=jnp.zeros((), i32), n_evaluations=jnp.ones((), i32),
        history=jnp.full((max_steps,), jnp.nan, f0.dtype), bad=~jnp.isfinite(f0), cost0=f0,
    )  # fmt: skip


_refine_start = eqx.filter_jit(_start)


def _stopped(c: _RefineState, gtol, patience) -> Array:
    """A tolerance or a failure stopped the loop (the step limit aside)."""
    return (c.stall >= patience) | (jnp.sqrt(jnp.sum(c.g**2)) <= gtol) | c.bad


@eqx.filter_jit
def _refine_loop(
    fn, x0, optimizer, max_steps, tol, gtol, patience, lower, upper, carry=None, limit=None
) -> _RefineState:
    """The optimizer loop from `x0` (or from `carry`), until step `limit` or a stop."""
    vg = jax.value_and_grad(fn)
    extra = _is_lbfgs(optimizer)
    i32 = jnp.int32
    carry = _start(fn, x0, optimizer, max_steps) if carry is None else carry
    limit = max_steps if limit is None else limit

    def ls_count(state):
        n = optax.tree_utils.tree_get(state, "num_linesearch_steps")  # None: no line search
        return jnp.zeros((), i32) if n is None else jnp.asarray(n, i32)

    def cond(c):
        return (c.i < limit) & ~_stopped(c, gtol, patience)

    def body(c):
        if extra:
            upd, st = optimizer.update(c.g, c.opt_state, c.x, value=c.f, grad=c.g, value_fn=fn)
            nev_ls = ls_count(st)
        else:
            upd, st = optimizer.update(c.g, c.opt_state, c.x)
            nev_ls = jnp.zeros((), i32)
        x_new = optax.apply_updates(c.x, upd)
        if lower is not None:
            x_new = jnp.clip(x_new, lower, upper)
        f_new, g_new = vg(x_new)
        bad_new = ~(jnp.isfinite(f_new) & jnp.all(jnp.isfinite(g_new)))
        better = (f_new < c.best_f) & ~bad_new
        flat = jnp.abs(f_new - c.f) <= tol * jnp.abs(f_new)
        return c._replace(
            i=c.i + 1, x=x_new, f=f_new, g=g_new, opt_state=st,
            best_x=jnp.where(better, x_new, c.best_x), best_f=jnp.where(better, f_new, c.best_f),
            stall=jnp.where(flat, c.stall + 1, 0), n_evaluations=c.n_evaluations + 1 + nev_ls,
            history=c.history.at[c.i].set(f_new), bad=bad_new,
        )  # fmt: skip

    return jax.lax.while_loop(cond, body, carry)


def _refine_result(c: _RefineState, x0, gtol, patience) -> RefineResult:
    return RefineResult(
        x=c.best_x,
        cost=c.best_f,
        history=c.history,
        n_steps=c.i,
        n_evaluations=c.n_evaluations,
        x0=x0,
        cost0=c.cost0,
        converged=_stopped(c, gtol, patience) & ~c.bad,
        failed=c.bad,
    )


def _check_refine_args(x0, max_steps, patience, lower, upper):
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    if x0.ndim != 1:
        raise ValueError(f"`x0` must be a 1-D array; got shape {x0.shape}")
    check_count("max_steps", max_steps)
    check_count("patience", patience)
    if (lower is None) != (upper is None):
        raise ValueError("`lower` and `upper` must be given together; got only one of them")
    if lower is not None:
        lower = jnp.asarray(lower, x0.dtype)
        upper = jnp.asarray(upper, x0.dtype)
    return x0, lower, upper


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
    chunk: int = 50,
    checkpoint: str | os.PathLike | None = None,
    progress: bool | Callable[[int, float], None] = False,
    stop_after: int | None = None,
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
    - `checkpoint` (a path), `progress` (`True` for a `ProgressBar` on stderr, or a
      callable `(steps_done, best_cost)`), `stop_after` (stop, checkpointed, after this
      many steps in total: an interruption, or a run split over sessions): with any of
      them the loop runs in compiled chunks of `chunk` steps; the loop state (point,
      gradient, optimizer state, best point, stall count, history) is saved to
      `checkpoint` after every chunk (`save_checkpoint`: atomic, no pickle) and, if the
      file exists when called, the run resumes from it. The result is the same, bit for
      bit, as one uninterrupted loop.

    The checkpoint records what defines the run: `x0`, `max_steps`, `tol`, `gtol`,
    `patience`, the box (`lower`, `upper`) and the dtype; resuming with any of them changed
    raises `ValueError` naming the file and each mismatching field (old and new value).
    `chunk`, `progress` and `stop_after` may change. The `cost` function and the
    `optimizer` are **not** recorded (functions and optax transformations cannot be hashed
    reliably): another optimizer is detected only when its state has another structure
    (e.g. Adam vs L-BFGS), another cost or learning rate not at all. A corrupt or
    truncated checkpoint raises `seajax.CheckpointError` naming the file.

    **Returns:** a `RefineResult` (best point, its cost, the cost history, step and
    evaluation counts); after `stop_after`, the partial run.
    """
    x0, lower, upper = _check_refine_args(x0, max_steps, patience, lower, upper)
    check_count("chunk", chunk)
    check_count("stop_after", stop_after, allow_none=True)
    optimizer = optax.adam(0.05) if optimizer is None else optimizer
    max_steps, tol, gtol, patience = int(max_steps), float(tol), float(gtol), int(patience)
    loop = (cost, x0, optimizer, max_steps, tol, gtol, patience, lower, upper)
    if checkpoint is None and not progress and stop_after is None:
        return _refine_result(_refine_loop(*loop), x0, gtol, patience)
    carry = _refine_start(cost, x0, optimizer, max_steps)  # also the checkpoint template
    run = None
    if checkpoint is not None:
        run = {
            "kind": "refine_resumable", "format": 1, "x0": np.asarray(x0).tolist(),
            "dtype": str(x0.dtype), "max_steps": max_steps, "tol": tol, "gtol": gtol,
            "patience": patience,
            "lower": None if lower is None else np.asarray(lower).tolist(),
            "upper": None if upper is None else np.asarray(upper).tolist(),
        }  # fmt: skip
        if os.path.exists(checkpoint):
            carry = load_checkpoint(checkpoint, carry, run=run)
            if not 0 <= int(carry.i) <= max_steps:
                raise corrupt_checkpoint(
                    os.fspath(checkpoint),
                    f"inconsistent refinement state: step {int(carry.i)} outside "
                    f"[0, max_steps={max_steps}]",
                )
    report = progress_reporter(progress, max_steps, label="refine")
    limit = max_steps if stop_after is None else min(max_steps, int(stop_after))
    while int(carry.i) < limit and not bool(_stopped(carry, gtol, patience)):
        target = jnp.asarray(min(int(carry.i) + chunk, limit), jnp.int32)
        carry = _refine_loop(*loop, carry=carry, limit=target)
        if checkpoint is not None:
            save_checkpoint(checkpoint, carry, run=run)
        if report is not None:
            report(int(carry.i), float(carry.best_f))
    return _refine_result(carry, x0, gtol, patience)


refine_resumable = refine
"""`refine` with a checkpoint, progress or `stop_after`: the same function, the name kept."""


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
    checkpoint: str | os.PathLike | None = None,
    progress: bool | Callable[[int, float], None] = False,
    chunk: int = 50,
) -> tuple[Float[Array, " n_dims"], RefineResult]:
    r"""Refine the LQR weights of `task` from the particle `p0` (e.g. the PSO's best).

    Optimises $\log_{10}$ of the weights: for the `"paper"` parametrisation
    $x = \log_{10}(q, r_w)$, for `"log_diag"` the particle already is. `cost="exact"`
    differentiates `task.fitness` (CARE implicit gradient + the exact Stein-sum cost);
    `cost="diffrax"` the diffrax closed loop (`task.cost_closed_loop`), slower, the
    general path. Unbounded: refinement may leave the PSO box. With a `checkpoint` path
    or `progress`, the run goes through `refine_resumable` (chunks of `chunk` steps,
    resumed from the checkpoint if it exists), with the same result.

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
        fn, x0, optimizer=optimizer, max_steps=max_steps, tol=tol, gtol=gtol, patience=patience,
        chunk=chunk, checkpoint=checkpoint, progress=progress,
    )  # fmt: skip
    p = 10.0**res.x if task.parametrisation == "paper" else res.x
    return p, res
