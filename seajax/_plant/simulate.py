"""`simulate`: the one place where seajax's physics meets diffrax."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._jit import compiled_outside_jit
from .._params import SEAParams, param_conditions, require_unbatched
from .discretize import lsim
from .linear import linear_field, linear_model
from .signals import SampledInput, decreasing
from .stepper import DRIVES, stepper_field, stepper_initial_state

if TYPE_CHECKING:  # diffrax itself is imported where it is used
    import diffrax as dfx

__all__ = ["simulate", "integrate", "MODELS"]

MODELS = ("linear", "stepper")
DEFAULT_MAX_STEPS = 200_000
# the inputs of each (model, drive), for messages
INPUT_NAMES = {
    ("linear", None): ("F_m", "F_load"),
    ("stepper", "torque"): ("F_cmd", "F_load"),
    ("stepper", "microstep"): ("omega_cmd", "duty", "F_load"),
}
# a traced `ts` counts as uniform for method="exact" within this fraction of its step
UNIFORM_RTOL = 1e-9


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _check_ts(ts, name: str = "ts") -> Array:
    """`ts` as a float array: 1-D, non-empty and, when concrete, finite and increasing."""
    ts = jnp.asarray(ts, dtype=jnp.result_type(float))
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ValueError(
            f"`{name}` must be a non-empty 1-D array of output times; got shape {ts.shape}"
        )
    if not _is_traced(ts):
        problem = decreasing(name, ts, strict=True)
        if problem:
            raise ValueError(problem)
    return ts


def _check_solver_settings(rtol, atol, dt0, max_steps) -> None:
    """Concrete tolerances, first step and step budget (traced ones pass through)."""
    for name, value in (("rtol", rtol), ("atol", atol)):
        if _is_traced(value):
            continue
        v = np.asarray(value)
        if v.ndim != 0 or not np.issubdtype(v.dtype, np.number) or not (np.isfinite(v) and v >= 0):
            raise ValueError(f"`{name}` must be a finite number >= 0; got {value!r}")
    if not (_is_traced(rtol) or _is_traced(atol)) and float(rtol) == 0 and float(atol) == 0:
        raise ValueError(
            "`rtol` and `atol` cannot both be 0 (the step-size controller could never "
            "accept a step); got rtol=0 and atol=0"
        )
    if dt0 is not None and not _is_traced(dt0):
        v = np.asarray(dt0)
        if v.ndim != 0 or not np.issubdtype(v.dtype, np.number) or not (np.isfinite(v) and v > 0):
            raise ValueError(f"`dt0` must be a finite number > 0 (or None); got {dt0!r}")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
        raise ValueError(f"`max_steps` must be a positive int; got {max_steps!r}")


def integrate(
    field: Callable,
    x0: Float[Array, " n_x"],
    ts: Float[Array, " times"],
    args=None,
    *,
    solver: dfx.AbstractSolver | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    dt0: float | None = None,
    max_steps: int = DEFAULT_MAX_STEPS,
    jump_ts: Array | None = None,
    adjoint: dfx.AbstractAdjoint | None = None,
) -> Float[Array, "times n_x"]:
    """Solve `x' = field(t, x, args)` and return `x` at `ts`: seajax's one diffrax adapter.

    Every simulation in seajax (open loop, closed loop, linear, stepper) goes through
    here. Parameters and inputs travel in `args`, so `jax.jit`, `jax.vmap` and `jax.grad`
    pass through them. The default solver is Tsit5 with a PID step-size controller
    (`rtol`, `atol`); pass `solver=diffrax.Kvaerno5()` for very stiff settings.
    `jump_ts` marks input discontinuities (e.g. zero-order-hold sample times) so the
    controller steps onto them instead of through them.

    **Raises:** `ValueError` at once for a `ts` that is not a non-empty 1-D array or,
    when concrete, not finite and increasing; for concrete `rtol`/`atol` that are
    negative or non-finite (or both 0), a `dt0` that is not > 0, a `max_steps` that is
    not a positive int; and for a `SEAParams` in `args` that is batched or has a
    concrete non-physical field. At run time (also under `jit`, as a `RuntimeError`;
    one check before the solve, plus the solver's status after it): a traced `ts` that
    is not finite and increasing, a traced `SEAParams` field that breaks its rule (named),
    a non-finite start, the solver stopping early (`max_steps` reached, step size
    collapsed) or the state becoming NaN or inf. The trajectory is never silently
    truncated.
    """
    ts = _check_ts(ts)
    _check_solver_settings(rtol, atol, dt0, max_steps)
    x0 = jnp.asarray(x0)
    for p in jax.tree_util.tree_leaves(args, is_leaf=lambda a: isinstance(a, SEAParams)):
        if isinstance(p, SEAParams):
            require_unbatched(p, "simulate")
            param_conditions(p)  # its concrete fields, here (a `ValueError` naming the value)
    tol = lambda v: None if v is None else jnp.asarray(v, dtype=ts.dtype)  # noqa: E731
    # the tolerances as arrays: a new value is not a new program
    return _integrate(field, x0, ts, args, solver=solver, rtol=tol(rtol), atol=tol(atol),
                      dt0=tol(dt0), max_steps=max_steps, jump_ts=jump_ts, adjoint=adjoint,
                      ts_traced=_is_traced(ts))  # fmt: skip


@compiled_outside_jit(filter=True)
def _integrate(field, x0, ts, args, *, solver, rtol, atol, dt0, max_steps, jump_ts, adjoint,
               ts_traced):  # fmt: skip
    """`integrate` once its settings are checked: the checks, the solve and its status in
    one compiled program (not an operation at a time outside `jit`). `ts_traced`: the
    caller's `ts` is traced, so its order is checked here, at run time."""
    import diffrax as dfx  # here, not at import: `import seajax` stays light

    # One run-time check before the solve (threaded through `x0`, and `ts` when traced):
    # a non-finite start, a traced `ts` that does not increase, and the traced fields of
    # every SEAParams travelling in `args` (concrete ones are checked here, eagerly).
    preds, msgs = [], []
    for p in jax.tree_util.tree_leaves(args, is_leaf=lambda a: isinstance(a, SEAParams)):
        if isinstance(p, SEAParams):
            require_unbatched(p, "simulate")
            p_preds, p_msgs = param_conditions(p)
            preds += p_preds
            msgs += p_msgs
    if ts_traced:
        preds.append(~jnp.all(jnp.isfinite(ts)) | jnp.any(jnp.diff(ts) <= 0))
        msgs.append(
            "`ts` must be finite and increasing; `ts` is traced (jit, vmap or grad), so "
            "this was checked at run time"
        )
    f0 = field(ts[0], x0, args)
    preds.append(~jnp.all(jnp.isfinite(f0)) | ~jnp.all(jnp.isfinite(x0)))
    msgs.append(
        "simulate: the state or its derivative is non-finite (NaN or inf) at the start; "
        "check `x0`, the parameters and the inputs."
    )
    bad = jnp.stack(preds)
    # the first failing condition names the message (a bad parameter before its effect)
    if ts_traced:  # thread `ts` too, so that this check runs before diffrax's own
        x0, ts = eqx.branched_error_if((x0, ts), jnp.any(bad), jnp.argmax(bad), msgs)
    else:
        x0 = eqx.branched_error_if(x0, jnp.any(bad), jnp.argmax(bad), msgs)
    solver = dfx.Tsit5() if solver is None else solver
    controller = dfx.PIDController(rtol=rtol, atol=atol, jump_ts=jump_ts)
    if dt0 is None:
        dt0 = 1e-5 if ts.shape[0] < 2 else None
    sol = dfx.diffeqsolve(
        dfx.ODETerm(field),
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=dt0,
        y0=x0,
        args=args,
        saveat=dfx.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=dfx.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=False,
    )
    ys = sol.ys
    ys = eqx.error_if(
        ys,
        sol.result == dfx.RESULTS.max_steps_reached,
        f"simulate: the solver reached max_steps={max_steps} before the end time; "
        "raise `max_steps`, loosen `rtol`/`atol`, or pass a stiff solver "
        "(`solver=diffrax.Kvaerno5()`). A state or input that turns non-finite "
        "mid-run also ends this way.",
    )
    ys = eqx.error_if(
        ys,
        sol.result != dfx.RESULTS.successful,
        "simulate: the ODE solver failed before the end time (step size collapsed or "
        "non-finite derivatives); the trajectory would be truncated.",
    )
    ys = eqx.error_if(
        ys,
        ~jnp.all(jnp.isfinite(ys)),
        "simulate: the state became non-finite (NaN or inf); check the parameters and inputs.",
    )
    return ys


def _as_input(inputs, ts, input_ts, hold, n_u):
    if callable(inputs):
        if input_ts is not None:
            raise ValueError(
                "`input_ts` is only used with sampled `inputs`; got a callable `inputs` "
                "(it is evaluated at any time: drop `input_ts`)"
            )
        return inputs, None
    values = jnp.asarray(inputs, dtype=jnp.result_type(float))
    shape = values.shape
    grid = ts if input_ts is None else _check_input_ts(input_ts)
    if values.ndim == 1:
        values = values[None, :]
        grid = grid[:1]
    if values.ndim != 2 or values.shape[1] != n_u:
        raise ValueError(
            f"`inputs` samples must have shape (len(input_ts), {n_u}) (or ({n_u},) for a "
            f"constant); got {shape}"
        )
    if values.shape[0] != grid.shape[0]:
        raise ValueError(
            f"`inputs` has {values.shape[0]} samples but the input grid has "
            f"{grid.shape[0]} times (pass `input_ts` when the inputs are not sampled on `ts`)"
        )
    sig = SampledInput(grid, values, hold=hold)
    return sig, (grid if hold == "zoh" and grid.shape[0] > 1 else None)


def _check_input_ts(input_ts) -> Array:
    grid = jnp.asarray(input_ts, dtype=jnp.result_type(float))
    if grid.ndim != 1 or grid.shape[0] < 1:
        raise ValueError(
            f"`input_ts` must be a non-empty 1-D array of sample times; got shape {grid.shape}"
        )
    if not _is_traced(grid):
        problem = decreasing("input_ts", grid, strict=False)
        if problem:
            raise ValueError(problem)
    return grid


def _check_input_shape(u, model, drive) -> None:
    """A static check of the input's shape (free: shapes are known at trace time)."""
    n_u = 2 if model == "linear" else DRIVES[drive]
    if u.shape != (n_u,):
        names = INPUT_NAMES[(model, None if model == "linear" else drive)]
        which = f"model={model!r}" + ("" if model == "linear" else f", drive={drive!r}")
        raise ValueError(
            f"`inputs` (a callable) must return shape ({n_u},) [{', '.join(names)}] for "
            f"{which}; got shape {u.shape}"
        )


def _exact(params, inputs, ts, x0, hold):
    """`method="exact"`: the matrix-exponential recurrence on `ts`; a non-uniform concrete
    `ts` is discretised step by step (exact too), a traced one must be uniform."""
    A, B = linear_model(params)
    u = jnp.asarray(inputs, ts.dtype)
    if u.shape != (ts.shape[0], 2):
        raise ValueError(
            f"`method='exact'` needs `inputs` sampled on `ts`, shape ({ts.shape[0]}, 2); "
            f"got {u.shape}"
        )
    n = ts.shape[0]
    if n < 2:
        return x0[None]
    if _is_traced(ts):
        h = (ts[-1] - ts[0]) / (n - 1)
        u = eqx.error_if(
            u,
            jnp.max(jnp.abs(jnp.diff(ts) - h)) > _uniform_tol(jnp, ts, h),
            "`ts` must be uniformly spaced for method='exact' when `ts` is traced (under "
            "jit/vmap/grad; within 1e-9 of the step); pass a concrete `ts` (a non-uniform "
            "one is then discretised step by step) or use method='diffrax'",
        )
        return lsim(A, B, u, h, x0=x0, hold=hold)
    t = np.asarray(ts)
    h = (t[-1] - t[0]) / (n - 1)  # the mean step: no rounding bias from ts[1] - ts[0]
    steps = np.diff(t)
    if np.max(np.abs(steps - h)) <= _uniform_tol(np, t, h):
        return lsim(A, B, u, h, x0=x0, hold=hold)
    return lsim(A, B, u, jnp.asarray(steps, ts.dtype), x0=x0, hold=hold)


def _uniform_tol(xp, ts, h):
    """Steps within `UNIFORM_RTOL` of the mean step `h` (or the rounding of the times)."""
    eps = xp.finfo(ts.dtype).eps
    return xp.maximum(UNIFORM_RTOL * h, 16 * eps * xp.maximum(xp.abs(ts[0]), xp.abs(ts[-1])))


def _plant_field(t, x, args):
    params, inputs, model, drive = args
    u = jnp.asarray(inputs(t), dtype=x.dtype)
    _check_input_shape(u, model, drive)
    if model == "linear":
        return linear_field(t, x, u, params)
    return stepper_field(t, x, u, params, drive=drive)


def simulate(
    params: SEAParams,
    inputs: Callable | Float[Array, "times n_u"],
    ts: Float[Array, " times"],
    *,
    model: str = "linear",
    drive: str = "torque",
    x0: Float[Array, " n_x"] | None = None,
    hold: str = "zoh",
    input_ts: Float[Array, " samples"] | None = None,
    method: str = "diffrax",
    solver: dfx.AbstractSolver | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    dt0: float | None = None,
    max_steps: int = DEFAULT_MAX_STEPS,
) -> Float[Array, "times n_x"]:
    """Simulate the SEA and return its states at `ts`, shape `(len(ts), n_x)`.

    **Arguments:**

    - `params`: `SEAParams` (may be traced: vmap over a batch of actuators, grad in any
      field).
    - `inputs`: a callable `u(t) -> (n_u,)`, or samples `(len(input_ts), n_u)` held
      between samples by `hold` (`"zoh"` or `"foh"`). Inputs per model:
      `"linear"`: `[F_m, F_load]` (N); `"stepper"`, `drive="torque"`: `[F_cmd, F_load]` (N);
      `"stepper"`, `drive="microstep"`: `[omega_cmd (rad/s), duty (1), F_load (N)]`.
    - `ts`: output times, s, increasing (a 1-D array, at least one time); the simulation
      starts at `ts[0]`.
    - `model`: `"linear"` (state `[x1, v1, x2, v2]`, Eqs. 12-20) or `"stepper"` (state
      `[i_a, i_b, theta, omega, x2, v2, phi]`, see `stepper_field`).
    - `x0`: initial state (default: at rest at zero, currents zero).
    - `method`: `"diffrax"` (adaptive, the general path) or `"exact"` (linear model and
      samples `(len(ts), 2)` on `ts` only: the exact matrix-exponential recurrence,
      `seajax.lsim`; one matrix exponential for a uniform `ts`, one per step for a
      non-uniform concrete `ts`; a traced `ts` must be uniform, checked at run time).
    - `solver`, `rtol`, `atol`, `dt0`, `max_steps`: passed to diffrax.

    **Raises:** at once, `ValueError` naming the argument and what it got: a bad
    `model`, `drive`, `hold` or `method`; `ts` not a non-empty 1-D array, or (concrete)
    not finite and increasing; negative/non-finite `rtol`/`atol`, `dt0` not > 0,
    `max_steps` not a positive int; a callable `inputs` whose output shape is not
    `(n_u,)`, samples of the wrong shape, a bad `input_ts`; `params` batched (use
    `jax.vmap`) or with a concrete non-physical field (`TypeError` if not a
    `SEAParams`). At run time (also under `jit`, a `RuntimeError`): a traced
    non-physical `params` field (named), a traced non-uniform `ts` with
    `method="exact"`, a solver failure or non-finite state (see `integrate`).
    """
    if model not in MODELS:
        raise ValueError(f"`model` must be one of {MODELS}; got {model!r}")
    if model == "stepper" and drive not in DRIVES:
        raise ValueError(f"`drive` must be one of {sorted(DRIVES)}; got {drive!r}")
    if hold not in ("zoh", "foh"):
        raise ValueError(f"`hold` must be 'zoh' or 'foh'; got {hold!r}")
    if method not in ("diffrax", "exact"):
        raise ValueError(f"`method` must be 'diffrax' or 'exact'; got {method!r}")
    require_unbatched(params, "simulate")
    _check_solver_settings(rtol, atol, dt0, max_steps)
    ts = _check_ts(ts)
    n_u = 2 if model == "linear" else DRIVES[drive]
    n_x = 4 if model == "linear" else 7
    if x0 is None:
        x0 = jnp.zeros(n_x) if model == "linear" else stepper_initial_state(params)
    x0 = jnp.asarray(x0, dtype=ts.dtype)
    if x0.shape != (n_x,):
        raise ValueError(f"`x0` must have shape ({n_x},) for model={model!r}; got {x0.shape}")
    if method == "exact":
        if model != "linear" or callable(inputs) or input_ts is not None:
            raise ValueError(
                "`method='exact'` needs model='linear' and input samples on `ts` "
                f"(no callable, no `input_ts`); got model={model!r}, "
                f"{'a callable' if callable(inputs) else 'samples'} `inputs`"
                f"{'' if input_ts is None else ' and `input_ts`'}"
            )
        return _exact(params, inputs, ts, x0, hold)
    fn, jumps = _as_input(inputs, ts, input_ts, hold, n_u)
    return integrate(
        _plant_field,
        x0,
        ts,
        (params, fn, model, drive),
        solver=solver,
        rtol=rtol,
        atol=atol,
        dt0=dt0,
        max_steps=max_steps,
        jump_ts=jumps,
    )
