r"""`PSOOptions`: every option of the particle swarm, in one object, checked once.

Every PSO entry point (`pso`, `pso_run`, `pso_init`, `pso_tell`, `pso_resumable`,
`pso_sweep`) takes `options=PSOOptions(...)`, or the same fields as keywords
(`pso(f, lo, hi, key=k, n_particles=20, w=0.8)`), which build the object here
(`resolve_options`); keywords given beside `options` replace its fields. So every entry
point accepts every option, and a checkpoint records the fields of this object
(`PSOOptions.run_record`), not a second list.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .checks import check_callable, check_count, check_flag, check_nonnegative, describe, is_traced

__all__ = ["BOUNDARY_STRATEGIES", "FIELDS", "PSOOptions", "resolve_options"]

BOUNDARY_STRATEGIES = ("periodic", "reflect", "clip", "random")


def _check_tol(tol):
    """`tol`: `None` or a finite real `>= 0` (traced: checked at run time)."""
    if tol is None:
        return None
    if isinstance(tol, bool | np.bool_) or np.shape(tol) != ():
        raise ValueError(f"`tol` must be a non-negative float or None; got {describe(tol)}")
    if is_traced(tol):
        return check_nonnegative("tol", tol)
    if not isinstance(tol, float | int | np.floating | np.integer) or not (
        np.isfinite(tol) and tol >= 0
    ):
        raise ValueError(f"`tol` must be a non-negative float or None; got {describe(tol)}")
    return tol


def _check_clamp(velocity_clamp):
    """`None` or `(v_min, v_max)`, real, finite, `v_min < v_max`; traced: at run time."""
    if velocity_clamp is None:
        return None
    if not isinstance(velocity_clamp, tuple | list) or len(velocity_clamp) != 2:
        raise ValueError(
            f"`velocity_clamp` must be a pair (v_min, v_max) or None; got "
            f"{describe(velocity_clamp)}"
        )
    vmin, vmax = velocity_clamp
    for v in (vmin, vmax):
        dt = getattr(v, "dtype", None)
        dt = np.asarray(v).dtype if dt is None else dt
        if np.dtype(dt).kind not in "fiu":
            raise ValueError(
                f"`velocity_clamp` must hold two real numbers; got {describe(velocity_clamp)}"
            )
    if is_traced((vmin, vmax)):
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
    return tuple(velocity_clamp)


def _plain(value):
    """NumPy ints and bools as Python ones (a static field holds no arrays); anything else
    as given, for `__check_init__` to check."""
    if isinstance(value, np.integer):
        return int(value)
    return bool(value) if isinstance(value, np.bool_) else value


def _static(default, *, recorded: bool = True):
    """A field that fixes shapes or control flow; `recorded=False`: it does not change
    the numbers, so a checkpoint's run record leaves it out."""
    return eqx.field(
        static=True, default=default, converter=_plain, metadata={"recorded": recorded}
    )


def _coefficient(name: str, default: float):
    return eqx.field(default=default, converter=functools.partial(check_nonnegative, name))


class PSOOptions(eqx.Module):
    r"""Every option of a particle-swarm run (pyswarms' `GlobalBestPSO` names and defaults).

    Counts, flags and the boundary strategy fix shapes or control flow and are static;
    the coefficients are leaves (they may be traced, e.g. tuned under `jax.jit`).
    Concrete values are checked on construction (`ValueError` naming the field); traced
    ones at run time (`eqx.error_if`). `init_position` is checked against the box when
    the swarm starts (`pso_init`).

    **Fields:**

    - `n_particles`, `n_iters`: swarm size and iterations of a run (paper Table 5: 10,
      1000).
    - `w`, `c1`, `c2`: inertia, cognitive and social coefficients (Eq. 29; `w` is the
      paper's `h`), finite and `>= 0`, scalars or broadcasting to `(n_particles, n_dims)`.
    - `w_schedule`: `iteration -> w`, overriding `w` (an optax schedule works, e.g.
      `optax.linear_schedule(0.9, 0.4, n_iters)`); `None`: the constant `w`.
    - `bounds`: `"periodic"` (pyswarms' default), `"reflect"`, `"clip"` or `"random"`
      (see `pso_tell`).
    - `velocity_clamp`: `(v_min, v_max)` or `None`.
    - `tol`, `patience`: stop once the best improved by less than
      $tol\,(1 + |f^*|)$ in `patience` consecutive iterations (pyswarms' `ftol`,
      `ftol_iter`); `tol=None` runs all `n_iters`.
    - `init_position`: `(n_particles, n_dims)` starting points inside the box, or `None`
      (uniform in the box).
    - `vectorized`: the fitness maps the whole swarm `(n_particles, n_dims) ->
      (n_particles,)` instead of one point to a scalar.
    - `batch_size`: evaluate the swarm in chunks of this many particles (bounds memory;
      does not change the numbers, so a checkpoint does not record it).
    """

    n_particles: int = _static(10)
    n_iters: int = _static(1000)
    w: Any = _coefficient("w", 0.7)
    c1: Any = _coefficient("c1", 1.5)
    c2: Any = _coefficient("c2", 1.5)
    w_schedule: Callable[[Array], Any] | None = None
    bounds: str = _static("periodic")
    velocity_clamp: tuple[Any, Any] | None = eqx.field(default=None, converter=_check_clamp)
    tol: float | None = eqx.field(default=None, converter=_check_tol)
    patience: int = _static(1)
    init_position: Float[Array, "particles n_dims"] | None = None
    vectorized: bool = _static(False)
    batch_size: int | None = _static(None, recorded=False)

    def __check_init__(self):
        check_count("n_particles", self.n_particles)
        check_count("n_iters", self.n_iters)
        check_count("patience", self.patience)
        check_count("batch_size", self.batch_size, allow_none=True)
        if not isinstance(self.bounds, str) or self.bounds not in BOUNDARY_STRATEGIES:
            raise ValueError(f"`bounds` must be one of {BOUNDARY_STRATEGIES}; got {self.bounds!r}")
        check_flag("vectorized", self.vectorized)
        check_callable("w_schedule", self.w_schedule, allow_none=True)

    def run_record(self) -> dict[str, Any]:
        """The fields that define a run's numbers, as a checkpoint records them.

        Every field but those made with `recorded=False` (`batch_size`). A `w_schedule` is
        recorded by its values at iterations `0 .. n_iters - 1` (a function cannot be
        compared reliably; its values can).
        """
        record = {}
        for f in dataclasses.fields(self):
            if not f.metadata.get("recorded", True):
                continue
            value = getattr(self, f.name)
            if f.name == "w_schedule" and value is not None:
                its = jnp.arange(self.n_iters, dtype=jnp.int32)
                value = jax.vmap(lambda i, s=value: jnp.asarray(s(i)))(its)
            record[f.name] = value
        return record


FIELDS = tuple(f.name for f in dataclasses.fields(PSOOptions))  # every entry point takes these


def resolve_options(
    options: PSOOptions | None,
    keywords: Mapping[str, Any],
    *,
    where: str,
    n_particles: int | None = None,
) -> PSOOptions:
    """The options of one call: `options`, with the `keywords` given beside it replacing
    its fields, or `PSOOptions(**keywords)`.

    `n_particles`: the size of the swarm a call continues (`pso_run`, `pso_tell`); it is
    the default there, and `options` must agree with it.

    **Raises:** `TypeError` for a keyword that is not a field of `PSOOptions` (naming the
    entry point `where`) or an `options` that is not a `PSOOptions`; `ValueError` for a
    bad value (from `PSOOptions`) or a particle count other than the state's.
    """
    unknown = sorted(set(keywords) - set(FIELDS))
    if unknown:
        raise TypeError(
            f"{where}() got unexpected keyword argument(s) {unknown}; the options are the "
            f"fields of `PSOOptions`: {', '.join(FIELDS)}"
        )
    if options is None:
        if n_particles is not None:
            keywords = {"n_particles": n_particles, **keywords}
        options = PSOOptions(**keywords)
    elif not isinstance(options, PSOOptions):
        raise TypeError(f"`options` must be a `PSOOptions`; got {describe(options)}")
    elif keywords:
        options = dataclasses.replace(options, **keywords)
    if n_particles is not None and options.n_particles != n_particles:
        raise ValueError(
            f"`n_particles` must be the swarm's size: `state` holds {n_particles} particles; "
            f"got n_particles={options.n_particles}"
        )
    return options
