r"""The closed-loop engine: any controller on the linear or the stepper plant, in a scenario.

`simulate_closed_loop(params, controller, scenario, ts, ...)` runs a controller (the
interface of `seajax._control.controller`: `StateFeedback`, `LQGController`,
`DiscreteController`, or your own) against

- `model="linear"`: Eqs. 12-20 (`linear_model(params, include_rotor=...)`), or
- `model="stepper"`: the nonlinear stepper + lead screw plant in commutated torque mode
  (`stepper_field(..., drive="torque")`), the controller reading the mechanical state
  `[rho theta, rho omega, x2, v2]`,

under a `Scenario` (reference `r`, loads summed into `F_load`, sensor noise `v`) with an
optional force limit $u = \mathrm{sat}_{F_{max}}(u_{cmd})$. Continuous controllers:

- `method="exact"` (linear plant, linear controller, no saturation): the exact
  first-order-hold recurrence of the loop $\dot s = A_{cl}s + B_w w$ of
  `ControllerMatrices.close`, `w = [r, F_load, v]` sampled on `ts` and linearly
  interpolated (as `control.forced_response`), by `seajax.lsim`; a non-uniform concrete
  `ts` is discretised step by step (exact too), a traced one must be uniform (checked at
  run time);
- `method="diffrax"`: the same loop, with saturation and any plant, through seajax's one
  diffrax adapter (`seajax._plant.simulate.integrate`). The two agree when the limit is
  inactive.

A discrete controller steps at the samples `ts` (spaced by its `dt`) and its force is
held over each sample while the plant moves: `"diffrax"` on the continuous plant with the
continuous load, `"rk4"` by `substeps` fixed Runge-Kutta steps per sample (any plant; the
lock-step fitness of tuning on the drive runs the same hold, `seajax._tune.lockstep`), or
`"exact"` (linear plant) as the ZOH recurrence at the step `dt / substeps` with the load
held over each sub-step (`substeps=1`: the controller's own discrete design model).
A `patient` (`seajax.Patient`) puts the limb on the output plate of either plant.

Saturation (`_saturate`), the load (`Scenario.load`), the sensor noise (`_noise`), the
plant fields (`_Plant`) and the interaction force (`_result`) are each written once.
`closed_loop` is the state-feedback entry point. All paths are pure: `jax.jit`,
`jax.vmap` and `jax.grad` pass through the gains, the parameters and the scenario.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._jit import compiled_outside_jit
from .._params import SEAParams
from .._plant.discretize import c2d, lsim
from .._plant.patient import Patient
from .._plant.signals import SampledInput
from .._plant.simulate import integrate
from .._plant.stepper import stall_force
from .controller import TRACKED_OUTPUT as TRACKED_OUTPUT
from .controller import (
    AbstractContinuousController,
    AbstractController,
    AbstractDiscreteController,
    StateFeedback,
)
from .controller import closed_loop_matrices as closed_loop_matrices
from .controller import sea_lqr as sea_lqr
from .loop_plant import _Plant as _Plant
from .loop_plant import _rk4_hold as _rk4_hold
from .loop_plant import make_plant as make_plant
from .scenario import ForearmLoad as ForearmLoad
from .scenario import Scenario
from .scenario import SensorNoise as SensorNoise
from .scenario import StepLoad as StepLoad
from .scenario import StepReference as StepReference
from .scenario import StrokeReference as StrokeReference

# the `X as X` imports: defined in `controller.py` and `scenario.py`, and importable from
# here as before the split (`seajax._tune.task` imports them from here)
__all__ = ["ClosedLoopResult", "simulate_closed_loop", "closed_loop"]

MODELS = ("linear", "stepper")
_MAX_STEPS = 200_000  # diffrax's step budget, as `seajax.simulate`


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _is_traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in xs)


class ClosedLoopResult(eqx.Module):
    r"""Closed-loop trajectory on the grid `ts`.

    **Fields:** `ts` (s), `x` `(times, 4)` mechanical state `[x1, v1, x2, v2]` (m, m/s),
    `xi` `(times, n_i)` integrator (m s), `u` motor force after saturation (N), `r`
    reference (m), `d` load `F_load` (N), `deflection` $x_1 - x_2$ (m),
    `interaction_force` $4k(x_1 - x_2) + 2C_1(v_1 - v_2)$ (N, the force the springs pass to
    the limb), `state` the raw plant state (7 columns for the stepper), `xc`
    `(times, n_c)` the controller's state, `u_command` the force command before
    saturation (N), `measured` `(times, n_y)` what the controller's sensors read.
    **Properties:** `y` (= `x2`), `error` (`y - r`).
    """

    ts: Float[Array, " times"]  # s
    x: Float[Array, "times 4"]  # m, m/s
    xi: Float[Array, "times n_i"]  # m s
    u: Float[Array, " times"]  # N
    r: Float[Array, " times"]  # m
    d: Float[Array, " times"]  # N
    deflection: Float[Array, " times"]  # m
    interaction_force: Float[Array, " times"]  # N
    state: Float[Array, "times n_state"]
    xc: Float[Array, "times n_c"]
    u_command: Float[Array, " times"]  # N
    measured: Float[Array, "times n_y"]

    @property
    def y(self):
        return self.x[:, 2]

    @property
    def error(self):
        return self.x[:, 2] - self.r


def _saturate(u, limit):
    return u if limit is None else jnp.clip(u, -limit, limit)


def _limit(force_limit, params):
    if force_limit is None:
        return None
    if isinstance(force_limit, str):
        if force_limit != "stall":
            raise ValueError(
                f"`force_limit` must be a number, 'stall' or None; got {force_limit!r}"
            )
        return stall_force(params)
    return _f(force_limit)


def _noise(scenario, sensor_noise, ts, n_v):
    """Sensor-noise samples `(times, n_v)`: `sensor_noise`, the scenario's, or zeros."""
    n = ts.shape[0]
    if sensor_noise is not None and scenario.noise is not None:
        raise ValueError(
            "pass the sensor noise as `scenario.noise` or as `sensor_noise`, not both"
        )
    if sensor_noise is not None:
        V = _f(sensor_noise)
        if V.shape != (n, n_v):
            raise ValueError(f"`sensor_noise` must have shape ({n}, {n_v}); got {V.shape}")
        return V
    if scenario.noise is None:
        return jnp.zeros((n, n_v), ts.dtype)
    if scenario.noise.std.shape != (n_v,):
        raise ValueError(
            f"`scenario.noise.std` must have shape ({n_v},), one per sensor of the "
            f"controller; got {scenario.noise.std.shape}"
        )
    return scenario.noise.sample(ts)


def _loop_field(t, s, args):
    plant, ctrl, sig, limit = args
    w = sig(t)  # [r, F_load, v]
    z, c = s[: plant.n_state], s[plant.n_state :]
    y = ctrl.measure(plant.mechanical(z), w[2:])
    u = _saturate(ctrl.output(c, y, w[0]), limit)
    return jnp.concatenate([plant.field(t, z, u, w[1:2]), ctrl.dynamics(c, y, w[0], u)])


def _held_field(t, z, args):
    plant, u, scenario = args
    return plant.field(t, z, u[None], scenario.load(t)[None])


def _exact_steps(ts):
    """The step of `lsim` for a concrete `ts`: `ts[1] - ts[0]` for a uniform grid, the
    steps of a non-uniform one (`None` for a traced `ts`, checked in `_uniform_step`)."""
    if _is_traced(ts):
        return None
    steps = np.diff(np.asarray(ts))
    if np.allclose(steps, steps[0], rtol=1e-9, atol=0):
        return None
    return jnp.asarray(steps, ts.dtype)


def _uniform_step(ts, W):
    """`ts[1] - ts[0]`, and `W` with a run-time check that a traced `ts` is uniform."""
    h = ts[1] - ts[0]
    tol = 1e-9 * jnp.abs(h) + 16 * jnp.finfo(ts.dtype).eps * jnp.max(jnp.abs(ts))
    W = eqx.error_if(
        W,
        jnp.max(jnp.abs(jnp.diff(ts) - h)) > tol,
        "`ts` must be uniformly spaced for method='exact' when `ts` is traced (under "
        "jit/vmap/grad; within 1e-9 of the step); pass a concrete `ts` (a non-uniform "
        "one is then discretised step by step) or use method='diffrax'",
    )
    return h, W


_GRID_MSG = "`ts` must be the discrete controller's sample grid, spaced by `controller.dt`"


def _check_sample_grid(ts, dt) -> bool:
    """A discrete controller runs on `ts`: consecutive samples must be `dt` apart.

    Checked here for a concrete `ts` and `dt` (raises); returns `True` where one is traced
    and the check must run with the loop (`_checked_grid`)."""
    if _is_traced(ts, dt):
        return True
    steps, h = np.diff(np.asarray(ts)), float(np.asarray(dt))
    if not np.allclose(steps, h, rtol=1e-9, atol=0):
        raise ValueError(
            f"{_GRID_MSG} = {h:.6g} s; got steps from {steps.min():.6g} to {steps.max():.6g} s"
        )
    return False


def _checked_grid(ts, dt, r):
    tol = 1e-9 * jnp.abs(dt) + 16 * jnp.finfo(ts.dtype).eps * jnp.max(jnp.abs(ts))
    bad = jnp.max(jnp.abs(jnp.diff(ts) - dt)) > tol
    return eqx.error_if(r, bad, _GRID_MSG + " (checked at run time: `ts` or `dt` is traced)")


def _sampled(plant, ctrl, scenario, ts, r, V, z0, c0, limit, method, substeps, solve):
    """A discrete controller in the loop: a scan over the samples, the force held."""
    dt = ctrl.dt
    if method == "exact":
        Ad, Bd, _ = c2d(plant.A, plant.B, dt / substeps)

    def advance(z, u, t0):
        if method == "exact":

            def sub(zz, j):
                tj = t0 + j * dt / substeps
                return Ad @ zz + Bd @ jnp.stack([u, scenario.load(tj)]), None

            return jax.lax.scan(sub, z, jnp.arange(substeps))[0]
        if method == "rk4":
            return _rk4_hold(plant, scenario, z, u, t0, dt / substeps, substeps)
        seg = jnp.stack([t0, t0 + dt])
        return integrate(_held_field, z, seg, (plant, u, scenario), **solve)[-1]

    def sense_and_step(z, c, k):
        y = ctrl.measure(plant.mechanical(z), V[k])
        c_next, u, v = ctrl.step(c, y, r[k])
        return c_next, _saturate(u, limit), v, y

    def body(carry, k):
        z, c = carry
        c_next, u, v, y = sense_and_step(z, c, k)
        return (advance(z, u, ts[k]), c_next), (z, c, u, v, y)

    n = ts.shape[0] - 1
    (zN, cN), outs = jax.lax.scan(body, (z0, c0), jnp.arange(n))
    _, uN, vN, yN = sense_and_step(zN, cN, n)  # the last force is computed, not applied
    last = (zN, cN, uN, vN, yN)
    return tuple(jnp.concatenate([a, b[None]]) for a, b in zip(outs, last))


def _result(plant, ctrl, ts, Z, C, U, Ucmd, Y, r, d) -> ClosedLoopResult:
    X = plant.mechanical(Z)
    defl = X[:, 0] - X[:, 2]
    p = plant.params
    return ClosedLoopResult(
        ts=ts, x=X, xi=jax.vmap(ctrl.integrator)(C), u=U, r=r, d=d, deflection=defl,
        interaction_force=4 * p.k * defl + 2 * p.c1 * (X[:, 1] - X[:, 3]), state=Z,
        xc=C, u_command=Ucmd, measured=Y,
    )  # fmt: skip


def simulate_closed_loop(
    params: SEAParams,  # the plant's
    controller: AbstractController,
    scenario: Scenario,  # resolved against `params`
    ts: Float[Array, " times"],  # s
    *,
    model: str = "linear",  # or "stepper"
    method: str = "auto",  # "exact", "diffrax", "rk4" (discrete controllers)
    force_limit: float | str | None = None,  # N, "stall" or None
    include_rotor: bool = False,  # of the linear plant
    patient: Patient | None = None,  # the limb on the output plate
    x0: Float[Array, " n_state"] | None = None,  # m, m/s (linear), stepper state
    c0: Float[Array, " n_c"] | None = None,  # controller state
    sensor_noise: Float[Array, "times n_v"] | None = None,  # on the controller's sensors
    substeps: int = 1,  # discrete controller, exact path
    solver=None,  # a diffrax solver (Tsit5)
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_steps: int = _MAX_STEPS,
) -> ClosedLoopResult:
    r"""Simulate the SEA under any `controller` in `scenario`, on `ts` (module doc).

    **Arguments:**

    - `params`: `SEAParams` of the plant (may differ from the design's: robustness); the
      scenario is resolved against it (`Scenario.resolve`: e.g. the forearm mass).
    - `controller`: an `AbstractContinuousController` or an `AbstractDiscreteController`.
    - `scenario`: a `Scenario`; `ts`: output times, s (for a discrete controller its
      sample grid, spaced by `controller.dt`); the run starts at `ts[0]` from `x0`, `c0`.
    - `model`: `"linear"` or `"stepper"`; `include_rotor`: the linear plant's rotor.
    - `method`: `"exact"`, `"diffrax"`, `"rk4"` (discrete controllers: `substeps` fixed
      classical Runge-Kutta steps per sample, the force held; the fast path of tuning on
      the drive) or `"auto"` (continuous: exact when possible; discrete: diffrax).
    - `force_limit`: actuator limit, N: a number, `"stall"` (`stall_force(params)`) or
      `None` (none here; the stepper drive still clips its torque at the stall force).
    - `x0`: plant state (4 linear, 7 stepper; default at rest); `c0`: controller state
      (default `controller.init()`).
    - `patient`: a `Patient` on the output plate (its inertia, damping, stiffness and
      catch; its forearm mass for the scenario's `ForearmLoad`); `None`: none (the
      scenario's load only). Not with `method="exact"` (the catch is nonlinear).
    - `sensor_noise`: samples `(len(ts), n_v)` on the controller's sensors (or give
      `scenario.noise`; default none); `substeps`: sub-steps of a discrete controller's
      `"exact"` and `"rk4"` paths.
    - `solver`, `rtol`, `atol`, `max_steps`: for diffrax (`integrate`).

    **Returns:** `ClosedLoopResult`. **Raises:** `ValueError` naming the argument for a
    bad `model`, `method`, `ts`, `force_limit`, `x0`, `c0`, noise shape, or an `"exact"`
    request the loop cannot meet; `TypeError` for a `controller` of another kind.
    """
    if model not in MODELS:
        raise ValueError(f"`model` must be 'linear' or 'stepper'; got {model!r}")
    if method not in ("auto", "exact", "diffrax", "rk4"):
        raise ValueError(
            f"`method` must be 'auto', 'exact', 'diffrax' or 'rk4'; got {method!r}"
        )
    if patient is not None and not isinstance(patient, Patient):
        raise TypeError(f"`patient` must be a Patient or None; got {type(patient).__name__}")
    if not isinstance(controller, AbstractController):
        raise TypeError(
            "`controller` must be an AbstractController (StateFeedback, LQGController, "
            f"DiscreteController, ...); got {type(controller).__name__}"
        )
    discrete = isinstance(controller, AbstractDiscreteController)
    if not (discrete or isinstance(controller, AbstractContinuousController)):
        raise TypeError(
            "`controller` must subclass AbstractContinuousController or "
            f"AbstractDiscreteController; got {type(controller).__name__}"
        )
    controller.check()
    ts = _f(ts)
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ValueError(f"`ts` must be a 1-D array of at least 2 times; got shape {ts.shape}")
    limit = _limit(force_limit, params)
    linear = None if discrete else controller.linear()
    if method == "auto":
        exact_ok = model == "linear" and limit is None and linear is not None and patient is None
        method = "exact" if exact_ok and not discrete else "diffrax"
    if method == "rk4" and not discrete:
        raise ValueError(
            "`method='rk4'` (fixed sub-steps between samples) needs a discrete controller "
            "(e.g. SampledStateFeedback); use 'diffrax' for a continuous one"
        )
    if method == "exact" and patient is not None:
        raise ValueError(
            "`method='exact'` cannot simulate a `patient` (the limb's catch and its passive "
            "torque are nonlinear or offset); use method='diffrax' or 'rk4'"
        )
    if method == "exact" and discrete and model != "linear":
        raise ValueError("`method='exact'` needs model='linear' for a discrete controller")
    if method == "exact" and not discrete and (model != "linear" or limit is not None):
        raise ValueError(
            "`method='exact'` needs model='linear' and force_limit=None (saturation makes the "
            f"loop nonlinear); got model={model!r}, force_limit={force_limit!r}"
        )
    if method == "exact" and not discrete and linear is None:
        raise ValueError("`method='exact'` needs a linear controller (`controller.linear()`)")
    if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
        raise ValueError(f"`substeps` must be a positive int; got {substeps!r}")

    plant = make_plant(params, model, include_rotor=include_rotor, patient=patient)
    params = plant.params
    scenario = scenario.resolve(params)
    z0 = plant.rest(ts.dtype) if x0 is None else _f(x0)
    if z0.shape != (plant.n_state,):
        raise ValueError(
            f"`x0` must have shape ({plant.n_state},) for model={model!r}; got {z0.shape}"
        )
    init = controller.init()
    c0 = init if c0 is None else _f(c0)
    if c0.shape != init.shape:
        raise ValueError(f"`c0` must have shape {init.shape}; got {c0.shape}")
    V = _noise(scenario, sensor_noise, ts, controller.n_v)
    tol = jnp.result_type(float)  # tolerances as arrays: a new value is not a new program
    solve = dict(solver=solver, rtol=jnp.asarray(rtol, tol), atol=jnp.asarray(atol, tol),
                 max_steps=max_steps)  # fmt: skip
    grid_at_run_time = _check_sample_grid(ts, controller.dt) if discrete else False
    steps = _exact_steps(ts) if method == "exact" and not discrete else None
    return _run(plant, controller, linear, scenario, ts, V, z0, c0, limit, steps, method=method,
                discrete=discrete, grid_at_run_time=grid_at_run_time, substeps=substeps,
                solve=solve)  # fmt: skip


@compiled_outside_jit(filter=True)
def _run(plant, controller, linear, scenario, ts, V, z0, c0, limit, steps, *, method, discrete,
         grid_at_run_time, substeps, solve) -> ClosedLoopResult:  # fmt: skip
    """The loop itself, once the arguments are checked: one compiled program for each
    configuration (the operations one by one outside `jit` cost a first call about four
    times as long, DESIGN.md "Compilation"); `linear` is `controller.linear()` (`None` for a
    discrete controller), `steps` a concrete non-uniform grid's."""
    r = jax.vmap(scenario.reference)(ts)
    d = jax.vmap(scenario.load)(ts)
    if discrete:
        if grid_at_run_time:
            r = _checked_grid(ts, controller.dt, r)
        Z, C, U, Ucmd, Y = _sampled(
            plant, controller, scenario, ts, r, V, z0, c0, limit, method, substeps, solve
        )
        return _result(plant, controller, ts, Z, C, U, Ucmd, Y, r, d)

    W = jnp.concatenate([r[:, None], d[:, None], V], axis=1)
    s0 = jnp.concatenate([z0, c0])
    if method == "exact":
        Acl, Bw = linear.close(plant.A, plant.B[:, :1], plant.B[:, 1:])
        if steps is None:
            h, W = _uniform_step(ts, W)
        else:
            h = steps
        S = lsim(Acl, Bw, W, h, x0=s0, hold="foh")
    else:
        sig = SampledInput(ts, W, hold="foh")
        S = integrate(_loop_field, s0, ts, (plant, controller, sig, limit), **solve)
    Z, C = S[:, : plant.n_state], S[:, plant.n_state :]
    Y = jax.vmap(controller.measure)(plant.mechanical(Z), V)
    Ucmd = jax.vmap(controller.output)(C, Y, r)[:, 0]
    return _result(plant, controller, ts, Z, C, _saturate(Ucmd, limit), Ucmd, Y, r, d)


def closed_loop(
    params: SEAParams,
    controller: StateFeedback,
    scenario: Scenario,
    ts: Float[Array, " times"],
    *,
    model: str = "linear",
    method: str = "auto",
    force_limit: float | str | None = None,
    include_rotor: bool = False,
    x0: Float[Array, " n_state"] | None = None,
    solver=None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_steps: int = _MAX_STEPS,
) -> ClosedLoopResult:
    r"""Simulate the SEA under state feedback in `scenario`, returning states on `ts`.

    $u = \mathrm{sat}_{F_{max}}(-K[x + n; \xi] + k_r r)$, $\dot\xi = C_i x - r$:
    `simulate_closed_loop` with a `StateFeedback`, the scenario's noise `n` on the
    measured state.

    **Arguments:**

    - `params`: `SEAParams` of the plant (may differ from the design's: robustness).
    - `controller`: a `StateFeedback` (e.g. from `sea_lqr`).
    - `scenario`: a `Scenario` (reference, loads, noise); its signals are sampled on
      `ts` and linearly interpolated between samples.
    - `ts`: output times, s; the simulation starts at `ts[0]` from rest (`x0`,
      integrator zero). `method="exact"` steps a non-uniform concrete `ts` exactly.
    - `model`: `"linear"` or `"stepper"` (torque mode).
    - `method`: `"exact"` (linear, no saturation: exact FOH recurrence), `"diffrax"`, or
      `"auto"` (exact when possible).
    - `force_limit`: motor-force saturation, N: a number, `"stall"` (the drive's stall
      force $\eta k_m (V_s/R)/\rho$, `seajax._plant.stepper.stall_force`), or `None` (no
      limit; the default on the linear plant). On the stepper `None` means `"stall"`.
    - `include_rotor`: linear plant with the reflected rotor (see `linear_model`).
    - `x0`: initial plant state (4 for linear, 7 for stepper; default at rest at zero).
    - `solver`, `rtol`, `atol`, `max_steps`: for diffrax (`integrate`).

    **Returns:** `ClosedLoopResult`.
    """
    if model == "stepper" and force_limit is None:
        force_limit = "stall"
    return simulate_closed_loop(
        params, controller, scenario, ts, model=model, method=method, force_limit=force_limit,
        include_rotor=include_rotor, x0=x0, solver=solver, rtol=rtol, atol=atol,
        max_steps=max_steps,
    )  # fmt: skip
