r"""The swarm: its state and one update, pyswarms' `GlobalBestPSO` (paper Sec. 5.2, Eqs. 29-30).

Per iteration the swarm is evaluated, personal and global bests are updated (strict `<`,
star topology), then

$$v_i \leftarrow w\,v_i + c_1 r_1 \odot (p_i - x_i) + c_2 r_2 \odot (g - x_i),\qquad
x_i \leftarrow \mathcal{B}(x_i + v_i)\quad (29, 30)$$

with `r1, r2 ~ U[0, 1)` drawn per particle and dimension and `B` the boundary strategy.
The paper's inertia `h` is `w`; Eq. 29 lacks the `+` between the two attraction terms
(docs/paper_notes.md item 15), read here as a sum. `pso_init` / `pso_ask` / `pso_tell`
drive it from Python; `seajax.pso` runs the same step in one compiled loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .checks import (
    check_bounds,
    check_broadcast,
    check_callable,
    check_count,
    check_flag,
    check_key,
    check_nonnegative,
    describe,
    is_traced,
)
from .options import PSOOptions, resolve_options

__all__ = ["PSOState", "pso_init", "pso_ask", "pso_tell", "evaluate_swarm"]


class PSOState(eqx.Module):
    """The complete state of a particle swarm between two iterations.

    Every field is an array, so a state can be saved (`seajax.save_checkpoint`), vmapped
    over seeds, and resumed bit for bit.

    **Fields:**

    - `position`, `velocity`: `(n_particles, n_dims)`; `position` is what `pso_ask`
      returns for the next evaluation.
    - `pbest_position`, `pbest_fitness`: each particle's best point and fitness so far.
    - `best_position`, `best_fitness`: the swarm's best (global best, star topology).
    - `lower`, `upper`: the box bounds, `(n_dims,)`.
    - `iteration`: iterations (swarm evaluations) told so far; `n_evaluations`:
      fitness evaluations so far (`iteration * n_particles`); `n_failed`: those of them
      whose fitness was not finite (NaN or an infinity, scored `+inf`).
    - `stall`: consecutive iterations whose best improved by less than the tolerance
      `tol` of the options (pyswarms' `ftol` counter).
    - `key`: the PRNG key for the next step.
    """

    position: Float[Array, "particles n_dims"]
    velocity: Float[Array, "particles n_dims"]
    pbest_position: Float[Array, "particles n_dims"]
    pbest_fitness: Float[Array, " particles"]
    best_position: Float[Array, " n_dims"]
    best_fitness: Float[Array, ""]
    lower: Float[Array, " n_dims"]
    upper: Float[Array, " n_dims"]
    iteration: Int[Array, ""]
    n_evaluations: Int[Array, ""]
    n_failed: Int[Array, ""]
    stall: Int[Array, ""]
    key: PRNGKeyArray


def _check_init_position(init_position, lower, upper, n_particles: int):
    n = lower.shape[0]
    position = jnp.asarray(init_position, lower.dtype)
    if position.shape != (n_particles, n):
        raise ValueError(
            f"`init_position` must have shape (n_particles, n_dims) = ({n_particles}, {n}); "
            f"got {position.shape}"
        )
    if is_traced((init_position, lower, upper)):  # checked at run time
        inside = (position >= lower) & (position <= upper)  # False for NaN
        return eqx.error_if(
            position,
            ~jnp.all(inside),
            "`init_position` must lie within [lower, upper] (a traced value)",
        )
    # concrete: checked in NumPy, also while a caller traces (e.g. `pso_sweep`)
    p = np.asarray(init_position, lower.dtype)
    inside = (p >= np.asarray(lower)) & (p <= np.asarray(upper))
    if not inside.all():
        n_out = int(np.sum(~inside.all(axis=1)))
        raise ValueError(
            f"`init_position` must lie within [lower, upper]; got {n_out} of "
            f"{n_particles} points outside (or NaN)"
        )
    return position


def pso_init(
    lower: Float[Array, " n_dims"],
    upper: Float[Array, " n_dims"],
    *,
    key: PRNGKeyArray,
    options: PSOOptions | None = None,
    **option_keywords: Any,
) -> PSOState:
    """A fresh swarm, as pyswarms' `GlobalBestPSO` creates it.

    Positions are uniform in the box `[lower, upper)` (or `init_position`, which must lie
    in the box), velocities uniform in `[0, 1)`, or in `[v_min, v_max)` when
    `velocity_clamp=(v_min, v_max)` is given; all bests start at `+inf`.

    **Arguments:** `lower`, `upper` (`(n_dims,)`, `lower < upper`); `key` (a JAX PRNG
    key); `options` (a `PSOOptions`) or its fields as keywords: this uses `n_particles`,
    `velocity_clamp` and `init_position` (`(n_particles, n_dims)`).

    **Returns:** a `PSOState` at iteration 0.
    """
    options = resolve_options(options, option_keywords, where="pso_init")
    check_key(key)
    lower, upper = check_bounds(lower, upper)
    n_particles, n = options.n_particles, lower.shape[0]
    key, k_pos, k_vel = jr.split(key, 3)
    if options.init_position is None:
        position = jr.uniform(k_pos, (n_particles, n), lower.dtype, lower, upper)
    else:
        position = _check_init_position(options.init_position, lower, upper, n_particles)
    vmin, vmax = (0.0, 1.0) if options.velocity_clamp is None else options.velocity_clamp
    velocity = jr.uniform(k_vel, (n_particles, n), lower.dtype, vmin, vmax)
    int_t = jnp.int32
    return PSOState(
        position=position,
        velocity=velocity,
        pbest_position=position,
        pbest_fitness=jnp.full((n_particles,), jnp.inf, lower.dtype),
        best_position=position[0],
        best_fitness=jnp.asarray(jnp.inf, lower.dtype),
        lower=lower,
        upper=upper,
        iteration=jnp.zeros((), int_t),
        n_evaluations=jnp.zeros((), int_t),
        n_failed=jnp.zeros((), int_t),
        stall=jnp.zeros((), int_t),
        key=key,
    )


def pso_ask(state: PSOState) -> Float[Array, "particles n_dims"]:
    """The positions to evaluate next, `(n_particles, n_dims)`."""
    return state.position


def _apply_bounds(x, lower, upper, strategy, key):
    s = upper - lower
    below, above = x < lower, x > upper
    if strategy == "periodic":  # pyswarms' BoundaryHandler.periodic
        lo = upper - jnp.mod(lower - x, s)
        hi = lower + jnp.mod(x - upper, s)
        return jnp.where(below, lo, jnp.where(above, hi, x))
    if strategy == "reflect":  # repeated mirroring at the walls, in closed form
        y = jnp.mod(x - lower, 2 * s)
        y = jnp.where(y > s, 2 * s - y, y)
        return jnp.where(below | above, lower + y, x)
    if strategy == "clip":  # pyswarms' "nearest"
        return jnp.clip(x, lower, upper)
    # "random": a particle with any coordinate outside is re-drawn uniformly in the box
    out = jnp.any(below | above, axis=-1, keepdims=True)
    fresh = jr.uniform(key, x.shape, x.dtype, lower, upper)
    return jnp.where(out, fresh, x)


def check_real_fitness(out) -> None:
    """The fitness must be real: a complex one is refused, not truncated to its real part."""
    dt = np.dtype(out.dtype)
    if dt.kind == "c":
        raise TypeError(
            f"`fitness` must return real values; it returned {dt} (complex). Return the "
            "real part or the modulus explicitly if that is what is meant"
        )
    if dt.kind not in "fiub":
        raise TypeError(f"`fitness` must return real numbers; it returned dtype {dt}")


def tell(state: PSOState, fitness, options: PSOOptions) -> PSOState:
    """`pso_tell` with resolved options (the step of every compiled loop)."""
    f = jnp.asarray(fitness)
    check_real_fitness(f)
    f = jnp.asarray(f, state.pbest_fitness.dtype)
    if f.shape != state.pbest_fitness.shape:
        raise ValueError(
            f"`fitness` must have shape (n_particles,) = {state.pbest_fitness.shape}; got {f.shape}"
        )
    shape = state.position.shape
    w, c1, c2, tol = options.w, options.c1, options.c2, options.tol
    for name, value in (("w", w), ("c1", c1), ("c2", c2)):
        check_broadcast(f"`{name}`", value, shape)
    finite = jnp.isfinite(f)
    f = jnp.where(finite, f, jnp.inf)  # NaN and -inf too: never a best
    better = f < state.pbest_fitness
    pbest_fitness = jnp.where(better, f, state.pbest_fitness)
    pbest_position = jnp.where(better[:, None], state.position, state.pbest_position)
    i_best = jnp.argmin(pbest_fitness)
    improved = pbest_fitness[i_best] < state.best_fitness
    best_fitness = jnp.where(improved, pbest_fitness[i_best], state.best_fitness)
    best_position = jnp.where(improved, pbest_position[i_best], state.best_position)
    if tol is None:
        flat = ~improved
    else:
        flat = jnp.abs(best_fitness - state.best_fitness) < tol * (1 + jnp.abs(state.best_fitness))
    stall = jnp.where(flat, state.stall + 1, 0).astype(state.stall.dtype)

    key, k1, k2, k3 = jr.split(state.key, 4)
    x = state.position
    r1 = jr.uniform(k1, x.shape, x.dtype)
    r2 = jr.uniform(k2, x.shape, x.dtype)
    if options.w_schedule is None:
        w_now = w
    else:
        what = "`w_schedule` (its inertia at this iteration)"
        w_now = check_nonnegative("w_schedule", options.w_schedule(state.iteration), what=what)
        check_broadcast(what, w_now, shape)
    v = w_now * state.velocity + c1 * r1 * (pbest_position - x) + c2 * r2 * (best_position - x)
    if options.velocity_clamp is not None:
        v = jnp.clip(v, options.velocity_clamp[0], options.velocity_clamp[1])
    x_new = _apply_bounds(x + v, state.lower, state.upper, options.bounds, k3)
    return PSOState(
        position=x_new,
        velocity=v,
        pbest_position=pbest_position,
        pbest_fitness=pbest_fitness,
        best_position=best_position,
        best_fitness=best_fitness,
        lower=state.lower,
        upper=state.upper,
        iteration=state.iteration + 1,
        n_evaluations=state.n_evaluations + f.shape[0],
        n_failed=state.n_failed + jnp.sum(~finite).astype(state.n_failed.dtype),
        stall=stall,
        key=key,
    )


def check_state(state) -> None:
    if not isinstance(state, PSOState):
        raise TypeError(f"`state` must be a PSOState (from `pso_init`); got {describe(state)}")


def pso_tell(
    state: PSOState,
    fitness: Float[Array, " particles"],
    *,
    options: PSOOptions | None = None,
    **option_keywords: Any,
) -> PSOState:
    r"""Take the fitness of `pso_ask(state)`, update the bests and move the swarm.

    Non-finite fitness counts as `+inf` (a failed design never becomes a best). Bests
    are replaced only on a strict improvement, as in pyswarms. Then Eqs. 29-30 move the
    swarm; `velocity_clamp=(v_min, v_max)` clips the new velocity; `bounds` maps the new
    positions back into the box:

    - `"periodic"` (pyswarms' default): $x < l \to u - ((l - x) \bmod s)$,
      $x > u \to l + ((x - u) \bmod s)$, $s = u - l$;
    - `"reflect"`: mirrored at the walls until inside (closed form);
    - `"clip"`: projected on the box (pyswarms' `"nearest"`);
    - `"random"`: a particle with any coordinate out is re-drawn uniformly in the box.

    Velocities are not modified by the boundary (pyswarms' `"unmodified"`).

    **Arguments:** `options` (a `PSOOptions`) or its fields as keywords; this uses `w`,
    `c1`, `c2` (inertia, cognitive, social), `w_schedule` (`iteration -> w`, overriding
    `w`), `bounds`, `velocity_clamp` and `tol`: the relative tolerance of the `stall`
    counter, $|\Delta f^*| < tol\,(1 + |f^*|)$ (pyswarms' `ftol`); `None` counts only
    iterations with no improvement at all. `n_particles` defaults to the state's.

    **Returns:** the next `PSOState`.

    **Raises:** `ValueError` naming `w`, `c1`, `c2` or `tol` unless finite and `>= 0`
    (traced values: at run time, `eqx.error_if`, as for `w_schedule`'s values);
    `TypeError` for a complex `fitness` (never truncated to its real part).
    """
    check_state(state)
    n_particles = state.position.shape[0]
    options = resolve_options(options, option_keywords, where="pso_tell", n_particles=n_particles)
    return tell(state, fitness, options)


def pad_rows(x: Array, multiple: int) -> Array:
    """`x` with its last row repeated until its length is a multiple of `multiple`."""
    pad = (-x.shape[0]) % multiple
    return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0) if pad else x


def evaluate_swarm(
    fitness: Callable,
    positions: Float[Array, "particles n_dims"],
    args: Any = None,
    *,
    vectorized: bool = False,
    batch_size: int | None = None,
) -> Float[Array, " particles"]:
    """Evaluate `fitness` on every row of `positions`.

    `fitness(x)` (or `fitness(x, args)` when `args` is not `None`) maps one point
    `(n_dims,)` to a scalar and is vmapped; with `vectorized=True` it maps the whole
    swarm `(n_particles, n_dims)` to `(n_particles,)` at once (pyswarms' convention, and
    the fast path for hand-batched fitness functions). `batch_size` evaluates in chunks
    of that many particles (`lax.map`), bounding memory for very large swarms.
    """
    check_callable("fitness", fitness)
    check_flag("vectorized", vectorized)
    check_count("batch_size", batch_size, allow_none=True)
    call = (lambda x: fitness(x)) if args is None else (lambda x: fitness(x, args))
    n = positions.shape[0]
    if batch_size is None or batch_size >= n:
        out = call(positions) if vectorized else jax.vmap(call)(positions)
    else:
        xp = pad_rows(positions, batch_size).reshape(-1, batch_size, positions.shape[1])
        inner = call if vectorized else jax.vmap(call)
        out = jax.lax.map(inner, xp).reshape(-1)[:n]
    out = jnp.asarray(out)
    check_real_fitness(out)
    if out.shape != (n,):
        raise ValueError(
            f"`fitness` must return one scalar per particle, shape ({n},); got {out.shape}"
        )
    return out
