r"""A deployable discrete-time LQG controller for the SEA: design, simulate, export.

Design at a sample time $\Delta t$ (ZOH, `seajax.c2d`) on the torque-mode linearisation:

- regulator: `dlqr` on $x_{k+1} = A_d x_k + B_d u_k$ augmented with the integrator
  $\xi_{k+1} = \xi_k + \Delta t\,(C_i \hat x_{k|k} - r_k)$ (the same forward-Euler
  integrator the step function runs), weights $Q\Delta t$, $R\Delta t$ (the rectangle
  rule of the continuous cost, so the gains tend to the continuous ones as
  $\Delta t \to 0$); or reference feed-forward, $k_r = N_u + K N_x$ (paper_notes.md item 16);
- estimator: `dlqe` with the process noise discretised exactly (Van Loan,
  $Q_d = \int_0^{\Delta t} e^{As} G Q_N G^T e^{A^T s} ds$) and $R_d = R_N/\Delta t$.

The controller step (one sample, what `DiscreteController.step`, the JSON and the C
header all implement, identically):

$$\hat x_{k|k} = \hat x_{k|k-1} + M(y_k - C\hat x_{k|k-1}),\quad
  v_k = -K[\hat x_{k|k};\ \xi_k] + k_r r_k,\quad u_k = \mathrm{clip}(v_k, \pm u_{max})$$
$$\xi_{k+1} = \xi_k + \Delta t\,(C_i\hat x_{k|k} - r_k)\ \text{(frozen while } |v_k| > u_{max}),
  \hat x_{k+1|k} = A_d \hat x_{k|k} + B_d u_k .$$

`DiscreteController` is a discrete controller of the closed-loop engine (state
`[xhat_{k|k-1}; xi]`, sensors $y_k = C x(t_k) + v_k$); `discrete_closed_loop` runs it
there (`simulate_closed_loop`) against (a) its own discrete design model ("seajax's own
discrete closed loop"), (b) the continuous linear plant between samples (sample and
hold; diffrax, or the exact recurrence at a finer rate), (c) the stepper plant in torque
mode (diffrax). `export_json` (atomic) and `seajax._design.c_export.export_c_header` write
it out.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import expm
from jaxtyping import Array, Float

from .._control.closed_loop import ClosedLoopResult, simulate_closed_loop
from .._control.controller import TRACKED_OUTPUT, AbstractDiscreteController
from .._control.lqr import LQRResult, dlqr, reference_feedforward
from .._control.scenario import Scenario
from .._io import atomic_write_text
from .._params import SEAParams
from .._plant.discretize import c2d
from .._plant.linear import linear_model, output_matrices
from .._plant.stepper import stall_force
from .observer import DEFAULT_PROCESS_NOISE, DEFAULT_SENSOR_NOISE, LQEResult, dlqe
from .safety import SafetyLimits

__all__ = [
    "DiscreteController",
    "discretize_lqg",
    "DiscreteLoopResult",
    "discrete_closed_loop",
    "controller_to_dict",
    "controller_from_dict",
    "export_json",
    "load_json",
    "FORMAT",
]

FORMAT = "seajax.discrete_lqg/1"
_LIMIT_NAMES = ("max_interaction_force", "max_deflection", "min_bandwidth", "max_bandwidth",
                "stroke_min",
                "stroke_max", "max_speed", "max_force", "max_voltage")  # fmt: skip


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


class DiscreteController(AbstractDiscreteController):
    r"""A discrete LQG controller ready to deploy (module doc for the step equations).

    A discrete controller of the closed-loop engine: state `[xhat (n_x); xi (n_i)]`,
    sensors $y = C_s x + v$ (`n_v = n_y`), `step` once per `dt`.

    **Fields:** `dt` (s), `Ad` `(n_x, n_x)`, `Bd` `(n_x, 1)` (the design model, ZOH), `C`
    `(n_y, n_x)` its sensors (m), `M` `(n_x, n_y)` measurement-update gain, `K`
    `(1, n_x + n_i)` (N/m, N s/m, N/(m s) for the physical model), `k_r` `(1,)` (N/m),
    `C_int` `(n_i, n_x)`, `u_max` (N, force limit), `limits` (resolved `SafetyLimits`),
    `regulator`/`estimator` (the designs, or `None` after a JSON round trip), `xhat0`
    `(n_x,)` the estimate at rest (default zero), `sensors` `(n_y, 4)`: what the sensors
    read of the SEA's mechanical state `[x1, v1, x2, v2]` (default `C`, for a design
    model in those coordinates: `n_x = 4`; an identified model has states of its own,
    `seajax.identified_task`).
    """

    dt: Float[Array, ""]
    Ad: Float[Array, "4 4"]
    Bd: Float[Array, "4 1"]
    C: Float[Array, "n_y 4"]
    M: Float[Array, "4 n_y"]
    K: Float[Array, "1 n_s"]
    k_r: Float[Array, " 1"]
    C_int: Float[Array, "n_i 4"]
    u_max: Float[Array, ""]
    limits: SafetyLimits
    regulator: LQRResult | None = None
    estimator: LQEResult | None = None
    xhat0: Float[Array, " n_x"] | None = None
    sensors: Float[Array, "n_y 4"] | None = None

    def __check_init__(self):
        n = self.Ad.shape[0]
        shapes = {"Bd": (n, 1), "C": (self.C.shape[0], n), "M": (n, self.C.shape[0]),
                  "K": (1, n + self.C_int.shape[0]), "C_int": (self.C_int.shape[0], n)}
        if self.xhat0 is not None:
            shapes["xhat0"] = (n,)
        if self.sensors is not None:
            shapes["sensors"] = (self.C.shape[0], 4)
        for name, shape in shapes.items():
            got = jnp.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"`DiscreteController.{name}` must have shape {shape} for "
                                 f"n_x = {n}; got {got}")

    @property
    def n_x(self) -> int:
        return self.Ad.shape[0]

    @property
    def n_i(self) -> int:
        return self.C_int.shape[0]

    @property
    def n_y(self) -> int:
        return self.C.shape[0]

    @property
    def n_v(self) -> int:
        return self.C.shape[0]

    def initial_state(self, xhat0: Float[Array, " n_x"] | None = None) -> Float[Array, " n_c"]:
        """Controller state `[xhat (n_x), xi (n_i)]`, estimate `xhat0` (default the
        field `xhat0`, else zero)."""
        if xhat0 is None:
            xhat0 = self.xhat0
        xh = jnp.zeros(self.n_x, self.Ad.dtype) if xhat0 is None else _f(xhat0)
        return jnp.concatenate([xh, jnp.zeros(self.n_i, self.Ad.dtype)])

    def init(self, xhat0: Float[Array, " n_x"] | None = None) -> Float[Array, " n_c"]:
        """`initial_state(xhat0)`."""
        return self.initial_state(xhat0)

    def measure(self, x, v):
        """The sensors at a sample: $y = C_s x + v$, m (`C_s` = `sensors`, default `C`)."""
        return (self.C if self.sensors is None else self.sensors) @ x + v

    def integrator(self, c):
        return c[self.n_x:]

    def step(self, state, y, r):
        """One sample: `(state, y (m), r (m)) -> (new state, u (N), v (N, before saturation))`."""
        xh, xi = state[:self.n_x], state[self.n_x:]
        xp = xh + self.M @ (y - self.C @ xh)
        v = -self.K @ jnp.concatenate([xp, xi]) + self.k_r * r
        u = jnp.clip(v, -self.u_max, self.u_max)
        sat = jnp.abs(v[0]) > self.u_max
        xi_n = xi + jnp.where(sat, 0.0, self.dt * (self.C_int @ xp - r))
        xh_n = self.Ad @ xp + self.Bd @ u
        return jnp.concatenate([xh_n, xi_n]), u[0], v[0]


def _noise_discretisation(A, GQG, dt):
    n = A.shape[0]
    Mv = jnp.block([[-A, GQG], [jnp.zeros((n, n), A.dtype), A.T]]) * dt
    F = expm(Mv)
    Qd = F[n:, n:].T @ F[:n, n:]
    return 0.5 * (Qd + Qd.T)


def discretize_lqg(
    params: SEAParams,
    Q: Float[Array, "n_s n_s"],
    R: Float[Array, "1 1"],
    *,
    dt: float,
    QN: Float[Array, "2 2"] | None = None,
    RN: Float[Array, "n_y n_y"] | None = None,
    sensors: str = "deflection",
    tracking: str = "integral",
    include_rotor: bool = True,
    force_limit: float | str = "stall",
    limits: SafetyLimits | None = None,
    throw: bool = True,
) -> DiscreteController:
    r"""Design the deployable discrete LQG (module doc) at sample time `dt` (s).

    `Q` `(5, 5)` for `tracking="integral"` (state `[x1, v1, x2, v2, xi]`), `(4, 4)` for
    `"feedforward"`; `R` `(1, 1)`; `QN` (N^2 s), `RN` (m^2 s) continuous intensities as
    in `sea_lqg` (defaults `DEFAULT_PROCESS_NOISE`, `DEFAULT_SENSOR_NOISE`).
    `force_limit`: N or `"stall"` (`stall_force(params)`). `limits`: the safety envelope
    to export (default `SafetyLimits()`, resolved against `params`).
    """
    dt_f = float(dt)
    if not dt_f > 0:
        raise ValueError(f"`dt` must be > 0 s; got {dt!r}")
    if tracking not in ("integral", "feedforward"):
        raise ValueError(f"`tracking` must be 'integral' or 'feedforward'; got {tracking!r}")
    C, _ = output_matrices(sensors)
    lm = linear_model(params, include_rotor=include_rotor)
    A, Bu = lm.A, lm.B_control
    Ad, Bd, _ = c2d(A, Bu, dt_f)
    Ci = jnp.asarray(TRACKED_OUTPUT, A.dtype)
    Q = _f(Q)
    R = jnp.atleast_2d(_f(R))
    if tracking == "integral":
        if Q.shape != (5, 5):
            raise ValueError(f"`Q` must have shape (5, 5) for tracking='integral'; got {Q.shape}")
        Aa = jnp.block([[Ad, jnp.zeros((4, 1), A.dtype)], [dt_f * Ci, jnp.eye(1, dtype=A.dtype)]])
        Ba = jnp.concatenate([Bd, jnp.zeros((1, 1), A.dtype)], axis=0)
        reg = dlqr(Aa, Ba, Q * dt_f, R * dt_f, throw=throw)
        k_r = jnp.zeros(1, A.dtype)
        C_int = Ci
    else:
        if Q.shape != (4, 4):
            raise ValueError(
                f"`Q` must have shape (4, 4) for tracking='feedforward'; got {Q.shape}"
            )
        reg = dlqr(Ad, Bd, Q * dt_f, R * dt_f, throw=throw)
        Nx, Nu = reference_feedforward(Ad, Bd, Ci, discrete=True)
        k_r = (Nu + reg.K @ Nx)[:, 0]
        C_int = jnp.zeros((0, 4), A.dtype)
    QN = jnp.diag(_f(DEFAULT_PROCESS_NOISE)) if QN is None else jnp.atleast_2d(_f(QN))
    if RN is None:
        if sensors != "deflection":
            raise ValueError(
                f"`RN` is required for sensors={sensors!r} (defaults exist for 'deflection')"
            )
        RN = jnp.diag(_f(DEFAULT_SENSOR_NOISE))
    RN = jnp.atleast_2d(_f(RN))
    G = lm.B
    if QN.shape != (G.shape[1], G.shape[1]):
        raise ValueError(f"`QN` must have shape (2, 2); got {QN.shape}")
    Qd = _noise_discretisation(A, G @ QN @ G.T, dt_f)
    est = dlqe(Ad, jnp.eye(4, dtype=A.dtype), C, Qd, RN / dt_f, throw=throw)
    if isinstance(force_limit, str):
        if force_limit != "stall":
            raise ValueError(f"`force_limit` must be a number or 'stall'; got {force_limit!r}")
        u_max = stall_force(params)
    else:
        u_max = _f(force_limit)
    lim = (SafetyLimits() if limits is None else limits).resolve(params)
    return DiscreteController(
        dt=_f(dt_f), Ad=Ad, Bd=Bd, C=C, M=est.M, K=reg.K, k_r=k_r, C_int=C_int,
        u_max=_f(u_max), limits=lim, regulator=reg, estimator=est,
    )  # fmt: skip


class DiscreteLoopResult(eqx.Module):
    """`discrete_closed_loop` output, on the sample grid: `loop` (a `ClosedLoopResult`:
    plant state, held force `u`, reference, load), controller states `xc` `(n+1, 4+n_i)`,
    the command before saturation `u_command` (N) and the measurements `y` (m)."""

    loop: ClosedLoopResult
    xc: Float[Array, "times n_c"]  # [xhat (m, m/s), xi (m s)] before each step
    u_command: Float[Array, " times"]  # N
    y: Float[Array, "times n_y"]  # m


def discrete_closed_loop(
    params: SEAParams,
    controller: DiscreteController,
    scenario: Scenario,
    n_steps: int,
    *,
    model: str = "design",
    method: str = "diffrax",
    substeps: int = 20,
    include_rotor: bool = True,
    x0: Float[Array, " n_state"] | None = None,
    sensor_noise: Float[Array, "times n_y"] | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-13,
) -> DiscreteLoopResult:
    r"""Run the discrete controller for `n_steps` samples, $t_k = k\,\Delta t$.

    - `model="design"`: seajax's own discrete loop, the exact ZOH recurrence of the linear
      plant `linear_model(params, include_rotor)` with `u` and the load held over each
      sample ($F_{load}$ sampled at $t_k$).
    - `model="linear"`: the continuous linear plant between samples with `u` held and the
      true continuous load $F_{load}(t)$: `method="diffrax"` (the one adapter, per sample)
      or `"exact"` (ZOH recurrence at the finer step $\Delta t$/`substeps`, load sampled
      there).
    - `model="stepper"`: the stepper plant in torque mode between samples (diffrax).

    Measurements $y_k = C x_k + v_k$ (`sensor_noise` `(n_steps+1, n_y)`, m; the
    scenario's noise is not used). Runs `simulate_closed_loop` (`"design"` is its exact
    path with one sub-step). Returns a `DiscreteLoopResult` on the samples (the last
    sample's `u` is computed but not applied).
    """
    if model not in ("design", "linear", "stepper"):
        raise ValueError(f"`model` must be 'design', 'linear' or 'stepper'; got {model!r}")
    if method not in ("diffrax", "exact"):
        raise ValueError(f"`method` must be 'diffrax' or 'exact'; got {method!r}")
    if not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"`n_steps` must be a positive int; got {n_steps!r}")
    if not isinstance(substeps, int | np.integer) or substeps < 1:
        raise ValueError(f"`substeps` must be a positive int; got {substeps!r}")
    if model == "stepper" and method == "exact":
        raise ValueError("`method='exact'` needs model='linear' or 'design'")
    if model == "design":
        model, method, substeps = "linear", "exact", 1
    res = simulate_closed_loop(
        params, controller, dataclasses.replace(scenario, noise=None),
        jnp.arange(n_steps + 1) * controller.dt, model=model, method=method,
        substeps=int(substeps), include_rotor=include_rotor, x0=x0, sensor_noise=sensor_noise,
        rtol=rtol, atol=atol,
    )  # fmt: skip
    return DiscreteLoopResult(loop=res, xc=res.xc, u_command=res.u_command, y=res.measured)


# --------------------------------------------------------------------------------------
# export
# --------------------------------------------------------------------------------------


def _tolist(x):
    return np.asarray(x, dtype=float).tolist()


def controller_to_dict(
    controller: DiscreteController, *, metadata: dict | None = None, sensor_names=None
) -> dict:
    """The controller as a JSON-able dict (format `FORMAT`; SI units, row-major matrices;
    `sensor_names` label the measurements, default from the sensor set)."""
    lim = controller.limits
    physical = controller.sensors is None and controller.n_x == 4
    return {
        "format": FORMAT,
        "description": (
            "Discrete LQG for the seajax SEA. Per sample: xp = xhat + M (y - C xhat); "
            "v = -K [xp; xi] + k_r r; u = clip(v, -u_max, u_max); if |v| <= u_max: "
            "xi += dt (C_int xp - r); xhat = Ad xp + Bd u."
        ),
        "units": {
            "dt": "s",
            "y": "m",
            "r": "m",
            "u": "N",
            "xhat": "[m, m/s, m, m/s]" if physical else "the design model's own states",
            "xi": "m s",
        },  # fmt: skip
        "state_names": ["x1", "v1", "x2", "v2"] if physical
        else [f"s{i}" for i in range(controller.n_x)],
        "sensor_names": list(sensor_names) if sensor_names is not None
        else ["x1 (motor encoder)", "x1 - x2 (spring deflection)"]
        if controller.n_y == 2 and physical
        else [f"y{i}" for i in range(controller.n_y)],
        "anti_windup": "integrator frozen while the command saturates",
        "n_x": controller.n_x,
        "xhat0": _tolist(controller.initial_state()[: controller.n_x]),
        "sensors": None if controller.sensors is None else _tolist(controller.sensors),
        "n_y": controller.n_y,
        "n_i": controller.n_i,
        "dt": float(controller.dt),
        "Ad": _tolist(controller.Ad),
        "Bd": _tolist(controller.Bd),
        "C": _tolist(controller.C),
        "M": _tolist(controller.M),
        "K": _tolist(controller.K),
        "k_r": _tolist(controller.k_r),
        "C_int": _tolist(controller.C_int),
        "u_max": float(controller.u_max),
        "limits": {n: float(np.asarray(getattr(lim, n))) for n in _LIMIT_NAMES},
        "metadata": {} if metadata is None else metadata,
    }


def controller_from_dict(data: dict) -> DiscreteController:
    """Rebuild a `DiscreteController` from `controller_to_dict` output."""
    if data.get("format") != FORMAT:
        raise ValueError(f"`data['format']` must be {FORMAT!r}; got {data.get('format')!r}")
    a = lambda k: _f(np.asarray(data[k], dtype=float))  # noqa: E731
    ni, nx = int(data["n_i"]), int(data.get("n_x", 4))
    C_int = a("C_int").reshape(ni, nx)
    opt = lambda k: None if data.get(k) is None else a(k)  # noqa: E731
    return DiscreteController(
        dt=_f(data["dt"]), Ad=a("Ad").reshape(nx, nx), Bd=a("Bd").reshape(nx, 1), C=a("C"),
        M=a("M"), K=a("K").reshape(1, nx + ni), k_r=a("k_r").reshape(1), C_int=C_int,
        u_max=_f(data["u_max"]), limits=SafetyLimits(**data["limits"]), xhat0=opt("xhat0"),
        sensors=opt("sensors"),
    )  # fmt: skip


def export_json(
    controller: DiscreteController, path, *, metadata: dict | None = None, sensor_names=None
) -> Path:
    """Write the controller as JSON atomically (temporary file in the same folder, fsync,
    `os.replace`), so a reader never sees a half-written file. Returns the path."""
    text = json.dumps(
        controller_to_dict(controller, metadata=metadata, sensor_names=sensor_names), indent=2
    )
    return atomic_write_text(Path(path), text + "\n")


def load_json(path) -> DiscreteController:
    """Read a controller written by `export_json`."""
    return controller_from_dict(json.loads(Path(path).read_text()))
