r"""Particle swarm optimisation, whole run under `jax.jit` (paper Sec. 5.2, Eqs. 29-30).

The update is pyswarms' `GlobalBestPSO` (star topology) by default, so results are
comparable with it: per iteration the swarm is evaluated, personal and global bests are
updated (strict `<`), then

$$v_i \leftarrow w\,v_i + c_1 r_1 \odot (p_i - x_i) + c_2 r_2 \odot (g - x_i),\qquad
x_i \leftarrow \mathcal{B}(x_i + v_i)\quad (29, 30)$$

with `r1, r2 ~ U[0, 1)` drawn per particle and dimension and `B` the boundary strategy.
The paper's inertia `h` is `w`; Eq. 29 lacks the `+` between the two attraction terms
(paper_notes.md item 15), read here as a sum. Two interfaces share one step:

- `pso(fitness, lower, upper, key=...)`: the whole run in one compiled `lax.scan`
  (`lax.while_loop` when a tolerance stops it early);
- `pso_init` / `pso_ask` / `pso_tell`: the same step, driven from Python.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

__all__ = [
    "PSOState",
    "PSOResult",
    "pso",
    "pso_init",
    "pso_ask",
    "pso_tell",
    "pso_run",
    "evaluate_swarm",
    "BOUNDARY_STRATEGIES",
]

BOUNDARY_STRATEGIES = ("periodic", "reflect", "clip", "random")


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
      fitness evaluations so far (`iteration * n_particles`).
    - `stall`: consecutive iterations whose best improved by less than the tolerance
      given to `pso_tell` (pyswarms' `ftol` counter).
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
    stall: Int[Array, ""]
    key: PRNGKeyArray


class PSOResult(eqx.Module):
    """Result of `pso`.

    **Fields:**

    - `best_position`: `(n_dims,)`, the best point found; `best_fitness`: its fitness.
    - `history`: `(n_iters,)`, the best fitness after each iteration (pyswarms'
      `cost_history`); after an early stop the remaining entries repeat the final best.
    - `n_evaluations`: fitness evaluations made (`n_iterations * n_particles`).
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
    n_iterations: Int[Array, ""]
    stopped_early: Bool[Array, ""]
    ok: Bool[Array, ""]
    state: PSOState


def _is_traced(x) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def _describe(x) -> str:
    """A short description of a received value for error messages."""
    if isinstance(x, jax.Array | np.ndarray) and getattr(x, "ndim", 0) > 0:
        return f"a {x.dtype} array of shape {tuple(x.shape)}"
    r = repr(x)
    return r if len(r) <= 120 else r[:117] + "..."


def _check_count(name: str, value, minimum: int = 1, *, allow_none: bool = False) -> None:
    """`value` must be a Python/NumPy int (not a bool) `>= minimum` (or `None` if allowed)."""
    if value is None and allow_none:
        return
    if (
        isinstance(value, bool | np.bool_)
        or not isinstance(value, int | np.integer)
        or value < minimum
    ):
        kind = {0: "a non-negative int", 1: "a positive int"}.get(minimum, f"an int >= {minimum}")
        none = " or None" if allow_none else ""
        plain = type(value) is int or isinstance(value, np.integer)
        typ = "" if plain else f" ({type(value).__name__})"
        raise ValueError(f"`{name}` must be {kind}{none}; got {_describe(value)}{typ}")


def _check_flag(name: str, value) -> None:
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"`{name}` must be True or False; got {_describe(value)}")


def _check_coef(name: str, value, shape=None, *, what: str | None = None):
    """A coefficient (`w`, `c1`, `c2`, a tolerance): real, finite, `>= 0`.

    Concrete values raise `ValueError` here; traced values are checked at run time with
    `eqx.error_if` (the returned value carries the check and must be used).
    """
    what = f"`{name}`" if what is None else what
    dtype = getattr(value, "dtype", None)
    if dtype is None:
        try:
            dtype = np.asarray(value).dtype
        except Exception:  # noqa: BLE001 - not array-like at all
            dtype = np.dtype(object)
    if np.dtype(dtype).kind not in "fiu":
        raise ValueError(f"{what} must be a real number >= 0; got {_describe(value)}")
    if shape is not None:
        try:
            ok_shape = np.broadcast_shapes(np.shape(value), shape) == tuple(shape)
        except ValueError:
            ok_shape = False
        if not ok_shape:
            raise ValueError(
                f"{what} must be a scalar or broadcast to {tuple(shape)}; got shape "
                f"{np.shape(value)}"
            )
    if _is_traced(value):
        v = jnp.asarray(value)
        bad = ~jnp.all(jnp.isfinite(v) & (v >= 0))
        return eqx.error_if(v, bad, f"{what} must be finite and >= 0 (a traced value)")
    a = np.asarray(value)
    if not np.all(np.isfinite(a) & (a >= 0)):
        raise ValueError(f"{what} must be finite and >= 0; got {_describe(value)}")
    return value


def _check_tol(tol):
    """`tol`: `None` or a finite real `>= 0` (traced: checked at run time)."""
    if tol is None:
        return None
    if isinstance(tol, bool | np.bool_) or np.shape(tol) != ():
        raise ValueError(f"`tol` must be a non-negative float or None; got {_describe(tol)}")
    if _is_traced(tol):
        return _check_coef("tol", tol)
    if not isinstance(tol, float | int | np.floating | np.integer) or not (
        np.isfinite(tol) and tol >= 0
    ):
        raise ValueError(f"`tol` must be a non-negative float or None; got {_describe(tol)}")
    return tol


def _check_key(key) -> None:
    """One JAX PRNG key: a typed key of shape `()` or a raw `uint32` key `(k,)`."""
    if isinstance(key, jax.Array | np.ndarray):
        if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
            if key.shape == ():
                return
        elif key.dtype == np.uint32 and key.ndim == 1:
            return
    raise ValueError(
        "`key` must be one JAX PRNG key (`jax.random.key(seed)` or "
        f"`jax.random.PRNGKey(seed)`); got {_describe(key)}"
    )


def _check_callable(name: str, f, *, allow_none: bool = False) -> None:
    if (f is None and allow_none) or callable(f):
        return
    raise TypeError(f"`{name}` must be a callable; got {_describe(f)}")


def _check_bounds(lower, upper):
    for name, b in (("lower", lower), ("upper", upper)):
        dt = getattr(b, "dtype", None)
        dt = np.asarray(b).dtype if dt is None and not _is_traced(b) else dt
        if dt is not None and np.dtype(dt).kind not in "fiub":
            raise ValueError(f"`{name}` must be a real array; got {_describe(b)}")
    lower = jnp.asarray(lower, dtype=jnp.result_type(float))
    upper = jnp.asarray(upper, dtype=jnp.result_type(float))
    if lower.ndim != 1 or lower.shape[0] < 1:
        raise ValueError(f"`lower` must be a 1-D array (n_dims,); got shape {lower.shape}")
    if upper.shape != lower.shape:
        raise ValueError(f"`upper` must have the shape of `lower` {lower.shape}; got {upper.shape}")
    if _is_traced((lower, upper)):  # checked at run time: the check survives `jax.jit`
        ok = jnp.all(jnp.isfinite(lower)) & jnp.all(jnp.isfinite(upper)) & jnp.all(lower < upper)
        lower = eqx.error_if(
            lower, ~ok, "`lower` must be finite and strictly below `upper` (traced bounds)"
        )
        return lower, upper
    lo, hi = np.asarray(lower), np.asarray(upper)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError(
            f"`lower` must be finite and strictly below `upper`; got lower={lo}, upper={hi}"
        )
    return lower, upper


def _check_clamp(velocity_clamp):
    """`None` or `(v_min, v_max)`, real, finite, `v_min < v_max`; traced: at run time."""
    if velocity_clamp is None:
        return None
    if not isinstance(velocity_clamp, tuple | list) or len(velocity_clamp) != 2:
        raise ValueError(
            f"`velocity_clamp` must be a pair (v_min, v_max) or None; got "
            f"{_describe(velocity_clamp)}"
        )
    vmin, vmax = velocity_clamp
    for v in (vmin, vmax):
        dt = getattr(v, "dtype", None)
        dt = np.asarray(v).dtype if dt is None else dt
        if np.dtype(dt).kind not in "fiu":
            raise ValueError(
                f"`velocity_clamp` must hold two real numbers; got {_describe(velocity_clamp)}"
            )
    if _is_traced((vmin, vmax)):
        vmin, vmax = jnp.asarray(vmin), jnp.asarray(vmax)
        ok = jnp.all(jnp.isfinite(vmin) & jnp.isfinite(vmax) & (vmin < vmax))
        vmin = eqx.error_if(
            vmin, ~ok, "`velocity_clamp` must be finite with v_min < v_max (a traced value)"
        )
        return vmin, vmax
    a, b = np.asarray(vmin), np.asarray(vmax)
    if not np.all(np.isfinite(a) & np.isfinite(b)):
        raise ValueError(f"`velocity_clamp` must be finite; got {velocity_clamp!r}")
    if not np.all(a < b):
        raise ValueError(f"`velocity_clamp` must have v_min < v_max; got {velocity_clamp!r}")
    return velocity_clamp


def _check_options(n_particles, bounds, velocity_clamp, patience):
    _check_count("n_particles", n_particles)
    if not isinstance(bounds, str) or bounds not in BOUNDARY_STRATEGIES:
        raise ValueError(f"`bounds` must be one of {BOUNDARY_STRATEGIES}; got {bounds!r}")
    _check_clamp(velocity_clamp)
    _check_count("patience", patience)


def _check_run_options(
    fitness, *, w, c1, c2, w_schedule, tol, vectorized, batch_size, shape=None
) -> None:
    """The eager checks shared by `pso`, `pso_run`, `pso_resumable` and `pso_sweep`.

    Traced coefficients are left to `pso_tell` (run-time checks, `eqx.error_if`).
    """
    _check_callable("fitness", fitness)
    for name, v in (("w", w), ("c1", c1), ("c2", c2)):
        if not _is_traced(v):
            _check_coef(name, v, shape)
    _check_callable("w_schedule", w_schedule, allow_none=True)
    _check_tol(tol)
    _check_flag("vectorized", vectorized)
    _check_count("batch_size", batch_size, allow_none=True)


def pso_init(
    lower: Float[Array, " n_dims"],
    upper: Float[Array, " n_dims"],
    *,
    key: PRNGKeyArray,
    n_particles: int = 10,
    velocity_clamp: tuple[Any, Any] | None = None,
    init_position: Float[Array, "particles n_dims"] | None = None,
) -> PSOState:
    """A fresh swarm, as pyswarms' `GlobalBestPSO` creates it.

    Positions are uniform in the box `[lower, upper)` (or `init_position`, which must lie
    in the box), velocities uniform in `[0, 1)`, or in `[v_min, v_max)` when
    `velocity_clamp=(v_min, v_max)` is given; all bests start at `+inf`.

    **Arguments:** `lower`, `upper` (`(n_dims,)`, `lower < upper`); `key` (a JAX PRNG
    key); `n_particles`; `velocity_clamp`; `init_position` (`(n_particles, n_dims)`).

    **Returns:** a `PSOState` at iteration 0.
    """
    _check_key(key)
    _check_count("n_particles", n_particles)
    lower, upper = _check_bounds(lower, upper)
    velocity_clamp = _check_clamp(velocity_clamp)
    n = lower.shape[0]
    key, k_pos, k_vel = jr.split(key, 3)
    if init_position is None:
        position = jr.uniform(k_pos, (n_particles, n), lower.dtype, lower, upper)
    else:
        position = jnp.asarray(init_position, lower.dtype)
        if position.shape != (n_particles, n):
            raise ValueError(
                f"`init_position` must have shape (n_particles, n_dims) = ({n_particles}, {n}); "
                f"got {position.shape}"
            )
        inside = (position >= lower) & (position <= upper)  # False for NaN
        if _is_traced((position, lower, upper)):  # checked at run time
            position = eqx.error_if(
                position,
                ~jnp.all(inside),
                "`init_position` must lie within [lower, upper] (a traced value)",
            )
        elif not bool(jnp.all(inside)):
            n_out = int(jnp.sum(~jnp.all(inside, axis=1)))
            raise ValueError(
                f"`init_position` must lie within [lower, upper]; got {n_out} of "
                f"{n_particles} points outside (or NaN)"
            )
    vmin, vmax = (0.0, 1.0) if velocity_clamp is None else velocity_clamp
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


def pso_tell(
    state: PSOState,
    fitness: Float[Array, " particles"],
    *,
    w: Any = 0.7,
    c1: Any = 1.5,
    c2: Any = 1.5,
    bounds: str = "periodic",
    velocity_clamp: tuple[Any, Any] | None = None,
    w_schedule: Callable[[Array], Any] | None = None,
    tol: float | None = None,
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

    **Arguments:** `w`, `c1`, `c2` (inertia, cognitive, social); `w_schedule`: a
    callable `iteration -> w` (an optax schedule works) overriding `w`; `tol`: the
    relative tolerance of the `stall` counter, $|\Delta f^*| < tol\,(1 + |f^*|)$ (pyswarms'
    `ftol`); `None` counts only iterations with no improvement at all.

    **Returns:** the next `PSOState`.

    **Raises:** `ValueError` naming `w`, `c1`, `c2` or `tol` unless finite and `>= 0`
    (traced values: at run time, `eqx.error_if`, as for `w_schedule`'s values);
    `TypeError` for a complex `fitness` (never truncated to its real part).
    """
    if not isinstance(state, PSOState):
        raise TypeError(f"`state` must be a PSOState (from `pso_init`); got {_describe(state)}")
    if not isinstance(bounds, str) or bounds not in BOUNDARY_STRATEGIES:
        raise ValueError(f"`bounds` must be one of {BOUNDARY_STRATEGIES}; got {bounds!r}")
    f = jnp.asarray(fitness)
    _check_real_fitness(f)
    f = jnp.asarray(f, state.pbest_fitness.dtype)
    if f.shape != state.pbest_fitness.shape:
        raise ValueError(
            f"`fitness` must have shape (n_particles,) = {state.pbest_fitness.shape}; got {f.shape}"
        )
    shape = state.position.shape
    w, c1, c2 = (_check_coef(n, v, shape) for n, v in (("w", w), ("c1", c1), ("c2", c2)))
    tol = _check_tol(tol)
    velocity_clamp = _check_clamp(velocity_clamp)
    _check_callable("w_schedule", w_schedule, allow_none=True)
    f = jnp.where(jnp.isfinite(f), f, jnp.inf)  # NaN and -inf too: never a best
    better = f < state.pbest_fitness
    pbest_fitness = jnp.where(better, f, state.pbest_fitness)
    pbest_position = jnp.where(better[:, None], state.position, state.pbest_position)
    i_best = jnp.argmin(pbest_fitness)
    improved = pbest_fitness[i_best] < state.best_fitness
    best_fitness = jnp.where(improved, pbest_fitness[i_best], state.best_fitness)
    best_position = jnp.where(improved, pbest_position[i_best], state.best_position)
    tol_ = 0.0 if tol is None else tol
    if tol is None:
        flat = ~improved
    else:
        flat = jnp.abs(best_fitness - state.best_fitness) < tol_ * (1 + jnp.abs(state.best_fitness))
    stall = jnp.where(flat, state.stall + 1, 0).astype(state.stall.dtype)

    key, k1, k2, k3 = jr.split(state.key, 4)
    x = state.position
    r1 = jr.uniform(k1, x.shape, x.dtype)
    r2 = jr.uniform(k2, x.shape, x.dtype)
    if w_schedule is None:
        w_now = w
    else:
        w_now = _check_coef(
            "w_schedule", w_schedule(state.iteration), shape,
            what="`w_schedule` (its inertia at this iteration)",
        )  # fmt: skip
    v = w_now * state.velocity + c1 * r1 * (pbest_position - x) + c2 * r2 * (best_position - x)
    if velocity_clamp is not None:
        v = jnp.clip(v, velocity_clamp[0], velocity_clamp[1])
    x_new = _apply_bounds(x + v, state.lower, state.upper, bounds, k3)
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
        stall=stall,
        key=key,
    )


def _check_real_fitness(out) -> None:
    """The fitness must be real: a complex one is refused, not truncated to its real part."""
    dt = np.dtype(out.dtype)
    if dt.kind == "c":
        raise TypeError(
            f"`fitness` must return real values; it returned {dt} (complex). Return the "
            "real part or the modulus explicitly if that is what is meant"
        )
    if dt.kind not in "fiub":
        raise TypeError(f"`fitness` must return real numbers; it returned dtype {dt}")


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
    _check_callable("fitness", fitness)
    _check_flag("vectorized", vectorized)
    _check_count("batch_size", batch_size, allow_none=True)
    call = (lambda x: fitness(x)) if args is None else (lambda x: fitness(x, args))
    n = positions.shape[0]
    if batch_size is None or batch_size >= n:
        out = call(positions) if vectorized else jax.vmap(call)(positions)
    else:
        n_chunks = -(-n // batch_size)
        pad = n_chunks * batch_size - n
        xp = jnp.concatenate([positions, jnp.repeat(positions[-1:], pad, axis=0)], axis=0)
        xp = xp.reshape(n_chunks, batch_size, -1)
        inner = call if vectorized else jax.vmap(call)
        out = jax.lax.map(inner, xp).reshape(-1)[:n]
    out = jnp.asarray(out)
    _check_real_fitness(out)
    if out.shape != (n,):
        raise ValueError(
            f"`fitness` must return one scalar per particle, shape ({n},); got {out.shape}"
        )
    return out


def _step_fn(fitness, args, vectorized, batch_size, opts):
    def step(state):
        f = evaluate_swarm(
            fitness, pso_ask(state), args, vectorized=vectorized, batch_size=batch_size
        )
        return pso_tell(state, f, **opts)

    return step


@eqx.filter_jit
def _run_scan(fitness, state, args, n_steps, vectorized, batch_size, opts):
    step = _step_fn(fitness, args, vectorized, batch_size, opts)

    def body(s, _):
        s = step(s)
        return s, s.best_fitness

    return jax.lax.scan(body, state, None, length=n_steps)


@eqx.filter_jit
def _run_while(fitness, state, args, n_steps, vectorized, batch_size, opts, patience):
    step = _step_fn(fitness, args, vectorized, batch_size, opts)
    hist0 = jnp.full((n_steps,), jnp.nan, state.best_fitness.dtype)
    i0 = jnp.zeros((), jnp.int32)

    def cond(carry):
        s, i, _ = carry
        return (i < n_steps) & (s.stall < patience)

    def body(carry):
        s, i, h = carry
        s = step(s)
        return s, i + 1, h.at[i].set(s.best_fitness)

    s, n_done, h = jax.lax.while_loop(cond, body, (state, i0, hist0))
    h = jnp.where(jnp.arange(n_steps) < n_done, h, s.best_fitness)
    return s, h, n_done


def pso_run(
    fitness: Callable,
    state: PSOState,
    n_steps: int,
    *,
    args: Any = None,
    w: Any = 0.7,
    c1: Any = 1.5,
    c2: Any = 1.5,
    bounds: str = "periodic",
    velocity_clamp: tuple[Any, Any] | None = None,
    w_schedule: Callable[[Array], Any] | None = None,
    tol: float | None = None,
    patience: int = 1,
    vectorized: bool = False,
    batch_size: int | None = None,
) -> tuple[PSOState, Float[Array, " n_steps"], Int[Array, ""]]:
    """Continue a swarm for `n_steps` iterations in one compiled loop.

    The building block of `pso` and of checkpointed runs: running `a` then `b` steps
    gives the same state, bit for bit, as running `a + b` steps at once. With `tol` set,
    the loop stops once `state.stall` reaches `patience`.

    **Returns:** `(state, history, n_done)`: the new state, the best fitness after each
    step (`(n_steps,)`, padded with the final best after a stop) and the steps done.
    """
    if not isinstance(state, PSOState):
        raise TypeError(f"`state` must be a PSOState (from `pso_init`); got {_describe(state)}")
    _check_options(state.position.shape[0], bounds, velocity_clamp, patience)
    _check_count("n_steps", n_steps, 0)
    _check_run_options(
        fitness, w=w, c1=c1, c2=c2, w_schedule=w_schedule, tol=tol, vectorized=vectorized,
        batch_size=batch_size, shape=state.position.shape,
    )  # fmt: skip
    opts = dict(
        w=w,
        c1=c1,
        c2=c2,
        bounds=bounds,
        velocity_clamp=velocity_clamp,
        w_schedule=w_schedule,
        tol=tol,
    )
    if n_steps == 0:
        return state, jnp.zeros((0,), state.best_fitness.dtype), jnp.zeros((), jnp.int32)
    if tol is None:
        s, h = _run_scan(fitness, state, args, int(n_steps), vectorized, batch_size, opts)
        return s, h, jnp.asarray(n_steps, jnp.int32)
    return _run_while(fitness, state, args, int(n_steps), vectorized, batch_size, opts, patience)


def pso(
    fitness: Callable,
    lower: Float[Array, " n_dims"],
    upper: Float[Array, " n_dims"],
    *,
    key: PRNGKeyArray,
    n_particles: int = 10,
    n_iters: int = 1000,
    w: Any = 0.7,
    c1: Any = 1.5,
    c2: Any = 1.5,
    bounds: str = "periodic",
    velocity_clamp: tuple[Any, Any] | None = None,
    w_schedule: Callable[[Array], Any] | None = None,
    tol: float | None = None,
    patience: int = 1,
    init_position: Float[Array, "particles n_dims"] | None = None,
    args: Any = None,
    vectorized: bool = False,
    batch_size: int | None = None,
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
    - `n_particles`, `n_iters`: swarm size and iterations (evaluations of the swarm).
    - `w`, `c1`, `c2`: inertia, cognitive and social coefficients (Eq. 29);
      `w_schedule`: `iteration -> w`, e.g. `optax.linear_schedule(0.9, 0.4, n_iters)`.
    - `bounds`: `"periodic"` (pyswarms' default), `"reflect"`, `"clip"` or `"random"`
      (see `pso_tell`); `velocity_clamp`: `(v_min, v_max)` or `None`.
    - `tol`, `patience`: stop once the best improved by less than
      $tol\,(1 + |f^*|)$ in `patience` consecutive iterations (pyswarms' `ftol`,
      `ftol_iter`); `None` runs all `n_iters`.
    - `init_position`: `(n_particles, n_dims)` starting points inside the box.
    - `batch_size`: evaluate the swarm in chunks of this many particles (memory bound).

    **Returns:** a `PSOResult` (`best_position`, `best_fitness`, `history`,
    `n_evaluations`, `n_iterations`, `stopped_early`, `ok`, `state`). `ok` is `False`
    when no evaluation gave a finite fitness (then `best_fitness` is `+inf` and
    `best_position` is not a result).

    **Raises:** `ValueError` naming the argument for bad counts (`n_particles`,
    `n_iters`, `patience`, `batch_size`: ints, bools refused), non-finite or negative
    `w`, `c1`, `c2`, `tol`, a bad box, `velocity_clamp`, `key` or `init_position`;
    `TypeError` for a non-callable or complex-valued `fitness` (checked from the
    output's dtype when traced). Under `jax.jit`, traced bounds, coefficients,
    `velocity_clamp`, `init_position` and `w_schedule`'s values are checked at run time
    (`eqx.error_if`, a `RuntimeError` naming the argument).
    """
    _check_options(n_particles, bounds, velocity_clamp, patience)
    _check_count("n_iters", n_iters)
    if tol is not None and _is_traced(tol):
        raise ValueError("`tol` must be a Python float or None (it selects the loop); got a tracer")
    _check_run_options(
        fitness, w=w, c1=c1, c2=c2, w_schedule=w_schedule, tol=tol, vectorized=vectorized,
        batch_size=batch_size,
    )  # fmt: skip
    state = pso_init(
        lower,
        upper,
        key=key,
        n_particles=n_particles,
        velocity_clamp=velocity_clamp,
        init_position=init_position,
    )
    state, history, n_done = pso_run(
        fitness,
        state,
        n_iters,
        args=args,
        w=w,
        c1=c1,
        c2=c2,
        bounds=bounds,
        velocity_clamp=velocity_clamp,
        w_schedule=w_schedule,
        tol=tol,
        patience=patience,
        vectorized=vectorized,
        batch_size=batch_size,
    )
    return PSOResult(
        best_position=state.best_position,
        best_fitness=state.best_fitness,
        history=history,
        n_evaluations=state.n_evaluations,
        n_iterations=n_done,
        stopped_early=n_done < n_iters,
        ok=jnp.isfinite(state.best_fitness),
        state=state,
    )
