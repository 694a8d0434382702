r"""Kalman filters and LQG control of the SEA from the sensors a test bench really has.

Only the motor encoder ($x_1 = \rho\theta$) and the spring deflection ($x_1 - x_2$) are
measured (`output_matrices("deflection")`); the velocities are estimated. The Kalman
gain (`lqe`, python-control's convention) solves the dual CARE with `seajax.care`:

$$A P + P A^T - (P C^T + G N) R_N^{-1} (C P + N^T G^T) + G Q_N G^T = 0,\qquad
  L = (P C^T + G N) R_N^{-1}$$

and the LQG controller combines it with the LQ(I) state feedback of `sea_lqr`
(separation principle):

$$\dot{\hat x} = A\hat x + B_u u + L(y - C\hat x),\quad
  u = \mathrm{sat}(-K_x\hat x - K_i\xi + k_r r),\quad \dot\xi = C_i\hat x - r .$$

`LQGController` is a controller of the closed-loop engine (state `c = [xi; xhat]`,
sensors $y = Cx + v$); `lqg_closed_loop` runs it there (`simulate_closed_loop`: the exact
first-order-hold recurrence or diffrax on the linear plant, diffrax on the nonlinear
stepper plant in torque mode).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Complex, Float

from .._control.closed_loop import ClosedLoopResult, simulate_closed_loop
from .._control.controller import (
    AbstractContinuousController,
    ControllerMatrices,
    StateFeedback,
    sea_lqr,
)
from .._control.riccati import (
    RiccatiSolution,
    _check_finite,
    _check_r_numpy,
    _is_traced,
    care,
    dare,
)
from .._control.scenario import Scenario
from .._control.structure import is_hurwitz
from .._params import SEAParams
from .._plant.linear import linear_model, output_matrices

__all__ = [
    "LQEResult",
    "lqe",
    "dlqe",
    "LQGController",
    "sea_lqg",
    "LQGClosedLoopResult",
    "lqg_closed_loop",
    "lqg_matrices",
    "DEFAULT_SENSOR_NOISE",
    "DEFAULT_PROCESS_NOISE",
]

# Default noise intensities of the LQG design, continuous time. The paper has no sensors.
# They are *tuning* values, not a sensor model: an encoder of 1 um sigma sampled at 1 kHz
# would be 1e-15 m^2 s and give estimator poles near 9000 rad/s, faster than a 1 kHz
# controller can run. These put the estimator poles at about 130-800 rad/s (20-130 Hz),
# at and below the spring resonance and well under the 1 kHz Nyquist rate (3140 rad/s).
# Sensor intensities, m^2 s: encoder x1, deflection x1 - x2.
DEFAULT_SENSOR_NOISE = (1e-9, 1e-9)
# Process noise, N^2 s: force noise on the carriage (detent torque, friction) and on the
# output (the patient's unmodelled forces), entering through G = [B_u, B_d].
DEFAULT_PROCESS_NOISE = (0.01, 1.0)


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


class LQEResult(eqx.Module):
    r"""Result of `lqe`/`dlqe`; unpacks as `L, P, E` like python-control.

    **Fields:** `L` `(n_x, n_y)` estimator gain, `P` `(n_x, n_x)` error covariance,
    `M` `(n_x, n_y)` the filter (measurement-update) gain $P C^T (C P C^T + R_N)^{-1}$
    (discrete only; `L` for continuous), `A_err` the error dynamics (`A - L C`),
    `solution` (`RiccatiSolution` of the dual problem, with the traced status),
    `discrete` (static).
    """

    L: Float[Array, "n_x n_y"]
    P: Float[Array, "n_x n_x"]
    M: Float[Array, "n_x n_y"]
    A_err: Float[Array, "n_x n_x"]
    solution: RiccatiSolution
    discrete: bool = eqx.field(static=True, default=False)

    @property
    def E(self) -> Complex[Array, "... n_x"]:
        """Eigenvalues of the estimator error dynamics `A - L C` (lazy, CPU)."""
        try:
            return np.linalg.eigvals(np.asarray(self.A_err))
        except Exception:  # traced
            return jnp.linalg.eigvals(self.A_err)

    def __iter__(self):
        return iter((self.L, self.P, self.E))

    @property
    def ok(self) -> Bool[Array, "..."]:
        return self.solution.ok


def _check(A, G, C, QN, RN, NN=None, *, throw=False):
    """Shapes always; with `throw` and concrete arguments also NaN/inf entries and an `RN`
    that is not positive definite (`ValueError` naming the argument)."""
    A = _f(A)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"`A` must be square (n_x, n_x); got shape {A.shape}")
    n = A.shape[0]
    G = jnp.atleast_2d(_f(G))
    if G.ndim != 2 or G.shape[0] != n:
        raise ValueError(f"`G` must have shape (n_x, n_w) = ({n}, n_w); got {G.shape}")
    C = jnp.atleast_2d(_f(C))
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"`C` must have shape (n_y, n_x) = (n_y, {n}); got {C.shape}")
    QN = jnp.atleast_2d(_f(QN))
    if QN.shape != (G.shape[1], G.shape[1]):
        raise ValueError(f"`QN` must have shape ({G.shape[1]}, {G.shape[1]}); got {QN.shape}")
    RN = jnp.atleast_2d(_f(RN))
    if RN.shape != (C.shape[0], C.shape[0]):
        raise ValueError(f"`RN` must have shape ({C.shape[0]}, {C.shape[0]}); got {RN.shape}")
    if NN is not None:
        NN = jnp.atleast_2d(_f(NN))
        if NN.shape != (G.shape[1], C.shape[0]):
            raise ValueError(
                f"`NN` must have shape (n_w, n_y) = ({G.shape[1]}, {C.shape[0]}); got {NN.shape}"
            )
    if throw:
        _check_finite(A=A, G=G, C=C, QN=QN, RN=RN, NN=NN)
        if not _is_traced(RN):
            _check_r_numpy(np.asarray(RN), "RN")
    return A, G, C, QN, RN, NN


def lqe(
    A: Float[Array, "n_x n_x"],  # continuous plant, x' = A x + B u + G w
    G: Float[Array, "n_x n_w"],  # process-noise input
    C: Float[Array, "n_y n_x"],  # sensors, y = C x + v
    QN: Float[Array, "n_w n_w"],  # intensity of w
    RN: Float[Array, "n_y n_y"],  # intensity of v
    NN: Float[Array, "n_w n_y"] | None = None,  # cross intensity of w and v
    *,
    newton_steps: int = 3,
    throw: bool = True,
) -> LQEResult:
    r"""Continuous Kalman(-Bucy) estimator gain, python-control's `lqe(A, G, C, QN, RN, [NN])`.

    Plant $\dot x = Ax + Bu + Gw$, $y = Cx + v$, $E[ww^T] = Q_N$, $E[vv^T] = R_N$,
    $E[wv^T] = N_N$ (intensities). Solves the dual CARE (module doc) with
    `care(A^T, C^T, G Q_N G^T, R_N, G N_N)`: $P$ is its solution and $L = K^T$.
    jit/vmap/grad pass through (implicit differentiation of `care`). `newton_steps`
    Newton-Kleinman polishing steps after the sign iteration (default 3: estimation
    problems with sensor intensities near 1e-9 m^2 s are badly scaled, and the sign
    iteration alone stalls near a 1e-2 relative residual on the SEA).

    **Returns:** `LQEResult` (`L, P, E = lqe(...)`; `E` the eigenvalues of `A - L C`).
    **Raises:** `ValueError` for bad shapes (naming the argument and the shape received);
    with `throw=True` and concrete arguments, `ValueError` for NaN or inf entries in `A`,
    `G`, `C`, `QN`, `RN`, `NN` or an `RN` that is not positive definite, and
    `RuntimeError` for a failed design, e.g. `(C, A)` not detectable. Under `jit` with
    `throw=True` the failure raises at run time whichever output is used; with
    `throw=False` read `ok`.
    """
    A, G, C, QN, RN, NN = _check(A, G, C, QN, RN, NN, throw=throw)
    S = None if NN is None else G @ NN
    sol = care(A.T, C.T, G @ QN @ G.T, RN, S, newton_steps=newton_steps, throw=False)
    # the error dynamics `A - L C` certified directly (Lyapunov test, `is_hurwitz`)
    A_err = A - sol.K.T @ C
    sol = eqx.tree_at(lambda s: s.stable, sol, is_hurwitz(A_err) & jnp.all(jnp.isfinite(A_err)))
    if throw:
        sol = _raise_if_failed(sol, "lqe")
    L = sol.K.T  # from the checked solution: under jit every output carries the check
    return LQEResult(L=L, P=sol.X, M=L, A_err=A - L @ C, solution=sol, discrete=False)


def dlqe(
    A: Float[Array, "n_x n_x"],  # discrete plant, x[k+1] = A x[k] + B u[k] + G w[k]
    G: Float[Array, "n_x n_w"],  # process-noise input
    C: Float[Array, "n_y n_x"],  # sensors, y[k] = C x[k] + v[k]
    QN: Float[Array, "n_w n_w"],  # covariance of w[k]
    RN: Float[Array, "n_y n_y"],  # covariance of v[k]
    *,
    throw: bool = True,
) -> LQEResult:
    r"""Discrete Kalman filter gains, python-control's `dlqe(A, G, C, QN, RN)`.

    Plant $x_{k+1} = Ax_k + Bu_k + Gw_k$, $y_k = Cx_k + v_k$ (covariances $Q_N$, $R_N$).
    $P$ (the a-priori error covariance) solves the DARE of `dare(A^T, C^T, G Q_N G^T, R_N)`;
    `L` $= A P C^T (C P C^T + R_N)^{-1}$ is the predictor gain that python-control returns
    ($\hat x_{k+1} = A\hat x_k + Bu_k + L(y_k - C\hat x_k)$), `M` $= P C^T(CPC^T+R_N)^{-1}$
    the filter gain of the measurement update ($L = A M$). `E`: eigenvalues of `A - L C`.
    Errors as `lqe`.
    """
    A, G, C, QN, RN, _ = _check(A, G, C, QN, RN, throw=throw)
    sol = dare(A.T, C.T, G @ QN @ G.T, RN, throw=False)
    if throw:
        sol = _raise_if_failed(sol, "dlqe")
    P = sol.X
    L = sol.K.T
    M = P @ C.T @ jnp.linalg.inv(C @ P @ C.T + RN)
    return LQEResult(L=L, P=P, M=M, A_err=A - L @ C, solution=sol, discrete=True)


def _raise_if_failed(sol: RiccatiSolution, name: str) -> RiccatiSolution:
    """Raise `RuntimeError` for a failed (concrete) solve; traced, return `sol` with the
    check tied to every one of its arrays (`eqx.error_if`), so that whatever is computed
    from the returned solution raises at run time. Build the outputs from the return value.
    """
    if _is_traced(*jax.tree_util.tree_leaves(sol)):
        return eqx.error_if(
            sol,
            ~sol.ok,
            f"{name}: the dual Riccati solve failed (use throw=False and read `.ok`)",
        )
    flags = {k: bool(np.asarray(getattr(sol, k))) for k in ("converged", "stable", "r_positive")}
    res = float(np.asarray(sol.residual))
    if not all(flags.values()) or not bool(np.asarray(sol.ok)):
        what = (
            "`RN` is not positive definite"
            if not flags["r_positive"]
            else (
                "the error dynamics A - L C are not stable: (C, A) not detectable, or (A, G) "
                "has an undisturbed mode on the imaginary axis"
                if not flags["stable"]
                else "no convergence"
            )
        )
        raise RuntimeError(
            f"{name}: estimator design failed: {what} ({flags}, relative residual={res:.3g})"
        )
    return sol


class LQGController(AbstractContinuousController):
    r"""Observer-based LQ(I) controller (module doc): state feedback on the estimate.

    A controller of the closed-loop engine: state `c = [xi (n_i); xhat (4)]`, sensors
    $y = C x + v$ (`n_v = n_y`), the observer driven by the applied (saturated) force.

    **Fields:** `feedback` (`StateFeedback`: `K`, `k_r`, `C_int`), `A` `(4, 4)` and `B_u`
    `(4, 1)` the observer's design model, `C` `(n_y, 4)` the sensors, `L` `(4, n_y)` the
    Kalman gain, `estimator` (`LQEResult`). Units: SI (m, m/s, N).
    """

    feedback: StateFeedback
    A: Float[Array, "4 4"]  # the observer's model, `linear_model(...).A`
    B_u: Float[Array, "4 1"]  # its control column, 1/kg
    C: Float[Array, "n_y 4"]  # sensors, y = C x
    L: Float[Array, "4 n_y"]  # Kalman gain
    estimator: LQEResult | None = None

    @property
    def K(self):
        return self.feedback.K

    @property
    def n_i(self) -> int:
        return self.feedback.n_i

    @property
    def n_v(self) -> int:
        return self.C.shape[0]

    def command(self, xhat, xi, r):
        """Force command before saturation, N: $-K[\\hat x; \\xi] + k_r r$."""
        return self.feedback(xhat, xi, r)

    def observer_rhs(self, xhat, u, y):
        r"""$\dot{\hat x} = A\hat x + B_u u + L(y - C\hat x)$."""
        return self.A @ xhat + self.B_u @ u + self.L @ (y - self.C @ xhat)

    def init(self, xhat0: Float[Array, " 4"] | None = None) -> Float[Array, " n_c"]:
        """The state `[xi = 0; xhat0]` (estimate `xhat0`, m and m/s; default zero)."""
        xh0 = jnp.zeros(4, self.A.dtype) if xhat0 is None else _f(xhat0)
        if xh0.shape != (4,):
            raise ValueError(f"`xhat0` must have shape (4,); got {xh0.shape}")
        return jnp.concatenate([jnp.zeros(self.n_i, self.A.dtype), xh0])

    def measure(self, x, v):
        return self.C @ x + v

    def integrator(self, c):
        return c[: self.n_i]

    def output(self, c, y, r):
        return self.command(c[self.n_i :], c[: self.n_i], r)

    def dynamics(self, c, y, r, u):
        xh = c[self.n_i :]
        return jnp.concatenate([self.feedback.C_int @ xh - r, self.observer_rhs(xh, u, y)])

    def linear(self) -> ControllerMatrices:
        fb, ni, ny = self.feedback, self.n_i, self.n_v
        Kx, Ki = fb.K[:, :4], fb.K[:, 4:]
        kr = fb.k_r[:, None]
        dt = self.A.dtype
        Z = lambda r, c: jnp.zeros((r, c), dt)  # noqa: E731
        Ac = jnp.block([
            [Z(ni, ni), fb.C_int],
            [-self.B_u @ Ki, self.A - self.B_u @ Kx - self.L @ self.C],
        ])  # fmt: skip
        return ControllerMatrices(
            A=Ac, B_y=jnp.concatenate([Z(ni, ny), self.L]),
            B_r=jnp.concatenate([-jnp.ones((ni, 1), dt), self.B_u @ kr]),
            C=jnp.concatenate([-Ki, -Kx], axis=1), D_y=Z(1, ny), D_r=kr,
            C_y=self.C, D_v=jnp.eye(ny, dtype=dt),
        )  # fmt: skip


def sea_lqg(
    params: SEAParams,
    Q: Float[Array, "n_s n_s"],
    R: Float[Array, "1 1"],
    *,
    QN: Float[Array, "2 2"] | None = None,
    RN: Float[Array, "n_y n_y"] | None = None,
    sensors: str = "deflection",
    tracking: str = "integral",
    include_rotor: bool = True,
    throw: bool = True,
) -> LQGController:
    r"""LQG design for the SEA: `sea_lqr` state feedback plus a Kalman filter (`lqe`).

    Process noise enters through $G = [B_u, B_d]$ (force noise on the carriage and on the
    output, N), intensities `QN` (N^2 s, default `DEFAULT_PROCESS_NOISE`); sensor noise
    intensities `RN` (m^2 s, default `DEFAULT_SENSOR_NOISE` for `"deflection"`).
    `sensors`: a name of `output_matrices` (`"deflection"`: encoder `x1` and spring
    deflection `x1 - x2`, the realistic set). `include_rotor=True` designs on the
    torque-mode linearisation (the model that matches the stepper plant).
    """
    C, _ = output_matrices(sensors)
    lm = linear_model(params, include_rotor=include_rotor)
    fb = sea_lqr(params, Q, R, tracking=tracking, include_rotor=include_rotor, throw=throw)
    G = lm.B
    QN = jnp.diag(_f(DEFAULT_PROCESS_NOISE)) if QN is None else QN
    if RN is None:
        if sensors != "deflection":
            raise ValueError(
                f"`RN` is required for sensors={sensors!r} (defaults exist for 'deflection')"
            )
        RN = jnp.diag(_f(DEFAULT_SENSOR_NOISE))
    est = lqe(lm.A, G, C, QN, RN, throw=throw)
    return LQGController(feedback=fb, A=lm.A, B_u=lm.B_control, C=C, L=est.L, estimator=est)


def lqg_matrices(
    A: Float[Array, "4 4"],
    B_u: Float[Array, "4 1"],
    B_d: Float[Array, "4 1"],
    ctrl: LQGController,
) -> tuple[Array, Array]:
    r"""Linear closed loop of plant `(A, B_u, B_d)` and `ctrl`: $\dot s = A_{cl}s + B_w w$.

    State $s = [x; \xi; \hat x]$ (4 + n_i + 4), inputs $w = [r, F_{load}, v]$ ($v$ the
    `n_y` sensor noise samples, m). No saturation: `ctrl.linear().close(A, B_u, B_d)`.
    """
    return ctrl.linear().close(A, B_u, B_d)


class LQGClosedLoopResult(eqx.Module):
    """`lqg_closed_loop` output: the loop (a `ClosedLoopResult`), the estimate `xhat`
    `(times, 4)` (m, m/s), the force command before saturation `u_command` (N), and the
    measurements `y` `(times, n_y)` (m)."""

    loop: ClosedLoopResult
    xhat: Float[Array, "times 4"]
    u_command: Float[Array, " times"]
    y: Float[Array, "times n_y"]

    @property
    def estimation_error(self):
        """`xhat - x`, m and m/s."""
        return self.xhat - self.loop.x


def lqg_closed_loop(
    params: SEAParams,
    controller: LQGController,
    scenario: Scenario,  # its noise is not used: `sensor_noise`
    ts: Float[Array, " times"],  # s
    *,
    model: str = "linear",  # or "stepper"
    method: str = "auto",  # "exact", "diffrax"
    force_limit: float | str | None = None,  # N, "stall"; None: "stall" on the stepper
    include_rotor: bool = True,  # the torque-mode linearisation
    x0: Float[Array, " n_state"] | None = None,
    xhat0: Float[Array, " 4"] | None = None,  # m, m/s
    sensor_noise: Float[Array, "times n_y"] | None = None,  # m
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_steps: int = 200_000,
) -> LQGClosedLoopResult:
    r"""Simulate the SEA under an LQG controller (observer in the loop).

    **Arguments:** as `seajax.closed_loop` (`model` `"linear"`/`"stepper"`, `method`
    `"exact"` (linear, no saturation: exact FOH recurrence of `lqg_matrices`), `"diffrax"`
    or `"auto"`), plus `xhat0` the initial estimate (default zero) and `sensor_noise`
    samples `(len(ts), n_y)` in m added to the measurements (linearly interpolated).
    The scenario's state noise is not used (the LQG sees only its sensors). On the
    stepper the force limit defaults to the stall force. `include_rotor`: the linear
    plant's model (default `True`, the torque-mode linearisation). Runs
    `simulate_closed_loop`.

    **Returns:** `LQGClosedLoopResult`.
    """
    if model == "stepper" and force_limit is None:
        force_limit = "stall"
    res = simulate_closed_loop(
        params, controller, dataclasses.replace(scenario, noise=None), ts, model=model,
        method=method, force_limit=force_limit, include_rotor=include_rotor, x0=x0,
        c0=controller.init(xhat0), sensor_noise=sensor_noise, rtol=rtol, atol=atol,
        max_steps=max_steps,
    )  # fmt: skip
    return LQGClosedLoopResult(
        loop=res, xhat=res.xc[:, controller.n_i :], u_command=res.u_command, y=res.measured
    )
