"""Argument checks shared by the tuning layer (swarm, options, sweeps, checkpoints, refinement).

Each check raises `ValueError` (or `TypeError` for a wrong kind of object) naming the
argument and the value received (docs/errors.md). A check of a *value* that may be traced
returns it wrapped in `eqx.error_if`, so the check survives `jax.jit`: the returned value
must be the one used.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "is_traced",
    "describe",
    "check_count",
    "check_flag",
    "check_callable",
    "check_key",
    "check_nonnegative",
    "check_broadcast",
    "check_bounds",
]


def is_traced(x) -> bool:
    """Whether any leaf of `x` is a JAX tracer (inside `jit`, `vmap`, `grad`)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def describe(x) -> str:
    """A short description of a received value for error messages."""
    if isinstance(x, jax.Array | np.ndarray) and getattr(x, "ndim", 0) > 0:
        return f"a {x.dtype} array of shape {tuple(x.shape)}"
    r = repr(x)
    return r if len(r) <= 120 else r[:117] + "..."


def check_count(name: str, value, minimum: int = 1, *, allow_none: bool = False) -> None:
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
        raise ValueError(f"`{name}` must be {kind}{none}; got {describe(value)}{typ}")


def check_flag(name: str, value) -> None:
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"`{name}` must be True or False; got {describe(value)}")


def check_callable(name: str, f, *, allow_none: bool = False) -> None:
    if (f is None and allow_none) or callable(f):
        return
    raise TypeError(f"`{name}` must be a callable; got {describe(f)}")


def check_key(key) -> None:
    """One JAX PRNG key: a typed key of shape `()` or a raw `uint32` key `(k,)`."""
    if isinstance(key, jax.Array | np.ndarray):
        if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
            if key.shape == ():
                return
        elif key.dtype == np.uint32 and key.ndim == 1:
            return
    raise ValueError(
        "`key` must be one JAX PRNG key (`jax.random.key(seed)` or "
        f"`jax.random.PRNGKey(seed)`); got {describe(key)}"
    )


def _real_kind(value) -> bool:
    dtype = getattr(value, "dtype", None)
    if dtype is None:
        try:
            dtype = np.asarray(value).dtype
        except Exception:  # noqa: BLE001 - not array-like at all
            return False
    return np.dtype(dtype).kind in "fiu"


def check_nonnegative(name: str, value, *, what: str | None = None):
    """A coefficient (`w`, `c1`, `c2`, a tolerance): real, finite, `>= 0`.

    Concrete values raise `ValueError` here; traced values are checked at run time with
    `eqx.error_if` (the returned value carries the check and must be used).
    """
    what = f"`{name}`" if what is None else what
    if not _real_kind(value):
        raise ValueError(f"{what} must be a real number >= 0; got {describe(value)}")
    if is_traced(value):
        v = jnp.asarray(value)
        bad = ~jnp.all(jnp.isfinite(v) & (v >= 0))
        return eqx.error_if(v, bad, f"{what} must be finite and >= 0 (a traced value)")
    a = np.asarray(value)
    if not np.all(np.isfinite(a) & (a >= 0)):
        raise ValueError(f"{what} must be finite and >= 0; got {describe(value)}")
    return value


def check_broadcast(what: str, value, shape) -> None:
    """`value` must be a scalar or broadcast to `shape` (a coefficient against the swarm)."""
    try:
        ok = np.broadcast_shapes(np.shape(value), shape) == tuple(shape)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(
            f"{what} must be a scalar or broadcast to {tuple(shape)}; got shape {np.shape(value)}"
        )


def check_bounds(lower, upper):
    """The box `(lower, upper)`: real 1-D arrays of one shape, finite, `lower < upper`.

    Returns both as float arrays; traced bounds are checked at run time (`eqx.error_if`).
    """
    for name, b in (("lower", lower), ("upper", upper)):
        dt = getattr(b, "dtype", None)
        dt = np.asarray(b).dtype if dt is None and not is_traced(b) else dt
        if dt is not None and np.dtype(dt).kind not in "fiub":
            raise ValueError(f"`{name}` must be a real array; got {describe(b)}")
    lower = jnp.asarray(lower, dtype=jnp.result_type(float))
    upper = jnp.asarray(upper, dtype=jnp.result_type(float))
    if lower.ndim != 1 or lower.shape[0] < 1:
        raise ValueError(f"`lower` must be a 1-D array (n_dims,); got shape {lower.shape}")
    if upper.shape != lower.shape:
        raise ValueError(f"`upper` must have the shape of `lower` {lower.shape}; got {upper.shape}")
    if is_traced((lower, upper)):  # checked at run time: the check survives `jax.jit`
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
