r"""The PSO-LQR task on the drive: the stepper plant, a sampled controller, a patient.

`pso_lqr_task(plant="stepper")` asks what the benchmark task asks (a 20 mm set-point step
under the forearm load of a 30 -> 150 deg sweep in 1 s, cost
$dt\sum_k e_k^2 + 10^{-9} dt\sum_k u_k^2$ on the 1 ms grid; `docs/pso_lqr_task.md`), with
the gain acting on what the device is:

- the plant is the nonlinear stepper + lead screw + two masses in commutated torque mode
  (`seajax._plant.stepper`: current loop, back-emf, voltage clipping at the supply, the
  drive's torque limit, the speed-limit fade, end stops), under a `Patient` on the output
  plate (`seajax._plant.patient`; default the paper's, the forearm's weight only);
- the controller is the LQI gain designed on the torque-mode linearisation
  (`include_rotor=True`) and run as a drive runs it: sampled every `dt` with the force
  held (`SampledStateFeedback`), its command limited at the drive's stall force;
- between samples the plant is integrated by `substeps` classical Runge-Kutta steps,
  all particles in lock step (`simulate_closed_loop(..., method="rk4")`, vmapped): fixed
  steps give the same arithmetic for every design, no step-size control to branch on, and
  gradients by plain reverse mode. Against adaptive diffrax at `rtol=1e-10` on the same
  sampled loop the task cost agrees to better than 1e-4 relative over the search boxes at
  the default 10 sub-steps (`tests/test_stepper_task.py`; the benchmark records the figure).

The safety envelope (`seajax._design.safety`) is measured on every run: `evaluate` gives
the cost and the eight margins, and with `safe=True` the fitness applies Deb's
feasibility rules (`seajax._tune.constraints`), so a PSO over `fitness_batch` prefers
every safe design to any unsafe one, and an unsafe best is recognisable by its value
(`constraints.decode`). The bandwidth and stability margins are those of the loop's
linearisation with the patient (`design_loop`).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._control.closed_loop import ClosedLoopResult, simulate_closed_loop
from .._control.controller import TRACKED_OUTPUT, SampledStateFeedback
from .._control.scenario import ForearmLoad, Scenario, StepReference
from .._design.safety import SafetyLimits, SafetyReport, envelope_report, safety_report
from .._params import SEAParams
from .._plant.linear import _matrices, linear_model
from .._plant.patient import Patient
from .._plant.stepper import stall_force
from .constraints import feasibility_fitness, violation
from .linear_task import LQRTask, linear_task
from .lockstep import ScenarioTable, lockstep

__all__ = ["StepperTask", "stepper_task", "SUBSTEPS"]

SUBSTEPS = 10
"""Runge-Kutta steps per 1 ms sample (0.1 ms): the current loop's pole (2 pi 1 kHz) times
the step is 0.63, well inside RK4's stability region; see the module doc for the accuracy."""


class StepperTask(eqx.Module):
    r"""The benchmark task on the stepper plant (module doc).

    **Fields:** `design` (the `LQRTask` on the torque-mode linearisation: weights,
    parametrisation, box, gains), `params` (the drive), `patient`, `scenario`, `limits`
    (the resolved `SafetyLimits`), `constraint_scenarios` (more `Scenario`s in which
    the envelope must hold: the margins are the worst over the task's scenario and
    these; the cost is the task scenario's), `force_limit` (N, the drive's stall force),
    `substeps`, `safe` and `weight_only` (static; the last: the patient adds nothing
    but its weight, as the paper's).
    """

    design: LQRTask
    params: SEAParams
    patient: Patient
    scenario: Scenario
    limits: SafetyLimits
    force_limit: Float[Array, ""]
    constraint_scenarios: tuple = ()
    substeps: int = eqx.field(static=True, default=SUBSTEPS)
    safe: bool = eqx.field(static=True, default=False)
    weight_only: bool = eqx.field(static=True, default=False)

    # -- the search space, as the linear task's ------------------------------------------
    @property
    def parametrisation(self) -> str:
        return self.design.parametrisation

    @property
    def n_dims(self) -> int:
        return self.design.n_dims

    @property
    def bounds(self) -> tuple[Array, Array]:
        return self.design.bounds

    def weights(self, p):
        return self.design.weights(p)

    def with_parametrisation(self, parametrisation: str) -> StepperTask:
        return dataclasses.replace(self, design=self.design.with_parametrisation(parametrisation))

    def with_patient(self, patient: Patient) -> StepperTask:
        """The same task for another patient (or a batch of them: then `jax.vmap`)."""
        return dataclasses.replace(self, patient=patient, weight_only=_weight_only(patient))

    def with_safe(self, safe: bool = True) -> StepperTask:
        return dataclasses.replace(self, safe=bool(safe))

    # -- one gain on the drive --------------------------------------------------------------
    @property
    def ts(self) -> Float[Array, " samples"]:
        return jnp.arange(self.design.n_samples, dtype=self.design.dt.dtype) * self.design.dt

    def controller(self, K: Float[Array, "1 5"]) -> SampledStateFeedback:
        return SampledStateFeedback(
            K=K, k_r=jnp.zeros(1, K.dtype), C_int=jnp.asarray(TRACKED_OUTPUT, K.dtype),
            dt=self.design.dt,
        )  # fmt: skip

    def simulate(
        self, K: Float[Array, "1 5"], *, method: str = "rk4", rtol: float = 1e-8,
        atol: float = 1e-10, scenario: Scenario | None = None,
    ) -> ClosedLoopResult:
        """The sampled loop of gain `K` on the drive with the patient (`method="rk4"`, or
        `"diffrax"` for the adaptive reference)."""
        return simulate_closed_loop(
            self.params, self.controller(K), self.scenario if scenario is None else scenario,
            self.ts, model="stepper", method=method, force_limit=self.force_limit,
            patient=self.patient, substeps=self.substeps, rtol=rtol, atol=atol,
        )  # fmt: skip

    def cost_of(self, result: ClosedLoopResult) -> Float[Array, ""]:
        """The task cost of a run: `dt (sum e^2 + w sum u^2)`, m^2 s."""
        d = self.design
        return d.dt * (jnp.sum(result.error**2) + d.effort_weight * jnp.sum(result.u**2))

    def design_loop(self, K: Float[Array, "1 5"]):
        """`(A_cl, b_r, c_y)`: the loop's linearisation with the patient (inertia, damping
        and stiffness on the output plate), reference column and output row."""
        # the drive and the patient were checked when the task was made (`stepper_task`,
        # `Patient`): no run-time checks in the compiled fitness (`lqi_loop`)
        return lqi_loop(self.patient.load(self.params), K, include_rotor=True,
                        ground_stiffness=self.patient.reflected_stiffness,
                        check=False)  # fmt: skip

    def report(
        self, K: Float[Array, "1 5"], result: ClosedLoopResult | None = None
    ) -> SafetyReport:
        """The safety envelope of gain `K` on the drive (`safety_report` of its run)."""
        result = self.simulate(K) if result is None else result
        return safety_report(result, self.params, limits=self.limits, u_command=result.u_command,
                             closed_loop=self.design_loop(K))  # fmt: skip

    def evaluate_gain(self, K: Float[Array, "1 5"]) -> tuple[Array, Array]:
        """`(cost, margins (8,))` of gain `K` by the engine, the margins the worst over the
        task's and the constraint scenarios; a run that blew up costs `+inf`."""
        res = self.simulate(K)
        J = self.cost_of(res)
        m = self.report(K, res).margins
        for sc in self.constraint_scenarios:
            m = jnp.minimum(m, self.report(K, self.simulate(K, scenario=sc)).margins)
        return jnp.where(jnp.isfinite(J), J, jnp.inf), m

    def fitness_of(self, cost, margins, ok) -> Float[Array, "..."]:
        cost = jnp.where(ok & jnp.isfinite(cost), cost, jnp.inf)
        if not self.safe:
            return cost
        v = jnp.where(ok, violation(margins), jnp.inf)
        return feasibility_fitness(cost, v)

    # -- particles --------------------------------------------------------------------------
    def evaluate(self, p: Float[Array, " n_dims"]) -> tuple[Array, Array, Array]:
        """`(cost, margins, ok)` of particle `p` (`seajax.lqr` design, differentiable)."""
        res = self.design.gain(p)
        J, m = self.evaluate_gain(res.K)
        return J, m, res.ok

    def evaluate_gains(self, K: Float[Array, "particles 1 5"]) -> tuple[Array, Array]:
        """`(cost, margins)` of many gains at once, in lock step (`seajax._tune.lockstep`;
        the same numbers as `evaluate_gain` of each, to rounding)."""
        # a patient of weight only (the paper's) is its forearm mass alone: no plate force
        params = (self.params.replace(forearm_mass=self.patient.forearm_mass)
                  if self.weight_only else self.params)  # fmt: skip
        patient = None if self.weight_only else self.patient
        loaded = params if patient is None else patient.load(params)
        scenarios = (self.scenario, *self.constraint_scenarios)
        tables = [ScenarioTable.build(sc, loaded, self.ts, self.substeps) for sc in scenarios]
        tables = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *tables)

        def run(table):
            return lockstep(
                params, K, jnp.asarray(TRACKED_OUTPUT, K.dtype), table, self.ts, limits=self.limits,
                model="stepper", force_limit=self.force_limit, patient=patient,
                substeps=self.substeps,
            )  # fmt: skip

        runs = jax.vmap(run)(tables)  # leading axis: the scenarios
        d = self.design
        J = d.dt * (runs.sum_e2[0] + d.effort_weight * runs.sum_u2[0])
        loops = jax.vmap(self.design_loop)(K)

        def margins(peaks):
            return jax.vmap(lambda pk, cl: envelope_report(pk, self.limits,
                                                           closed_loop=cl).margins)(peaks, loops)

        m = jnp.min(jax.vmap(margins)(runs.peaks), axis=0)
        return jnp.where(jnp.isfinite(J), J, jnp.inf), m

    def evaluate_batch(self, P: Float[Array, "particles n_dims"]):
        """`(cost, margins, ok)` of a swarm: the designs by `care_batched`, the runs in lock
        step (`evaluate_gains`)."""
        sol = self.design.gains_batch(P)
        J, m = self.evaluate_gains(sol.K)
        return J, m, sol.ok

    def fitness(self, p: Float[Array, " n_dims"]) -> Float[Array, ""]:
        """The task cost of particle `p` on the drive (`+inf` for a failed design); with
        `safe=True` Deb's rules (module doc)."""
        return self.fitness_of(*self.evaluate(p))

    def fitness_batch(self, P: Float[Array, "particles n_dims"]) -> Float[Array, " particles"]:
        """`fitness` of a whole swarm at once (`vectorized=True`)."""
        return self.fitness_of(*self.evaluate_batch(P))


def lqi_loop(params: SEAParams, K, *, include_rotor: bool, ground_stiffness=0.0, check=True):
    """`(A_cl, b_r, c_y)` of the LQI loop `u = -K [x; xi]`, `xi' = x2 - r`, on
    `linear_model(params, include_rotor)` with an optional stiffness from the output plate
    to ground (N/m, a patient's): the closed-loop matrix, reference column, output row.
    `check=False` skips `linear_model`'s checks of traced fields: for callers whose
    `params` were checked when they were made, so that the compiled program holds no
    run-time check (a host callback, which also keeps it out of JAX's persistent cache)."""
    if check:
        lm = linear_model(params, include_rotor=include_rotor)
        A, B_u = lm.A, lm.B_control
    else:
        A, B = _matrices(params, include_rotor)
        B_u = B[:, :1]
    A = A.at[3, 2].add(-ground_stiffness / params.m_out)
    dt = A.dtype
    C = jnp.asarray(TRACKED_OUTPUT, dt)
    Aa = jnp.block([[A, jnp.zeros((4, 1), dt)], [C, jnp.zeros((1, 1), dt)]])
    Ba = jnp.concatenate([B_u, jnp.zeros((1, 1), dt)])
    return Aa - Ba @ K, jnp.zeros(5, dt).at[4].set(-1.0), jnp.zeros(5, dt).at[2].set(1.0)


def stepper_task(
    params: SEAParams | None = None,
    *,
    patient: Patient | None = None,
    safe: bool = False,
    limits: SafetyLimits | None = None,
    constraint_scenarios: tuple = (),
    substeps: int = SUBSTEPS,
    reference: float = 0.02,
    horizon: float = 1.0,
    dt: float = 1e-3,
    theta_start: float = 30 * jnp.pi / 180,
    theta_end: float = 150 * jnp.pi / 180,
    effort_weight: float = 1e-9,
    r_scale: float = 1e-6,
    parametrisation: str = "paper",
) -> StepperTask:
    """The benchmark task on the stepper plant: `pso_lqr_task(plant="stepper", ...)`."""
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"`substeps` must be an int >= 1; got {substeps!r}")
    if not isinstance(safe, bool):
        raise ValueError(f"`safe` must be a bool; got {safe!r}")
    params = SEAParams() if params is None else params
    # the paper's patient, with the forearm mass of `params`
    patient = Patient(forearm_mass=params.forearm_mass) if patient is None else patient
    if not isinstance(patient, Patient):
        raise TypeError(f"`patient` must be a Patient; got {type(patient).__name__}")
    design = linear_task(
        params, include_rotor=True, reference=reference, horizon=horizon, dt=dt,
        theta_start=theta_start, theta_end=theta_end, effort_weight=effort_weight,
        r_scale=r_scale, parametrisation=parametrisation,
    )  # fmt: skip
    # the forearm's weight takes the simulated patient's mass (`Scenario.resolve`)
    scenario = Scenario(
        reference=StepReference(amplitude=reference),
        disturbances=(ForearmLoad(theta_start=theta_start, theta_end=theta_end,
                                  duration=horizon),),
    )  # fmt: skip
    limits = (SafetyLimits() if limits is None else limits).resolve(params)
    return StepperTask(
        design=design, params=params, patient=patient, scenario=scenario, limits=limits,
        constraint_scenarios=tuple(constraint_scenarios),
        force_limit=stall_force(params), substeps=substeps, safe=safe,
        weight_only=_weight_only(patient),
    )  # fmt: skip


def _weight_only(patient: Patient) -> bool:
    """Whether `patient` adds nothing but its weight (concrete zeros of inertia, stiffness,
    damping and catch); a traced patient is not."""
    try:
        vals = [np.asarray(getattr(patient, f)) for f in
                ("inertia", "stiffness", "damping", "catch_gain")]  # fmt: skip
    except jax.errors.TracerArrayConversionError:
        return False
    return all(v.ndim == 0 and float(v) == 0.0 for v in vals)
