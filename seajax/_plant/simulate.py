"""`simulate`: the one place where seajax's physics meets diffrax."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._params import SEAParams
from .discretize import lsim
from .linear import linear_field, linear_model
from .signals import SampledInput
from .stepper import DRIVES, stepper_field, stepper_initial_state

if TYPE_CHECKING:  # diffrax itself is imported where it is used
    import diffrax as dfx

__all__ = ["simulate", "integrate", "MODELS"]

MODELS = ("linear", "stepper")
DEFAULT_MAX_STEPS = 200_000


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

    **Raises** (also under `jit`, as an `EquinoxRuntimeError`): when the solver stops
    early (`max_steps` reached, step size collapsed) or the state becomes NaN or inf.
    The trajectory is never silently truncated.
    """
    import diffrax as dfx  # here, not at import: `import seajax` stays light

    ts = jnp.asarray(ts)
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ValueError(f"`ts` must be a 1-D array of output times; got shape {ts.shape}")
    x0 = jnp.asarray(x0)
    f0 = field(ts[0], x0, args)
    x0 = eqx.error_if(
        x0,
        ~jnp.all(jnp.isfinite(f0)) | ~jnp.all(jnp.isfinite(x0)),
        "simulate: the state or its derivative is non-finite (NaN or inf) at the start; "
        "check `x0`, the parameters and the inputs.",
    )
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
        return inputs, None
    values = jnp.asarray(inputs, dtype=jnp.result_type(float))
    grid = ts if input_ts is None else jnp.asarray(input_ts, dtype=values.dtype)
    if values.ndim == 1:
        values = values[None, :]
        grid = grid[:1]
    if values.ndim != 2 or values.shape[1] != n_u:
        raise ValueError(
            f"`inputs` samples must have shape (len(input_ts), {n_u}); got {values.shape}"
        )
    if values.shape[0] != grid.shape[0]:
        raise ValueError(
            f"`inputs` has {values.shape[0]} samples but the input grid has "
            f"{grid.shape[0]} times (pass `input_ts` when the inputs are not sampled on `ts`)"
        )
    sig = SampledInput(grid, values, hold=hold)
    return sig, (grid if hold == "zoh" and grid.shape[0] > 1 else None)


def _plant_field(t, x, args):
    params, inputs, model, drive = args
    u = jnp.asarray(inputs(t), dtype=x.dtype)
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
    - `ts`: output times, s, increasing; the simulation starts at `ts[0]`.
    - `model`: `"linear"` (state `[x1, v1, x2, v2]`, Eqs. 12-20) or `"stepper"` (state
      `[i_a, i_b, theta, omega, x2, v2, phi]`, see `stepper_field`).
    - `x0`: initial state (default: at rest at zero, currents zero).
    - `method`: `"diffrax"` (adaptive, the general path) or `"exact"` (linear model and
      sampled inputs on a uniform `ts` only: the exact matrix-exponential recurrence,
      `seajax.lsim`).
    - `solver`, `rtol`, `atol`, `dt0`, `max_steps`: passed to diffrax.

    **Raises:** `ValueError` for a bad model, drive, shape or method; a solver failure or
    non-finite state raises at run time (see `integrate`).
    """
    if model not in MODELS:
        raise ValueError(f"`model` must be one of {MODELS}; got {model!r}")
    if model == "stepper" and drive not in DRIVES:
        raise ValueError(f"`drive` must be one of {sorted(DRIVES)}; got {drive!r}")
    if hold not in ("zoh", "foh"):
        raise ValueError(f"`hold` must be 'zoh' or 'foh'; got {hold!r}")
    if method not in ("diffrax", "exact"):
        raise ValueError(f"`method` must be 'diffrax' or 'exact'; got {method!r}")
    ts = jnp.asarray(ts, dtype=jnp.result_type(float))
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
                "(no callable, no `input_ts`)"
            )
        A, B = linear_model(params)
        dt = ts[1] - ts[0]
        return lsim(A, B, jnp.asarray(inputs, ts.dtype), dt, x0=x0, hold=hold)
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
