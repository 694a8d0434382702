r"""The paper's PSO-LQR job as a library object: plant, scenario, cost, parametrisations.

`docs/pso_lqr_task.md` fixes the cost that the paper (Table 5, Eqs. 29-30) leaves
unstated (paper_notes.md item 14): LQI on the end-effector position of the linear SEA, a 20 mm
set-point step from rest under the forearm load $m g \sin\theta(t)$, $\theta$ sweeping
linearly 30 -> 150 deg in 1 s, sampled every 1 ms (1001 samples, first-order hold):

$$f(p) = dt\sum_{k=0}^{1000} (x_{2,k} - r)^2 + 10^{-9}\,dt\sum_{k=0}^{1000} u_k^2 .$$

Both inputs are exo-system signals (a step and a sinusoid of the linear angle ramp), so
the cost is computed exactly, without time stepping (`seajax.exact_cost`).

Parametrisations of the weights (`LQRTask.parametrisation`):

- `"paper"`: $p = (q, r_w)$, $Q = q I_5$, $R = r_w \cdot 10^{-6}$, box $[1, 100]^2$.
  `K` depends only on $q / r_w$ (scaling `Q` and `R` together scales the CARE solution
  and leaves $K = R^{-1}B^\top X$ unchanged), so the search is one-dimensional in
  disguise and the optimum a ridge (paper_notes.md item 14).
- `"log_diag"`: $p = \log_{10}$ of the diagonal of `Q` (5) and of `R / 10^{-6}` (1),
  `n + m = 6` dimensions, box $[-2, 6]^6$: per-state weights on a scale that spans
  decades.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._control.batched import chunk_size
from .._control.closed_loop import ForearmLoad, Scenario, StateFeedback, StepReference, closed_loop
from .._control.exact_cost import exact_cost, exact_cost_batched
from .._control.exo import ExoSignal, sine_signal, step_signal
from .._control.lqr import lqr
from .._control.riccati import care_batched
from .._linalg.solve import check_linsolve
from .._params import SEAParams
from .._plant.linear import linear_model
from .._precision import warn_if_float32
from .swarm import evaluate_swarm

__all__ = ["LQRTask", "linear_task", "PARAMETRISATIONS", "bryson_log_weights"]

PARAMETRISATIONS = ("paper", "log_diag")

FITNESS_RESIDUAL_TOL = 1e-6
"""The relative CARE residual up to which a design counts, in `fitness` and `fitness_batch`
alike: the unpolished batched sign iteration's rounding floor for weights over eight
decades is about 1e-7 (its gain then agrees with the Newton-polished one to ~1e-6)."""
_DEG = math.pi / 180


class LQRTask(eqx.Module):
    r"""An LQR tuning job: LQI plant, exo-system inputs, sampled quadratic cost.

    **Fields:** `A` `(n, n)` and `B_u` `(n, m)` the integral-augmented design model
    (`s = [x1, v1, x2, v2, xi]`, m, m/s, m s), `B_w` `(n, 2)` for the inputs
    `w = [r, F_load]` (m, N), `C` `(1, n)`, `D` `(1, 2)` the tracking error
    $e = x_2 - r$, `signal` (`ExoSignal` of `w`), `dt` (s), `effort_weight` (s^-1 N^-2
    scaled: the `1e-9` of the task), `r_scale` (`R = r_w r_scale`), `n_samples` and
    `parametrisation` (static); `params` and `scenario` (the same job for
    `seajax.closed_loop`, used by `cost_closed_loop`); `linsolve` (static) the
    `linsolve` of `fitness_batch`'s `seajax.care_batched` (default `"auto"`: the sweep,
    and the designs it fails re-solved by `seajax.care`; the policy is the solver's).
    """

    A: Float[Array, "n n"]
    B_u: Float[Array, "n m"]
    B_w: Float[Array, "n n_w"]
    C: Float[Array, "1 n"]
    D: Float[Array, "1 n_w"]
    signal: ExoSignal
    dt: Float[Array, ""]
    effort_weight: Float[Array, ""]
    r_scale: Float[Array, ""]
    params: SEAParams
    scenario: Scenario
    n_samples: int = eqx.field(static=True)
    parametrisation: str = eqx.field(static=True, default="paper")
    linsolve: str = eqx.field(static=True, default="auto")

    @property
    def n_dims(self) -> int:
        """Dimensions of a particle: 2 (`"paper"`) or `n + m` (`"log_diag"`)."""
        return 2 if self.parametrisation == "paper" else self.A.shape[0] + self.B_u.shape[1]

    @property
    def bounds(self) -> tuple[Array, Array]:
        """The search box `(lower, upper)`: `[1, 100]^2` (paper, Table 5) or `[-2, 6]^(n+m)`."""
        d = self.n_dims
        if self.parametrisation == "paper":
            return jnp.ones(d), jnp.full(d, 100.0)
        return jnp.full(d, -2.0), jnp.full(d, 6.0)

    def with_parametrisation(self, parametrisation: str) -> LQRTask:
        """The same task searched over another parametrisation."""
        if parametrisation not in PARAMETRISATIONS:
            raise ValueError(
                f"`parametrisation` must be one of {PARAMETRISATIONS}; got {parametrisation!r}"
            )
        return dataclasses.replace(self, parametrisation=parametrisation)

    def weights(self, p: Float[Array, " n_dims"]) -> tuple[Array, Array]:
        """`(Q, R)` of one particle `p` (see the module docstring)."""
        n, m = self.B_u.shape
        p = jnp.asarray(p, self.A.dtype)
        if p.shape != (self.n_dims,):
            raise ValueError(f"`p` must have shape ({self.n_dims},); got {p.shape}")
        if self.parametrisation == "paper":
            return p[0] * jnp.eye(n, dtype=p.dtype), p[1] * self.r_scale * jnp.eye(m, dtype=p.dtype)
        w = 10.0**p
        return jnp.diag(w[:n]), jnp.diag(w[n:]) * self.r_scale

    def gain(self, p: Float[Array, " n_dims"]):
        """The LQI design of particle `p` via `seajax.lqr` (an `LQRResult`, `throw=False`,
        `residual_tol=FITNESS_RESIDUAL_TOL`)."""
        Q, R = self.weights(p)
        return lqr(self.A, self.B_u, Q, R, residual_tol=FITNESS_RESIDUAL_TOL, throw=False)

    def cost(self, K: Float[Array, "m n"]) -> Float[Array, ""]:
        """The task cost of a gain `K` (`u = -K s`), exactly (`seajax.exact_cost`)."""
        return exact_cost(
            self.A, self.B_u, self.B_w, K, self.signal, dt=self.dt, n_samples=self.n_samples,
            C=self.C, D=self.D, R_u=self.effort_weight * jnp.eye(self.B_u.shape[1]),
        )  # fmt: skip

    def cost_closed_loop(
        self, K: Float[Array, "m n"], *, method: str = "diffrax"
    ) -> Float[Array, ""]:
        """The task cost of `K` by the control core's `seajax.closed_loop` (diffrax/scan).

        The general path (any plant the closed loop supports); on the linear plant it
        agrees with `cost` (the exact fast path) to the integrator's tolerance.
        """
        ts = jnp.arange(self.n_samples) * self.dt
        ctrl = StateFeedback(K=K, k_r=jnp.zeros(1, K.dtype), C_int=self.C[:, :4])
        res = closed_loop(self.params, ctrl, self.scenario, ts, model="linear", method=method)
        e, u = res.error, res.u
        return self.dt * (jnp.sum(e**2) + self.effort_weight * jnp.sum(u**2))

    def fitness(self, p: Float[Array, " n_dims"]) -> Float[Array, ""]:
        """Fitness of one particle: `cost(gain(p))`, `+inf` for a failed design.

        The general path (`seajax.lqr` with implicit gradients, `exact_cost`): vmap- and
        grad-able. For swarms use `fitness_batch`, the same number by a faster route.
        """
        res = self.gain(p)
        J = self.cost(res.K)
        return jnp.where(res.ok & jnp.isfinite(J), J, jnp.inf)

    def fitness_batch(self, P: Float[Array, "particles n_dims"]) -> Float[Array, " particles"]:
        """Fitness of a whole swarm `(n_particles, n_dims)` at once (`vectorized=True`).

        The batched fast path: `seajax.care_batched` (`self.linsolve`) and
        `exact_cost_batched` (plain `jnp`). A design scores `+inf` here exactly where its
        `seajax.care_batched` solution is not `ok`, with the meaning of `fitness`'s
        `seajax.lqr(...).ok`; finite values agree with `fitness` to about 1e-5 relative
        (the sweep's gain is not Newton-polished).

        A swarm of more than `designs_per_chunk` designs is evaluated in the fewest equal
        chunks of at most that many, none under `FENCED_FROM` (`lax.map`; the rule of
        `lqr_batched(batch_size="auto")`): chunks that small keep the CARE's loop one call
        on XLA-CPU (measurements: DESIGN.md). Swarms up to that size are one batch; a
        design's value does not depend on its chunk (the sign iteration freezes converged
        designs), to rounding.
        """
        P = self._particles(P)
        chunk = chunk_size(P.shape[0], "auto", self.A.shape[0], P.dtype)
        return evaluate_swarm(self._fitness_of, P, vectorized=True, batch_size=chunk)

    def _fitness_of(self, P):
        sol = self.gains_batch(P)
        m = self.B_u.shape[1]
        J = exact_cost_batched(
            self.A, self.B_u, self.B_w, sol.K, self.signal, dt=self.dt,
            n_samples=self.n_samples, C=self.C, D=self.D, R_u=self.effort_weight * jnp.eye(m),
        )  # fmt: skip
        return jnp.where(sol.ok & jnp.isfinite(J), J, jnp.inf)

    def _particles(self, P):
        P = jnp.asarray(P, self.A.dtype)
        if P.ndim != 2 or P.shape[1] != self.n_dims:
            raise ValueError(f"`P` must have shape (n_particles, {self.n_dims}); got {P.shape}")
        return P

    def gains_batch(self, P: Float[Array, "particles n_dims"]):
        """The LQI designs of a swarm at once: `seajax.care_batched`'s `RiccatiSolution`
        (`K` `(particles, m, n)`, `ok`), no residual refinement (the fitness's route)."""
        P = self._particles(P)
        n, m = self.B_u.shape
        if self.parametrisation == "paper":
            Q = P[:, 0, None, None] * jnp.eye(n, dtype=P.dtype)
            R = (P[:, 1] * self.r_scale)[:, None, None] * jnp.eye(m, dtype=P.dtype)
        else:
            w = 10.0**P  # (P, n + m)
            Q = w[:, :n, None] * jnp.eye(n, dtype=P.dtype)
            R = (w[:, n:] * self.r_scale)[:, :, None] * jnp.eye(m, dtype=P.dtype)
        # no residual refinement: the fitness needs the gain only to what the sweep gives
        return care_batched(
            self.A, self.B_u, Q, R, residual_tol=FITNESS_RESIDUAL_TOL, linsolve=self.linsolve,
            refine_tol=None,
        )  # fmt: skip


def linear_task(
    params: SEAParams | None = None,
    *,
    include_rotor: bool = False,
    reference: float = 0.02,
    horizon: float = 1.0,
    dt: float = 1e-3,
    theta_start: float = 30 * _DEG,
    theta_end: float = 150 * _DEG,
    effort_weight: float = 1e-9,
    r_scale: float = 1e-6,
    parametrisation: str = "paper",
    linsolve: str = "auto",
) -> LQRTask:
    r"""The benchmark task of `docs/pso_lqr_task.md` (defaults), or a variant of it:
    `pso_lqr_task(plant="linear")`.

    Plant `linear_model(params, include_rotor=include_rotor)` (paper_notes.md items 1-3:
    passive damping, `F_load` a disturbance
    on the output mass), augmented with $\dot\xi = x_2 - r$ (LQI, paper_notes.md item 16).
    Inputs: `r` a step of `reference` m at t = 0; $F_{load} = m_{arm} g
    \sin(\theta_0 + \omega t)$, $\omega = (\theta_1 - \theta_0)/T$ (Eq. 21; exactly a
    sinusoid). Horizon `horizon` s on a `dt` grid, both ends sampled. `linsolve`: that of
    `fitness_batch`'s `seajax.care_batched` (`"auto"`: the sweep and the repair; `"sweep"`:
    without the repair, a design the sweep does not solve scores `+inf`).

    **Returns:** an `LQRTask`; `task.fitness_batch` is the swarm fitness, `task.bounds`
    the box.
    """
    warn_if_float32("pso_lqr_task")
    if not isinstance(include_rotor, bool):
        raise ValueError(f"`include_rotor` must be a bool; got {include_rotor!r}")
    if parametrisation not in PARAMETRISATIONS:
        raise ValueError(
            f"`parametrisation` must be one of {PARAMETRISATIONS}; got {parametrisation!r}"
        )
    linsolve = check_linsolve(linsolve)
    for name, v in (("reference", reference), ("horizon", horizon), ("dt", dt),
                    ("effort_weight", effort_weight), ("r_scale", r_scale),
                    ("theta_start", theta_start), ("theta_end", theta_end)):
        if not np.isfinite(float(v)):
            raise ValueError(f"`{name}` must be finite; got {v!r}")
    if not float(r_scale) > 0:
        raise ValueError(f"`r_scale` must be > 0 (R = r_scale * weight); got {r_scale!r}")
    if not float(effort_weight) >= 0:
        raise ValueError(f"`effort_weight` must be >= 0; got {effort_weight!r}")
    n_steps = horizon / dt
    if not (dt > 0 and horizon > 0 and abs(n_steps - round(n_steps)) < 1e-9 * max(1, n_steps)):
        raise ValueError(
            f"`horizon` must be a positive multiple of `dt`; got horizon={horizon}, dt={dt}"
        )
    params = SEAParams() if params is None else params
    A, B_u, B_w, C, D, signal, arrs = _task_arrays(
        params, reference, (theta_end - theta_start) / horizon, theta_start,
        (dt, effort_weight, r_scale), include_rotor,
    )  # fmt: skip
    dt_, effort_weight_, r_scale_ = arrs
    return LQRTask(
        A=A, B_u=B_u, B_w=B_w, C=C, D=D, signal=signal,
        dt=dt_, effort_weight=effort_weight_, r_scale=r_scale_, params=params,
        scenario=Scenario(
            reference=StepReference(amplitude=reference),
            disturbances=(ForearmLoad(mass=params.forearm_mass, g=params.g, theta_start=theta_start,
                                      theta_end=theta_end, duration=horizon),),
        ),
        n_samples=int(round(n_steps)) + 1,
        parametrisation=parametrisation,
        linsolve=linsolve,
    )  # fmt: skip


def bryson_log_weights(
    task: LQRTask,
    *,
    x_max: Float[Array, " n"] | None = None,
    u_max: float | None = None,
) -> Float[Array, " n_plus_m"]:
    r"""Bryson's rule as a `"log_diag"` particle: $Q_{ii} = 1/x_{i,max}^2$, $R = 1/u_{max}^2$.

    Defaults (the paper gives none): positions `x1, x2` at the reference step `r`
    (m); velocities `r / 0.1 s` (the step done in about 0.1 s); integral `r * 0.1 s`;
    force `u_max` the forearm weight $m g$ (N, what the motor must hold), read from the
    amplitude of the task's sinusoidal load. Returns $\log_{10}$ of the diagonal of `Q`
    and of `R / r_scale`, clipped to the `"log_diag"` box.
    """
    r = float(np.asarray(task.signal.H)[0, 0])
    if x_max is None:
        x_max = jnp.array([r, r / 0.1, r, r / 0.1, r * 0.1])
    if u_max is None:
        u_max = float(np.max(np.abs(np.asarray(task.signal.H)[1])))
    x_max = jnp.asarray(x_max, task.A.dtype)
    if x_max.shape != (task.A.shape[0],):
        raise ValueError(f"`x_max` must have shape ({task.A.shape[0]},); got {x_max.shape}")
    q = -2 * jnp.log10(x_max)
    rr = -2 * jnp.log10(jnp.asarray(u_max, task.A.dtype)) - jnp.log10(task.r_scale)
    lo, hi = task.with_parametrisation("log_diag").bounds
    return jnp.clip(jnp.concatenate([q, rr[None]]), lo, hi)


@eqx.filter_jit
def _task_arrays(params, reference, omega, theta_start, scalars, include_rotor=False):
    """The task's matrices and exo-signal, built in one compiled call (eagerly, the ~40
    small operations cost about a second of one-off compilations at a cold start)."""
    lm = linear_model(params, include_rotor=include_rotor)
    A4, Bu4, Bd4 = lm.A, lm.B_control, lm.B_disturbance
    dtype = A4.dtype
    Ci = jnp.array([[0.0, 0.0, 1.0, 0.0]], dtype)
    A = jnp.block([[A4, jnp.zeros((4, 1), dtype)], [Ci, jnp.zeros((1, 1), dtype)]])
    B_u = jnp.concatenate([Bu4, jnp.zeros((1, 1), dtype)], axis=0)
    b_r = jnp.array([[0.0], [0.0], [0.0], [0.0], [-1.0]], dtype)
    b_d = jnp.concatenate([Bd4, jnp.zeros((1, 1), dtype)], axis=0)
    B_w = jnp.concatenate([b_r, b_d], axis=1)
    C = jnp.array([[0.0, 0.0, 1.0, 0.0, 0.0]], dtype)
    D = jnp.array([[-1.0, 0.0]], dtype)
    mg = params.forearm_mass * params.g
    signal = step_signal(jnp.array([reference, 0.0], dtype)) + sine_signal(
        jnp.stack([jnp.zeros((), dtype), jnp.asarray(mg, dtype)]), omega, theta_start
    )
    return A, B_u, B_w, C, D, signal, tuple(jnp.asarray(x, dtype) for x in scalars)
