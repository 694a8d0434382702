r"""The LQR designed and tuned on an *identified* model, and its check on the drive.

The paper's pipeline is: identify the actuator from input/output data, then design the LQR
on the model. `identified_task(model)` is the PSO-LQR task of `docs/pso_lqr_task.md` on a
linear model from `seajax.ident` (a `StateSpaceModel`, or ARX/ARMAX through `to_ss()`),
whose states are its own, not the SEA's:

$$x_{k+1} = A x_k + B (u_k - u_0) + K e_k,\qquad y_k = y_0 + C x_k + D (u_k - u_0) + e_k .$$

**The control input** is one column of `B` (the motor force, N; `control`); any other
input is held at its operating point. The model must be strictly proper in it (that
column of `D` zero): the force of sample `k` is computed from the measurement of sample `k`.

**Regulator** (LQI, as `discretize_lqg`): the model augmented with the integrator
$\xi_{k+1} = \xi_k + \Delta t\,(y_{t,k} - r_k)$ of the tracked output `track`, weights on
the model's *outputs* (MATLAB's `lqry`), $Q = \mathrm{blkdiag}(C^T Q_y C,\ q_\xi)\,\Delta t$,
$R\,\Delta t$, `dlqr`. Parametrisations as the benchmark task's: `"paper"` ($Q_y = qI$,
$q_\xi = q$, $R = r \cdot$ `r_scale`, box $[1, 100]^2$) and `"log_diag"` ($\log_{10}$ of
$\mathrm{diag}\,Q_y$, $q_\xi$ and $R/$`r_scale`, box $[-2, 6]^{n_y + 2}$). With the four
states of the SEA as the outputs, `"paper"` is the benchmark's $Q = qI$.

**Estimator**: a Kalman filter (`dlqe`) on the identified noise model with a force
disturbance at the control input, process noise $[K\ B_u]$ with covariance
$\mathrm{blkdiag}(\Lambda, \sigma_F^2)$, sensor noise $\Lambda$ (the innovation
covariance; the correlation of the two is dropped). The innovation model alone gives a
filter of zero error covariance (its state is a function of past data), which could not
correct for what the record did not contain, above all the limb's load; the input
disturbance of standard deviation $\sigma_F$ (`load_std`, N) is the classical remedy.

**The controller** is a `DiscreteController` (one step for simulation, JSON and C header)
on the model augmented with a constant state $s = 1$ that carries the operating point:
$[x; s]$, $A_s = [[A, -B_u u_0], [0, 1]]$, $C_s = [C, y_0]$, the integrator on
$[c_t, y_{0,t}]$. The rest state $x_r$ (zero force, sensors reading zero: $C x + y_0 = 0$,
$(A - I) x = B_u u_0$ in least squares) is the estimate's start and the regulator's
origin, $u = -K_x(\hat x - x_r) - K_\xi \xi$ (the gain's $s$ column $-K_x x_r$), as the
benchmark task regulates about the SEA at rest: the operating point the identifier chose
(e.g. the record's mean when it detrends) changes nothing.

**The task cost** (the PSO's fitness) is that controller on its own design model (noise
free): a step `reference` (m) of the tracked output from rest, the force clipped at
`force_limit` with the controller's anti-windup, $J = \Delta t \sum_k (e_k^2 + w u_k^2)$ over
`horizon`. The model knows neither the limb nor the envelope: `verify_on_drive` runs the
tuned controller on the SEA it came from (the stepper drive with the patient, the task's
scenario and envelope) and compares it with Bryson's rule on the true model.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._control.closed_loop import ClosedLoopResult, simulate_closed_loop
from .._control.lqr import LQRResult, dlqr
from .._design.deploy import DiscreteController
from .._design.observer import dlqe
from .._design.safety import SafetyLimits, SafetyReport, safety_report
from .._params import SEAParams
from .._plant.discretize import c2d
from .._plant.linear import _matrices
from ..ident._statespace import StateSpaceModel
from .options import PSOOptions
from .pso import pso
from .safe import violation_names
from .stepper_task import StepperTask

__all__ = [
    "IdentifiedTask", "identified_task", "sensor_matrix", "STATE_NAMES", "ModelTuning",
    "tune_on_model", "DriveCheck", "verify_on_drive",
]

STATE_NAMES = ("x1", "v1", "x2", "v2")
"""The SEA's mechanical state, the names an identified model's outputs must use to be run
on the drive (carriage and output-plate positions, m, and velocities, m/s)."""

PARAMETRISATIONS = ("paper", "log_diag")


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def sensor_matrix(output_names) -> np.ndarray:
    """`(n_y, 4)`: which of the SEA's states `[x1, v1, x2, v2]` each output reads.

    Raises `ValueError` naming an output that is not one of `STATE_NAMES`."""
    rows = []
    for name in output_names:
        if name not in STATE_NAMES:
            raise ValueError(
                f"output {name!r} is not a state of the SEA; to run the controller on the "
                f"drive the model's outputs must be named among {list(STATE_NAMES)}"
            )
        rows.append(np.eye(4)[STATE_NAMES.index(name)])
    return np.asarray(rows)


class IdentifiedTask(eqx.Module):
    """The PSO-LQR task on an identified model (module doc); `fitness`/`fitness_batch` as
    the benchmark task's.

    **Fields:** `A` `(n, n)`, `B_u` `(n, 1)` (the control column), `C` `(n_y, n)`, `u0`
    (N), `y0` `(n_y,)` (the operating point), `x_rest` `(n,)` the rest state (zero force,
    sensors reading zero), `M` `(n, n_y)` the filter gain, `dt` (s),
    `reference` (m), `effort_weight`, `r_scale`, `force_limit` (N), `limits`
    (`SafetyLimits` exported with the controller), `sensors` (`(n_y, 4)` or `None`),
    static `track` (the tracked output), `n_samples`, `parametrisation`.
    """

    A: Float[Array, "n n"]
    B_u: Float[Array, "n 1"]
    C: Float[Array, "n_y n"]
    u0: Float[Array, ""]
    y0: Float[Array, " n_y"]
    x_rest: Float[Array, " n"]
    M: Float[Array, "n n_y"]
    dt: Float[Array, ""]
    reference: Float[Array, ""]
    effort_weight: Float[Array, ""]
    r_scale: Float[Array, ""]
    force_limit: Float[Array, ""]
    limits: SafetyLimits
    sensors: Float[Array, "n_y 4"] | None
    track: int = eqx.field(static=True)
    n_samples: int = eqx.field(static=True)
    parametrisation: str = eqx.field(static=True, default="paper")

    @property
    def n_x(self) -> int:
        return self.A.shape[0]

    @property
    def n_y(self) -> int:
        return self.C.shape[0]

    @property
    def n_dims(self) -> int:
        return 2 if self.parametrisation == "paper" else self.n_y + 2

    @property
    def bounds(self) -> tuple[Array, Array]:
        """`[1, 100]^2` (paper) or `[-2, 6]^(n_y + 2)` (log_diag)."""
        d = self.n_dims
        lo, hi = (1.0, 100.0) if self.parametrisation == "paper" else (-2.0, 6.0)
        return jnp.full(d, lo, self.A.dtype), jnp.full(d, hi, self.A.dtype)

    def with_parametrisation(self, parametrisation: str) -> IdentifiedTask:
        _check_parametrisation(parametrisation)
        return dataclasses.replace(self, parametrisation=parametrisation)

    def weights(self, p: Float[Array, " n_dims"]) -> tuple[Array, Array]:
        """`(Q, R)` of the augmented design `[x; xi]` for particle `p` (before `dt`)."""
        p = jnp.asarray(p, self.A.dtype)
        if self.parametrisation == "paper":
            qy, qi, r = jnp.full(self.n_y, p[0]), p[0], p[1]
        else:
            w = 10.0**p
            qy, qi, r = w[: self.n_y], w[self.n_y], w[self.n_y + 1]
        Q = jnp.zeros((self.n_x + 1, self.n_x + 1), self.A.dtype)
        Q = Q.at[: self.n_x, : self.n_x].set(self.C.T @ (qy[:, None] * self.C))
        Q = Q.at[self.n_x, self.n_x].set(qi)
        return Q, jnp.reshape(r * self.r_scale, (1, 1))

    def gain(self, p: Float[Array, " n_dims"]) -> LQRResult:
        """The discrete LQI of particle `p` on the model (`dlqr`, flagged, never raising)."""
        Q, R = self.weights(p)
        n, dt = self.n_x, self.dt
        Aa = jnp.block([[self.A, jnp.zeros((n, 1), self.A.dtype)],
                        [dt * self.C[self.track][None], jnp.ones((1, 1), self.A.dtype)]])
        Ba = jnp.concatenate([self.B_u, jnp.zeros((1, 1), self.A.dtype)])
        return dlqr(Aa, Ba, Q * dt, R * dt, throw=False)  # fmt: skip

    def controller(self, K: Float[Array, "1 n_plus_1"]) -> DiscreteController:
        """The deployable controller of gain `K` `(1, n + 1)` (module doc: the model with
        the constant state of the operating point)."""
        n, dt = self.n_x, self.A.dtype
        z = jnp.zeros((1, n), dt)
        Ad = jnp.block([[self.A, -self.B_u * self.u0], [z, jnp.ones((1, 1), dt)]])
        Bd = jnp.concatenate([self.B_u, jnp.zeros((1, 1), dt)])
        Cs = jnp.concatenate([self.C, self.y0[:, None]], axis=1)
        Ms = jnp.concatenate([self.M, jnp.zeros((1, self.n_y), dt)])
        Ci = jnp.concatenate([self.C[self.track], self.y0[self.track][None]])[None]
        # the rest state is the regulator's origin, as the benchmark task's (the model's
        # operating point is immaterial)
        Ks = jnp.concatenate([K[:, :n], -(K[:, :n] @ self.x_rest)[:, None], K[:, n:]], axis=1)
        return DiscreteController(
            dt=self.dt, Ad=Ad, Bd=Bd, C=Cs, M=Ms, K=Ks, k_r=jnp.zeros(1, dt), C_int=Ci,
            u_max=self.force_limit, limits=self.limits,
            xhat0=jnp.concatenate([self.x_rest, jnp.ones(1, dt)]), sensors=self.sensors,
        )  # fmt: skip

    def simulate(self, K: Float[Array, "1 n_plus_1"]) -> tuple[Array, Array]:
        """The controller of `K` on its own design model (noise free), the step from rest:
        `(y_t, u)` on the task's samples (m, N)."""
        ctrl = self.controller(K)
        r = self.reference

        def step(carry, _):
            xp, c = carry
            y = ctrl.C @ xp
            c_n, u, _v = ctrl.step(c, y, r)
            return (ctrl.Ad @ xp + ctrl.Bd[:, 0] * u, c_n), (y[self.track], u)

        x0 = ctrl.initial_state()[: ctrl.n_x]
        _, (yt, u) = jax.lax.scan(step, (x0, ctrl.init()), None, length=self.n_samples)
        return yt, u

    def cost(self, K: Float[Array, "1 n_plus_1"]) -> Float[Array, ""]:
        """The task cost of gain `K` on the model, `dt (sum e^2 + w sum u^2)`, m^2 s."""
        yt, u = self.simulate(K)
        J = self.dt * (jnp.sum((yt - self.reference) ** 2) + self.effort_weight * jnp.sum(u**2))
        return jnp.where(jnp.isfinite(J), J, jnp.inf)

    def fitness(self, p: Float[Array, " n_dims"]) -> Float[Array, ""]:
        """The cost of particle `p`; `+inf` for a failed design (no stabilising DARE
        solution, a non-finite gain or cost)."""
        lq = self.gain(p)
        ok = lq.ok & jnp.all(jnp.isfinite(lq.K))
        K = jnp.where(ok, lq.K, 0.0)
        return jnp.where(ok, self.cost(K), jnp.inf)

    def fitness_batch(self, P: Float[Array, "particles n_dims"]) -> Float[Array, " particles"]:
        """`fitness` of every particle (a `vmap`: the same numbers)."""
        return jax.vmap(self.fitness)(P)

    # -- the loop on a known plant -----------------------------------------------------
    def plant_loop(self, K: Float[Array, "1 n_plus_1"], params, *, ground_stiffness=0.0):
        """`(A_cl, b_r, c_y, dt)`: the sampled loop of the controller (without its
        operating point) on the SEA's linear model with the rotor (`params`, e.g. a
        patient's `load`), held force (ZOH), for the envelope's bandwidth and stability."""
        A, B = _matrices(params, True)
        A = A.at[3, 2].add(-ground_stiffness / params.m_out)
        Ap, Bp, _ = c2d(A, B[:, :1], self.dt)
        S = jnp.asarray(self.sensors, A.dtype)
        n, Kx, Ki = self.n_x, K[:, : self.n_x], K[:, self.n_x :]
        # controller states [xhat; xi], plant x; xp = xhat + M (S x - C xhat)
        I_n = jnp.eye(n, dtype=A.dtype)
        F = I_n - self.M @ self.C  # xp = F xhat + M S x
        u_x, u_h, u_i = -Kx @ self.M @ S, -Kx @ F, -Ki  # u = u_x x + u_h xhat + u_i xi
        top = jnp.concatenate([Ap + Bp @ u_x, Bp @ u_h, Bp @ u_i], axis=1)
        mid = jnp.concatenate([self.A @ self.M @ S + self.B_u @ u_x,
                               self.A @ F + self.B_u @ u_h, self.B_u @ u_i], axis=1)  # fmt: skip
        ct = self.C[self.track]
        bot = jnp.concatenate([self.dt * (ct @ self.M @ S)[None], self.dt * (ct @ F)[None],
                               jnp.ones((1, 1), A.dtype)], axis=1)  # fmt: skip
        A_cl = jnp.concatenate([top, mid, bot])
        b_r = jnp.zeros(A_cl.shape[0], A.dtype).at[-1].set(-self.dt)
        c_y = jnp.zeros(A_cl.shape[0], A.dtype).at[2].set(1.0)
        return A_cl, b_r, c_y, float(self.dt)


def _check_parametrisation(parametrisation):
    if parametrisation not in PARAMETRISATIONS:
        raise ValueError(
            f"`parametrisation` must be one of {PARAMETRISATIONS}; got {parametrisation!r}"
        )


def _index(names, which, what: str) -> int:
    if isinstance(which, str):
        if which not in names:
            raise ValueError(f"`{what}` {which!r} is not among the model's {what}s {list(names)}")
        return list(names).index(which)
    if isinstance(which, bool) or not isinstance(which, (int, np.integer)) or not (
        0 <= which < len(names)
    ):
        raise ValueError(f"`{what}` must be a name or an index in [0, {len(names)}); got {which!r}")
    return int(which)


def identified_task(
    model,
    *,
    control=0,
    track=None,
    input_names=(),
    output_names=(),
    reference: float = 0.02,
    horizon: float = 1.0,
    effort_weight: float = 1e-9,
    r_scale: float = 1e-6,
    force_limit: float = float("inf"),
    load_std: float = 1.0,
    limits: SafetyLimits | None = None,
    params: SEAParams | None = None,
    sensors="auto",
    parametrisation: str = "paper",
) -> IdentifiedTask:
    """The PSO-LQR task on the identified linear `model` (module doc).

    **Arguments:** `model` (a `StateSpaceModel`, or a model with `to_ss()`: ARX, ARMAX);
    `control`: the control input (name or index; default the first); `track`: the output
    the reference is for (name or index; default `"x2"` when the outputs are named so,
    else the first); `input_names`, `output_names`: the model's signals (from the model
    file; default `u0, u1, ...`, `y0, y1, ...`); `reference` (m, in the tracked output's
    units), `horizon` (s), `effort_weight`, `r_scale` as the benchmark task's;
    `force_limit` (N) where the controller clips its force; `load_std` (N) of the
    estimator's input disturbance; `limits` exported with the controller (default
    `SafetyLimits()`), resolved against `params` (the drive, default `SEAParams()`);
    `sensors`: `"auto"` (from the output names when they are states of the SEA, else
    `None`: no drive to run on), `None`, or an `(n_y, 4)` array; `parametrisation`
    `"paper"` or `"log_diag"`.

    **Raises** `ValueError` naming the argument: not a linear model, a bad input/output
    name or index, a control input that feeds through (`D` column non-zero), a bad
    number; `RuntimeError` when no Kalman filter exists for the model (not detectable).
    """
    if not hasattr(model, "to_ss"):
        raise ValueError(
            f"`model` must be a linear identified model (StateSpaceModel, ARX, ARMAX); got "
            f"{type(model).__name__}: only linear models carry to an LQR design"
        )
    ss: StateSpaceModel = model.to_ss()
    n_u, n_y = ss.B.shape[1], ss.C.shape[0]
    input_names = tuple(input_names) or tuple(f"u{i}" for i in range(n_u))
    output_names = tuple(output_names) or tuple(f"y{i}" for i in range(n_y))
    if len(input_names) != n_u or len(output_names) != n_y:
        raise ValueError(
            f"the model has {n_u} inputs and {n_y} outputs; got names {list(input_names)} "
            f"and {list(output_names)}"
        )
    iu = _index(input_names, control, "control")
    if track is None:
        track = "x2" if "x2" in output_names else 0
    it = _index(output_names, track, "track")
    if np.any(np.asarray(ss.D)[:, iu] != 0):
        raise ValueError(
            f"the model feeds the control input {input_names[iu]!r} straight through (D "
            "non-zero): a sampled controller needs a strictly proper model (identify with "
            "an input delay nk >= 1)"
        )
    _check_parametrisation(parametrisation)
    for name, v, lo in (("reference", reference, None), ("horizon", horizon, 0.0),
                        ("effort_weight", effort_weight, -1.0), ("r_scale", r_scale, 0.0),
                        ("load_std", load_std, -1.0)):  # fmt: skip
        if not np.isfinite(v) or (lo is not None and not v > lo) or (name == "reference"
                                                                    and v == 0):  # fmt: skip
            raise ValueError(f"`{name}` must be a finite number in range; got {v!r}")
    if not (force_limit > 0):
        raise ValueError(f"`force_limit` must be > 0 N (inf for none); got {force_limit!r}")
    if isinstance(sensors, str):
        if sensors != "auto":
            raise ValueError(
                f"`sensors` must be 'auto', None or an (n_y, 4) array; got {sensors!r}"
            )
        sensors = (sensor_matrix(output_names)
                   if all(n in STATE_NAMES for n in output_names) else None)  # fmt: skip
    if sensors is not None:
        sensors = _f(sensors)
        if sensors.shape != (n_y, 4):
            raise ValueError(f"`sensors` must have shape ({n_y}, 4); got {sensors.shape}")
    A, B_u, C = ss.A, ss.B[:, iu : iu + 1], ss.C
    G = jnp.concatenate([ss.K, B_u], axis=1)
    Lam = 0.5 * (ss.noise_cov + ss.noise_cov.T)
    if not float(jnp.trace(Lam)) > 0:
        raise ValueError(
            "the model's innovation covariance `noise_cov` is zero: the Kalman filter needs "
            "the identified noise model (identify gives it for ss, ARX and ARMAX)"
        )
    Lam = Lam + 1e-12 * jnp.trace(Lam) / n_y * jnp.eye(n_y, dtype=A.dtype)
    QN = jax.scipy.linalg.block_diag(Lam, jnp.eye(1, dtype=A.dtype) * load_std**2)
    est = dlqe(A, G, C, QN, Lam, throw=False)
    if not bool(np.asarray(est.solution.ok)):
        raise RuntimeError(
            "no Kalman filter for the identified model (the filter's DARE failed: is the "
            "model detectable from its outputs?)"
        )
    dt = float(ss.dt)
    u0, y0 = _f(ss.u0[iu]), _f(ss.y0)
    # the rest state: zero force, sensors reading zero, in least squares
    Mr = jnp.concatenate([C, A - jnp.eye(A.shape[0], dtype=A.dtype)])
    x_rest = jnp.linalg.lstsq(Mr, jnp.concatenate([-y0, B_u[:, 0] * u0]))[0]
    return IdentifiedTask(
        A=A, B_u=B_u, C=C, u0=u0, y0=y0, x_rest=x_rest, M=est.M, dt=_f(dt),
        reference=_f(reference), effort_weight=_f(effort_weight), r_scale=_f(r_scale),
        force_limit=_f(force_limit),
        limits=(SafetyLimits() if limits is None else limits).resolve(
            SEAParams() if params is None else params),
        sensors=sensors, track=it, n_samples=int(round(horizon / dt)) + 1,
        parametrisation=parametrisation,
    )  # fmt: skip


class ModelTuning(eqx.Module):
    """The result of `tune_on_model`: `position` (the best particle), `K` `(1, n + 1)`,
    `Q`, `R` (of the augmented design, before `dt`), `cost` (the task cost on the model,
    m^2 s; `inf`: no stabilising design found), `controller` (the `DiscreteController`),
    `evaluations`, `run_s` (s, compile included), `history` (best fitness per iteration)."""

    position: Float[Array, " n_dims"]
    K: Float[Array, "1 n_s"]
    Q: Float[Array, "n_s n_s"]
    R: Float[Array, "1 1"]
    cost: float = eqx.field(static=True)
    controller: DiscreteController | None = None
    evaluations: int = eqx.field(static=True, default=0)
    run_s: float = eqx.field(static=True, default=0.0)
    history: Float[Array, " iters"] | None = None


def tune_on_model(task: IdentifiedTask, *, key, options: PSOOptions | None = None,
                  **option_keywords) -> ModelTuning:  # fmt: skip
    """The PSO over the weights of `task` (the identified model), as `pso` (its `options`
    or their keywords; `vectorized` is set). Returns a `ModelTuning`."""
    t0 = time.perf_counter()
    opts = PSOOptions() if options is None else options
    res = pso(task.fitness_batch, *task.bounds, key=key, options=opts,
              **dict(option_keywords, vectorized=True))  # fmt: skip
    p = res.best_position
    lq = task.gain(p)
    Q, R = task.weights(p)
    cost = float(res.best_fitness)
    return ModelTuning(
        position=p, K=lq.K, Q=Q, R=R, cost=cost,
        controller=task.controller(lq.K) if np.isfinite(cost) else None,
        evaluations=int(res.n_evaluations), run_s=time.perf_counter() - t0,
        history=res.history,
    )  # fmt: skip


class DriveCheck(eqx.Module):
    """`verify_on_drive`: `cost` (the task cost on the drive, m^2 s), `ise` (its ISE part,
    m^2 s), `report` (`SafetyReport`: the envelope, bandwidth and stability of the sampled
    loop on the drive's linearisation with the patient), `safe`, `violations`, `run`
    (the `ClosedLoopResult`)."""

    cost: float = eqx.field(static=True)
    ise: float = eqx.field(static=True)
    report: SafetyReport
    safe: bool = eqx.field(static=True)
    violations: tuple = eqx.field(static=True)
    run: ClosedLoopResult


def verify_on_drive(task: IdentifiedTask, K, drive: StepperTask) -> DriveCheck:
    """Run the controller of gain `K`, designed on the identified model, on the SEA it
    came from: `drive` (a `pso_lqr_task(plant="stepper")`: the stepper drive in torque
    mode, its patient, scenario, force limit and envelope). The sensors read the drive's
    mechanical state (`task.sensors`); the sample time must be the drive task's."""
    if task.sensors is None:
        raise ValueError(
            "the model's outputs are not states of the SEA (named among "
            f"{list(STATE_NAMES)}): there is no drive to run its controller on"
        )
    if not np.isclose(float(task.dt), float(drive.design.dt)):
        raise ValueError(
            f"the model's sample time {float(task.dt)} s differs from the drive task's "
            f"{float(drive.design.dt)} s: identify at the controller's sample time"
        )
    K = jnp.asarray(K, task.A.dtype)
    ctrl = task.controller(K)
    run = simulate_closed_loop(
        drive.params, ctrl, drive.scenario, drive.ts, model="stepper", method="rk4",
        force_limit=drive.force_limit, patient=drive.patient, substeps=drive.substeps,
    )  # fmt: skip
    cost = float(drive.cost_of(run))
    ise = float(drive.design.dt * jnp.sum(run.error**2))
    loop = task.plant_loop(K, drive.patient.load(drive.params),
                           ground_stiffness=drive.patient.reflected_stiffness)  # fmt: skip
    rep = safety_report(run, drive.params, limits=drive.limits, u_command=run.u_command,
                        closed_loop=loop)  # fmt: skip
    finite = np.isfinite(cost)
    viol = tuple(violation_names(rep.margins)) if finite else ("blew up",)
    return DriveCheck(cost=cost if finite else float("inf"), ise=ise, report=rep,
                      safe=bool(finite and not viol), violations=viol, run=run)  # fmt: skip

