r"""The SEA under state feedback: LQR/LQI design, scenarios, and the closed-loop simulation.

Control law (state `s = [x; xi]`, plant state `x = [x1, v1, x2, v2]`, m and m/s):

$$u = \mathrm{sat}_{F_{max}}\big(-K\,[x + n;\ \xi] + k_r\, r\big),\qquad
  \dot\xi = C_i x - r$$

`u` is the motor force `F_m` (N), the only control; the forearm load `F_load` (N) is a
disturbance (paper_notes.md item 3). `n` is sensor noise on the measured state, `r` the
reference for the end-effector position `x2` (m). Two tracking designs (paper_notes.md item 16):
integral action (LQI: `C_i = [0, 0, 1, 0]`, `k_r = 0`) and reference feed-forward
(`n_i = 0`, $k_r = N_u + K N_x$, see `reference_feedforward`).

Two plants, one interface (`closed_loop`):

- `model="linear"` (Eqs. 12-20): `method="exact"` is the exact first-order-hold
  recurrence of the linear closed loop (inputs `r`, `F_load`, `n` sampled on `ts` and
  linearly interpolated, as `control.forced_response`); `method="diffrax"` integrates the
  same loop through seajax's one diffrax adapter (`seajax._plant.simulate.integrate`)
  and also handles saturation. The two agree when the force limit is inactive.
- `model="stepper"`: the nonlinear stepper + lead screw plant in commutated torque mode
  (`stepper_field(..., drive="torque")`), the controller acting on the mechanical state
  `[rho theta, rho omega, x2, v2]`, force limited at the drive's stall force by default.

All functions are pure: `jax.jit`, `jax.vmap` and `jax.grad` pass through the gains,
the LQR weights (via `sea_lqr`), the parameters and the scenario.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .._params import SEAParams
from .._plant.discretize import lsim
from .._plant.linear import linear_model
from .._plant.signals import SampledInput
from .lqr import LQRResult, augment_integral, lqr, reference_feedforward

__all__ = [
    "StateFeedback",
    "sea_lqr",
    "StepReference",
    "StrokeReference",
    "ForearmLoad",
    "StepLoad",
    "SensorNoise",
    "Scenario",
    "ClosedLoopResult",
    "closed_loop",
    "closed_loop_matrices",
    "TRACKED_OUTPUT",
]

TRACKED_OUTPUT = jnp.array([[0.0, 0.0, 1.0, 0.0]])  # y = x2, end-effector position (m)
_DEG = math.pi / 180


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


# --------------------------------------------------------------------------------------
# controller
# --------------------------------------------------------------------------------------


class StateFeedback(eqx.Module):
    r"""State feedback with optional integral action and reference gain.

    $u = -K [x; \xi] + k_r r$, $\dot\xi = C_i x - r$ (before saturation).

    **Fields:** `K` `(1, n_x + n_i)` (N/m, N s/m, N/(m s)), `k_r` `(1,)` (N/m),
    `C_int` `(n_i, n_x)` (`n_i = 0` for no integrator), `design` (the `LQRResult`
    behind `K`, or `None`).
    """

    K: Float[Array, "n_u n_s"]
    k_r: Float[Array, " n_u"]
    C_int: Float[Array, "n_i n_x"]
    design: LQRResult | None = None

    @property
    def n_i(self) -> int:
        return self.C_int.shape[0]

    def __call__(self, x, xi, r):
        s = jnp.concatenate([x, xi])
        return -self.K @ s + self.k_r * r


def sea_lqr(
    params: SEAParams,
    Q: Float[Array, "n_s n_s"],
    R: Float[Array, "1 1"],
    *,
    tracking: str = "integral",
    include_rotor: bool = False,
    newton_steps: int = 1,
    throw: bool = True,
) -> StateFeedback:
    r"""Design the SEA's LQR for end-effector position tracking (Eqs. 27-28).

    The design model is `linear_model(params, include_rotor=...)` with the control
    column `F_m` only (paper_notes.md item 3).

    - `tracking="integral"` (LQI): augmented state `[x1, v1, x2, v2, xi]`,
      $\dot\xi = x_2 - r$; `Q` is 5x5. This is the PSO benchmark's design.
    - `tracking="feedforward"`: `Q` is 4x4, $u = N_u r - K(x - N_x r)$.
    - `tracking="none"`: pure regulator (the paper's Eq. 27 as written), `Q` 4x4, `k_r=0`.

    `R` is 1x1 (N^-2 in the cost). Differentiable in `params`, `Q` and `R`.
    """
    if tracking not in ("integral", "feedforward", "none"):
        raise ValueError(
            f"`tracking` must be 'integral', 'feedforward' or 'none'; got {tracking!r}"
        )
    model = linear_model(params, include_rotor=include_rotor)
    A, Bu = model.A, model.B_control
    C = TRACKED_OUTPUT.astype(A.dtype)
    R = jnp.atleast_2d(_f(R))
    if tracking == "integral":
        res = lqr(A, Bu, Q, R, integral_action=C, newton_steps=newton_steps, throw=throw)
        return StateFeedback(K=res.K, k_r=jnp.zeros(1, A.dtype), C_int=C, design=res)
    res = lqr(A, Bu, Q, R, newton_steps=newton_steps, throw=throw)
    if tracking == "feedforward":
        Nx, Nu = reference_feedforward(A, Bu, C)
        k_r = (Nu + res.K @ Nx)[:, 0]
    else:
        k_r = jnp.zeros(1, A.dtype)
    return StateFeedback(K=res.K, k_r=k_r, C_int=jnp.zeros((0, 4), A.dtype), design=res)


# --------------------------------------------------------------------------------------
# references, disturbances, noise
# --------------------------------------------------------------------------------------


class StepReference(eqx.Module):
    """Set-point step of the end-effector position: `r(t) = amplitude` for `t >= t_step`, m."""

    amplitude: Float[Array, ""] = eqx.field(converter=_f, default=0.02)  # m
    t_step: Float[Array, ""] = eqx.field(converter=_f, default=0.0)  # s

    def __call__(self, t):
        return jnp.where(t >= self.t_step, self.amplitude, 0.0)


def _min_jerk(s):
    s = jnp.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class StrokeReference(eqx.Module):
    r"""Stroke profile of an elbow movement: a minimum-jerk move of `x2` from `start` to
    `end` (m) over `duration` (s) beginning at `t_start` (s).

    $r(t) = r_0 + (r_1 - r_0)(10\sigma^3 - 15\sigma^4 + 6\sigma^5)$,
    $\sigma = \mathrm{clip}((t - t_0)/T, 0, 1)$: the stroke that follows a min-jerk elbow
    flexion (`seajax.min_jerk_elbow`) through a linkage with a constant ratio.
    """

    start: Float[Array, ""] = eqx.field(converter=_f, default=0.0)
    end: Float[Array, ""] = eqx.field(converter=_f, default=0.02)
    duration: Float[Array, ""] = eqx.field(converter=_f, default=0.5)
    t_start: Float[Array, ""] = eqx.field(converter=_f, default=0.0)

    def __call__(self, t):
        return self.start + (self.end - self.start) * _min_jerk((t - self.t_start) / self.duration)


class ForearmLoad(eqx.Module):
    r"""Forearm weight during an elbow movement (paper Eq. 21), N on the output mass.

    $F_{load}(t) = m_{arm} g \sin\theta(t)$, with $\theta$ moving from `theta_start` to
    `theta_end` (rad; default 30 -> 150 deg) over `duration` (s): `profile="linear"` (the
    PSO benchmark task), `"min_jerk"` or `"sinusoidal"` (flexion and back, period
    `2 * duration`). `mass` default 2.1 kg (paper; paper_notes.md item 9).
    """

    mass: Float[Array, ""] = eqx.field(converter=_f, default=2.1)  # kg
    g: Float[Array, ""] = eqx.field(converter=_f, default=9.81)  # m/s^2
    theta_start: Float[Array, ""] = eqx.field(converter=_f, default=30 * _DEG)  # rad
    theta_end: Float[Array, ""] = eqx.field(converter=_f, default=150 * _DEG)  # rad
    duration: Float[Array, ""] = eqx.field(converter=_f, default=1.0)  # s
    profile: str = eqx.field(static=True, default="linear")

    def __check_init__(self):
        if self.profile not in ("linear", "min_jerk", "sinusoidal"):
            raise ValueError(
                f"`profile` must be 'linear', 'min_jerk' or 'sinusoidal'; got {self.profile!r}"
            )

    def theta(self, t):
        s = t / self.duration
        if self.profile == "linear":
            shape = jnp.clip(s, 0.0, 1.0)
        elif self.profile == "min_jerk":
            shape = _min_jerk(s)
        else:
            shape = 0.5 - 0.5 * jnp.cos(jnp.pi * s)
        return self.theta_start + (self.theta_end - self.theta_start) * shape

    def __call__(self, t):
        return self.mass * self.g * jnp.sin(self.theta(t))


class StepLoad(eqx.Module):
    """Step change of the load on the output mass: `magnitude` N from `t_step` s on."""

    magnitude: Float[Array, ""] = eqx.field(converter=_f, default=10.0)
    t_step: Float[Array, ""] = eqx.field(converter=_f, default=0.5)

    def __call__(self, t):
        return jnp.where(t >= self.t_step, self.magnitude, 0.0)


class SensorNoise(eqx.Module):
    """White Gaussian noise on the measured state `[x1, v1, x2, v2]`, sampled on the time grid.

    `std` per state (m, m/s); `key` an explicit PRNG key (same key, same noise). Between
    samples the noise is linearly interpolated (first-order hold), like the other inputs.
    """

    std: Float[Array, " 4"] = eqx.field(converter=_f)
    key: PRNGKeyArray

    def sample(self, ts):
        return self.std * jr.normal(self.key, (ts.shape[0], 4), dtype=ts.dtype)


class Scenario(eqx.Module):
    """A reference `r(t)` (m) for `x2`, disturbances summed into `F_load(t)` (N), optional noise."""

    reference: eqx.Module = eqx.field(default_factory=StepReference)
    disturbances: tuple = ()
    noise: SensorNoise | None = None

    def sample(self, ts: Float[Array, " times"]) -> Float[Array, "times 6"]:
        """Input samples `[r, F_load, n_x1, n_v1, n_x2, n_v2]` on `ts`."""
        r = jax.vmap(self.reference)(ts)
        d = jnp.zeros_like(ts)
        for dist in self.disturbances:
            d = d + jax.vmap(dist)(ts)
        n = jnp.zeros((ts.shape[0], 4), ts.dtype) if self.noise is None else self.noise.sample(ts)
        return jnp.concatenate([r[:, None], d[:, None], n], axis=1)


# --------------------------------------------------------------------------------------
# closed loop
# --------------------------------------------------------------------------------------


class ClosedLoopResult(eqx.Module):
    r"""Closed-loop trajectory on the grid `ts`.

    **Fields:** `ts` (s), `x` `(times, 4)` mechanical state `[x1, v1, x2, v2]` (m, m/s),
    `xi` `(times, n_i)` integrator (m s), `u` motor force after saturation (N), `r`
    reference (m), `d` load `F_load` (N), `deflection` $x_1 - x_2$ (m),
    `interaction_force` $4k(x_1 - x_2) + 2C_1(v_1 - v_2)$ (N, the force the springs pass to
    the limb), `state` the raw plant state (7 columns for the stepper).
    **Properties:** `y` (= `x2`), `error` (`y - r`).
    """

    ts: Float[Array, " times"]
    x: Float[Array, "times 4"]
    xi: Float[Array, "times n_i"]
    u: Float[Array, " times"]
    r: Float[Array, " times"]
    d: Float[Array, " times"]
    deflection: Float[Array, " times"]
    interaction_force: Float[Array, " times"]
    state: Float[Array, "times n_state"]

    @property
    def y(self):
        return self.x[:, 2]

    @property
    def error(self):
        return self.x[:, 2] - self.r


def closed_loop_matrices(
    A: Float[Array, "n_x n_x"],
    B_u: Float[Array, "n_x 1"],
    B_d: Float[Array, "n_x 1"],
    controller: StateFeedback,
) -> tuple[Float[Array, "n_s n_s"], Float[Array, "n_s 6"]]:
    r"""The linear closed loop $\dot s = A_{cl} s + B_w w$, $w = [r, F_{load}, n]$.

    $A_{cl} = A_a - B_a K$ with $A_a = [[A, 0], [C_i, 0]]$, $B_a = [B_u; 0]$;
    $B_w = [B_a k_r - [0; 1],\ [B_d; 0],\ -B_a K_x]$ ($K_x$ the first `n_x` columns of `K`).
    """
    n = A.shape[0]
    ni = controller.n_i
    Aa, Ba = augment_integral(A, B_u, controller.C_int) if ni else (A, B_u)
    Acl = Aa - Ba @ controller.K
    br = Ba @ controller.k_r[:, None] - jnp.concatenate(
        [jnp.zeros((n, 1), A.dtype), jnp.ones((ni, 1), A.dtype)], axis=0
    )
    bd = jnp.concatenate([B_d, jnp.zeros((ni, 1), A.dtype)], axis=0)
    bn = -Ba @ controller.K[:, :n]
    return Acl, jnp.concatenate([br, bd, bn], axis=1)


def _limit(force_limit, params, model):
    if force_limit is None:
        return None
    if isinstance(force_limit, str):
        if force_limit != "stall":
            raise ValueError(
                f"`force_limit` must be a number, 'stall' or None; got {force_limit!r}"
            )
        from .._plant.stepper import stall_force

        return stall_force(params)
    return _f(force_limit)


def _sat(u, limit):
    return u if limit is None else jnp.clip(u, -limit, limit)


def _linear_field(t, s, args):
    A, B, ctrl, sig, limit = args
    n = A.shape[0]
    w = sig(t)
    x, xi = s[:n], s[n:]
    u = _sat(ctrl(x + w[2:], xi, w[0]), limit)
    dx = A @ x + B @ jnp.concatenate([u, w[1:2]])
    dxi = ctrl.C_int @ x - w[0]
    return jnp.concatenate([dx, dxi])


def _stepper_field(t, s, args):
    from .._plant.stepper import stepper_field, stepper_mechanical

    params, ctrl, sig, limit = args
    w = sig(t)
    z, xi = s[:7], s[7:]
    mech = stepper_mechanical(z, params)
    u = _sat(ctrl(mech + w[2:], xi, w[0]), limit)
    dz = stepper_field(t, z, jnp.concatenate([u, w[1:2]]), params, drive="torque")
    dxi = ctrl.C_int @ mech - w[0]
    return jnp.concatenate([dz, dxi])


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
    max_steps: int = 200_000,
) -> ClosedLoopResult:
    r"""Simulate the SEA under `controller` in `scenario`, returning states on `ts`.

    **Arguments:**

    - `params`: `SEAParams` of the plant (may differ from the design's: robustness).
    - `controller`: a `StateFeedback` (e.g. from `sea_lqr`).
    - `scenario`: a `Scenario` (reference, loads, noise); its signals are sampled on
      `ts` and linearly interpolated between samples.
    - `ts`: output times, s (uniform for `method="exact"`); the simulation starts at `ts[0]`
      from rest (`x0`, integrator zero).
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
    if model not in ("linear", "stepper"):
        raise ValueError(f"`model` must be 'linear' or 'stepper'; got {model!r}")
    if method not in ("auto", "exact", "diffrax"):
        raise ValueError(f"`method` must be 'auto', 'exact' or 'diffrax'; got {method!r}")
    ts = jnp.asarray(ts, dtype=jnp.result_type(float))
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ValueError(f"`ts` must be a 1-D array of at least 2 times; got shape {ts.shape}")
    if model == "stepper" and force_limit is None:
        force_limit = "stall"
    limit = _limit(force_limit, params, model)
    if method == "auto":
        method = "exact" if (model == "linear" and limit is None) else "diffrax"
    if method == "exact" and (model != "linear" or limit is not None):
        raise ValueError(
            "`method='exact'` needs model='linear' and force_limit=None (saturation makes the "
            f"loop nonlinear); got model={model!r}, force_limit={force_limit!r}"
        )
    if controller.K.shape != (1, 4 + controller.n_i):
        raise ValueError(
            f"`controller.K` must have shape (1, {4 + controller.n_i}); got {controller.K.shape}"
        )
    W = scenario.sample(ts)
    ni = controller.n_i
    if model == "linear":
        lm = linear_model(params, include_rotor=include_rotor)
        A, B = lm.A, lm.B
        x0 = jnp.zeros(4, ts.dtype) if x0 is None else _f(x0)
        if x0.shape != (4,):
            raise ValueError(f"`x0` must have shape (4,) for model='linear'; got {x0.shape}")
        s0 = jnp.concatenate([x0, jnp.zeros(ni, ts.dtype)])
        if method == "exact":
            _check_uniform(ts)
            Acl, Bw = closed_loop_matrices(A, B[:, :1], B[:, 1:], controller)
            S = lsim(Acl, Bw, W, ts[1] - ts[0], x0=s0, hold="foh")
        else:
            from .._plant.simulate import integrate

            sig = SampledInput(ts, W, hold="foh")
            S = integrate(
                _linear_field, s0, ts, (A, B, controller, sig, limit),
                solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
            )  # fmt: skip
        X = S[:, :4]
        state = X
    else:
        from .._plant.simulate import integrate
        from .._plant.stepper import stepper_initial_state, stepper_mechanical

        z0 = stepper_initial_state(params) if x0 is None else _f(x0)
        if z0.shape != (7,):
            raise ValueError(f"`x0` must have shape (7,) for model='stepper'; got {z0.shape}")
        s0 = jnp.concatenate([z0, jnp.zeros(ni, ts.dtype)])
        sig = SampledInput(ts, W, hold="foh")
        S = integrate(
            _stepper_field, s0, ts, (params, controller, sig, limit),
            solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
        )  # fmt: skip
        state = S[:, :7]
        X = stepper_mechanical(state, params)
    XI = S[:, S.shape[1] - ni :] if ni else jnp.zeros((ts.shape[0], 0), ts.dtype)
    u = jax.vmap(lambda x, xi, w: _sat(controller(x + w[2:], xi, w[0]), limit))(X, XI, W)[:, 0]
    defl = X[:, 0] - X[:, 2]
    f_int = 4 * params.k * defl + 2 * params.c1 * (X[:, 1] - X[:, 3])
    return ClosedLoopResult(
        ts=ts, x=X, xi=XI, u=u, r=W[:, 0], d=W[:, 1], deflection=defl,
        interaction_force=f_int, state=state,
    )  # fmt: skip


def _check_uniform(ts):
    try:
        t = np.asarray(ts)
    except Exception:  # traced: trust the caller
        return
    dt = np.diff(t)
    if not np.allclose(dt, dt[0], rtol=1e-9, atol=0):
        raise ValueError(
            "`ts` must be uniformly spaced for method='exact'; got steps from "
            f"{dt.min():.6g} to {dt.max():.6g} s"
        )
