r"""Particle-swarm drivers: whole runs under `jax.jit`, continued runs, checkpointed runs.

All three run the step of `seajax._tune.swarm` (pyswarms' `GlobalBestPSO`, paper Sec. 5.2,
Eqs. 29-30) with one `PSOOptions`, given as `options=` or as keywords:

- `pso(fitness, lower, upper, key=...)`: the whole run in one compiled `lax.scan`
  (`lax.while_loop` when a tolerance stops it early);
- `pso_run(fitness, state, n_steps)`: continue a swarm, the building block of the others;
- `pso_resumable(...)`: `pso` in compiled chunks, with progress and checkpoint/resume.

Running the chunks gives the same numbers, bit for bit, as one `pso` call.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from .checkpoint import (
    corrupt_checkpoint,
    key_record,
    load_checkpoint,
    progress_reporter,
    save_checkpoint,
)
from .checks import check_callable, check_count
from .options import PSOOptions, resolve_options
from .swarm import PSOState, check_state, evaluate_swarm, pso_init, tell

__all__ = ["PSOResult", "pso", "pso_run", "pso_resumable"]


class PSOResult(eqx.Module):
    """Result of `pso` (and of `pso_resumable`; `pso_sweep` adds a leading seed axis).

    **Fields:**

    - `best_position`: `(n_dims,)`, the best point found; `best_fitness`: its fitness.
    - `history`: `(n_iters,)`, the best fitness after each iteration (pyswarms'
      `cost_history`); after an early stop the remaining entries repeat the final best.
    - `n_evaluations`: fitness evaluations made (`n_iterations * n_particles`);
      `n_failed`: those whose fitness was not finite (scored `+inf`: for the LQR task, a
      design without a stabilising solution, or one its solver did not solve).
    - `n_iterations`: iterations run (less than `n_iters` after an early stop).
    - `stopped_early`: `True` if the tolerance stopped the run.
    - `ok`: `True` if some evaluation gave a finite fitness. `False` when every
      evaluation was non-finite (NaN or inf: counted as `+inf`): then `best_fitness` is
      `+inf` and `best_position` is only the first particle's starting point, no result.
    - `state`: the final `PSOState` (continue it with `pso_run`).
    """

    best_position: Float[Array, " n_dims"]
    best_fitness: Float[Array, ""]
    history: Float[Array, " n_iters"]
    n_evaluations: Int[Array, ""]
    n_failed: Int[Array, ""]
    n_iterations: Int[Array, ""]
    stopped_early: Bool[Array, ""]
    ok: Bool[Array, ""]
    state: PSOState


def _step_fn(fitness, args, options: PSOOptions):
    def step(state):
        f = evaluate_swarm(
            fitness,
            state.position,
            args,
            vectorized=options.vectorized,
            batch_size=options.batch_size,
        )
        return tell(state, f, options)

    return step


@eqx.filter_jit
def _run_scan(fitness, state, args, n_steps, options):
    step = _step_fn(fitness, args, options)

    def body(s, _):
        s = step(s)
        return s, s.best_fitness

    return jax.lax.scan(body, state, None, length=n_steps)


@eqx.filter_jit
def _run_while(fitness, state, args, n_steps, options):
    step = _step_fn(fitness, args, options)
    hist0 = jnp.full((n_steps,), jnp.nan, state.best_fitness.dtype)
    i0 = jnp.zeros((), jnp.int32)

    def cond(carry):
        s, i, _ = carry
        return (i < n_steps) & (s.stall < options.patience)

    def body(carry):
        s, i, h = carry
        s = step(s)
        return s, i + 1, h.at[i].set(s.best_fitness)

    s, n_done, h = jax.lax.while_loop(cond, body, (state, i0, hist0))
    h = jnp.where(jnp.arange(n_steps) < n_done, h, s.best_fitness)
    return s, h, n_done


def _run(fitness, state: PSOState, n_steps: int, options: PSOOptions, args):
    """`n_steps` steps in one compiled loop: `(state, history, n_done)`."""
    if n_steps == 0:
        return state, jnp.zeros((0,), state.best_fitness.dtype), jnp.zeros((), jnp.int32)
    if options.tol is None:
        s, h = _run_scan(fitness, state, args, int(n_steps), options)
        return s, h, jnp.asarray(n_steps, jnp.int32)
    return _run_while(fitness, state, args, int(n_steps), options)


def _result(state: PSOState, history, options: PSOOptions) -> PSOResult:
    stalled = state.stall >= options.patience
    stopped = (options.tol is not None) & (state.iteration < options.n_iters) & stalled
    return PSOResult(
        best_position=state.best_position,
        best_fitness=state.best_fitness,
        history=history,
        n_evaluations=state.n_evaluations,
        n_failed=state.n_failed,
        n_iterations=state.iteration,
        stopped_early=stopped,
        ok=jnp.isfinite(state.best_fitness),
        state=state,
    )


def pso_run(
    fitness: Callable,
    state: PSOState,
    n_steps: int,
    *,
    options: PSOOptions | None = None,
    args: Any = None,
    **option_keywords: Any,
) -> tuple[PSOState, Float[Array, " n_steps"], Int[Array, ""]]:
    """Continue a swarm for `n_steps` iterations in one compiled loop.

    The building block of `pso` and of checkpointed runs: running `a` then `b` steps
    gives the same state, bit for bit, as running `a + b` steps at once. With `tol` set,
    the loop stops once `state.stall` reaches `patience`.

    **Arguments:** `fitness` and `args` as in `pso`; `state` (from `pso_init`); `n_steps`;
    `options` (a `PSOOptions`) or its fields as keywords. `n_particles` defaults to the
    state's and must equal it; `n_steps`, not `n_iters`, says how far to go; the swarm's
    start (`init_position`) is `pso_init`'s.

    **Returns:** `(state, history, n_done)`: the new state, the best fitness after each
    step (`(n_steps,)`, padded with the final best after a stop) and the steps done.
    """
    check_state(state)
    n_particles = state.position.shape[0]
    options = resolve_options(options, option_keywords, where="pso_run", n_particles=n_particles)
    check_count("n_steps", n_steps, 0)
    check_callable("fitness", fitness)
    return _run(fitness, state, n_steps, options, args)


def pso(
    fitness: Callable,
    lower: Float[Array, " n_dims"],
    upper: Float[Array, " n_dims"],
    *,
    key: PRNGKeyArray,
    options: PSOOptions | None = None,
    args: Any = None,
    **option_keywords: Any,
) -> PSOResult:
    r"""Minimise `fitness` over the box `[lower, upper]` with a global-best particle swarm.

    The whole run is one compiled `lax.scan` (a `lax.while_loop` when `tol` is given),
    the fitness vmapped over the swarm, so `n_particles x n_iters` evaluations cost one
    dispatch. The same `key` gives the same result bit for bit. Defaults are pyswarms'
    `GlobalBestPSO` with `options={"w": 0.7, "c1": 1.5, "c2": 1.5}`, and the paper's
    Table 5 (10 particles, 1000 iterations; `w` is the paper's `h`).

    **Arguments:**

    - `fitness`: `x -> scalar` for one point `x` of shape `(n_dims,)` (or
      `fitness(x, args)`); with `vectorized=True`, `(n_particles, n_dims) ->
      (n_particles,)`. Non-finite values count as `+inf`. Pass data through `args`
      rather than a fresh closure per call, so the compiled run is reused.
    - `lower`, `upper`: the box, `(n_dims,)`.
    - `key`: a JAX PRNG key.
    - `options`: a `PSOOptions` (`n_particles`, `n_iters`, `w`, `c1`, `c2`,
      `w_schedule`, `bounds`, `velocity_clamp`, `tol`, `patience`, `init_position`,
      `vectorized`, `batch_size`: see there), or its fields as keywords
      (`pso(f, lo, hi, key=k, n_iters=100, w=0.8)`); keywords beside `options` replace
      its fields.

    **Returns:** a `PSOResult` (`best_position`, `best_fitness`, `history`,
    `n_evaluations`, `n_iterations`, `stopped_early`, `ok`, `state`). `ok` is `False`
    when no evaluation gave a finite fitness (then `best_fitness` is `+inf` and
    `best_position` is not a result).

    **Raises:** `ValueError` naming the argument for bad counts (`n_particles`,
    `n_iters`, `patience`, `batch_size`: ints, bools refused), non-finite or negative
    `w`, `c1`, `c2`, `tol`, a bad box, `velocity_clamp`, `key` or `init_position`;
    `TypeError` for a non-callable or complex-valued `fitness` (checked from the
    output's dtype when traced) or an unknown option. Under `jax.jit`, traced bounds,
    coefficients, `tol`, `velocity_clamp`, `init_position` and `w_schedule`'s values are
    checked at run time (`eqx.error_if`, a `RuntimeError` naming the argument).
    """
    options = resolve_options(options, option_keywords, where="pso")
    check_callable("fitness", fitness)
    state = pso_init(lower, upper, key=key, options=options)
    state, history, _ = _run(fitness, state, options.n_iters, options, args)
    return _result(state, history, options)


def _run_record(key, state: PSOState, options: PSOOptions) -> dict:
    """What defines a `pso_resumable` run: the key, the box, and the options' record."""
    return {
        "kind": "pso_resumable",
        "format": 2,
        "key": key_record(key),
        "n_dims": int(state.lower.shape[0]),
        "dtype": str(state.lower.dtype),
        "lower": state.lower,
        "upper": state.upper,
        **options.run_record(),
    }


def _check_resumed_state(path: str, state, fresh, n_iters: int) -> None:
    """A loaded swarm consistent with its run record (else the file was altered)."""
    it, nev = int(state.iteration), int(state.n_evaluations)
    n_particles = fresh.position.shape[0]
    problems = []
    if not 0 <= it <= n_iters:
        problems.append(f"iteration {it} outside [0, n_iters={n_iters}]")
    if nev != it * n_particles:
        problems.append(f"n_evaluations {nev} != iteration {it} x {n_particles} particles")
    if not (np.array_equal(state.lower, fresh.lower) and np.array_equal(state.upper, fresh.upper)):
        problems.append("its stored box differs from its run record")
    if problems:
        raise corrupt_checkpoint(path, "inconsistent swarm state: " + "; ".join(problems))


def pso_resumable(
    fitness: Callable,
    lower: Float[Array, " n_dims"],
    upper: Float[Array, " n_dims"],
    *,
    key: PRNGKeyArray,
    chunk: int = 100,
    checkpoint: str | os.PathLike | None = None,
    progress: bool | Callable[[int, float], None] = False,
    stop_after: int | None = None,
    options: PSOOptions | None = None,
    args: Any = None,
    **option_keywords: Any,
) -> PSOResult:
    """`pso` in chunks of `chunk` iterations, with progress and checkpoint/resume.

    If `checkpoint` names an existing file (from an earlier, interrupted call with the same
    arguments), the run resumes from it; after every chunk the state and the history so
    far are saved there. The result equals `pso(...)` with the same `key`, `options` and
    `args` bit for bit, an early stop (`tol`, `patience`) included.

    The checkpoint records what defines the run: the key's data, the box (`lower`,
    `upper`, their dimension and dtype) and `PSOOptions.run_record()` (every option but
    `batch_size`; a `w_schedule` by its values). Resuming with any of them changed raises
    `ValueError` naming the file and each mismatching field with its old and new value
    (so a checkpoint of another run is never resumed by mistake). `chunk`, `batch_size`,
    `progress` and `stop_after` may change between sessions: they do not change the
    numbers. The `fitness` function and `args` are **not** recorded (a function cannot
    be hashed reliably: closures, jitted wrappers and bound methods of equal behaviour
    differ by identity): resuming with another fitness is not detected.

    **Arguments:** as `pso`, plus `chunk` (iterations per compiled chunk), `checkpoint`
    (a path or `None`), `progress` (`True` for a `ProgressBar` on stderr, or a callable
    `(iterations_done, best_fitness) -> None`), `stop_after` (a positive int: stop,
    checkpointed, after this many iterations in total: simulates an interruption, or
    splits a run over sessions).

    **Returns:** a `PSOResult`; after `stop_after` it holds the partial run
    (`n_iterations < n_iters`, history NaN past it).

    **Raises:** as `pso` for bad arguments; `ValueError` if the checkpoint belongs to
    another run (or records none); `CheckpointError` if it is corrupt or truncated.
    """
    options = resolve_options(options, option_keywords, where="pso_resumable")
    check_count("chunk", chunk)
    check_count("stop_after", stop_after, allow_none=True)
    check_callable("fitness", fitness)
    n_iters = options.n_iters
    state = pso_init(lower, upper, key=key, options=options)
    history = jnp.full((n_iters,), jnp.nan, state.best_fitness.dtype)
    run = None
    if checkpoint is not None:
        run = _run_record(key, state, options)
        if os.path.exists(checkpoint):
            fresh = state
            state, history = load_checkpoint(checkpoint, (state, history), run=run)
            _check_resumed_state(os.fspath(checkpoint), state, fresh, n_iters)
    report = progress_reporter(progress, n_iters, label="pso")
    limit = n_iters if stop_after is None else min(n_iters, int(stop_after))
    done = int(state.iteration)
    stalled = options.tol is not None and int(state.stall) >= options.patience
    while done < limit and not stalled:
        state, h, n_done = _run(fitness, state, min(chunk, limit - done), options, args)
        history = jax.lax.dynamic_update_slice(history, h, (done,))
        done += int(n_done)
        stalled = options.tol is not None and int(state.stall) >= options.patience
        if checkpoint is not None:
            save_checkpoint(checkpoint, (state, history), run=run)
        if report is not None:
            report(done, float(state.best_fitness))
    if stalled:  # as `pso`: the history after an early stop repeats the final best
        history = jnp.where(jnp.arange(n_iters) < done, history, state.best_fitness)
    return _result(state, history, options)
