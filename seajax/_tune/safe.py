r"""Tuning on the drive under the safety envelope: PSO with Deb's rules, then gradients.

`tune_on_drive(task, key=...)` tunes the LQR weights of a `StepperTask` (the benchmark
task on the stepper plant with a patient, `pso_lqr_task(plant="stepper")`):

1. a PSO over `task.fitness_batch` with `safe=True`, i.e. Deb's feasibility rules
   (`seajax._tune.constraints`): any safe design beats any unsafe one;
2. optionally (`refine_steps > 0`) gradients through the sampled stepper loop (optax,
   `seajax.refine`) on the cost plus an interior log barrier of the safety margins
   (`safety_penalty(kind="barrier")`, weight `barrier_weight` times the start's cost):
   from a safe start every accepted step stays inside the envelope; the refined point is
   kept only if it is safe and cheaper;
3. the result carries the safety report of its best design: `safe`, `violations`. A run
   whose best design is unsafe warns (`SafetyWarning`) and says so in its result; it
   never returns an unsafe controller as if it were safe.

`safe_default(task)` is the baseline a tuned controller must beat: Bryson's rule
(`bryson_log_weights`) scaled until it is safe on the drive. The rule has two scales a
designer would turn: the time in which the step should be done (its `0.1 s`, which sets
the velocity and integral weights) and the force scale (the weight of `R`); the default is
the cheapest safe design on a grid of both (13 x 13 designs, one lock-step batch). On the
paper's drive Bryson's rule as given is just outside the envelope (bandwidth 0.96 Hz
against the 1 Hz floor, motor speed 9 % over the limit), and no change of `R` alone
brings it inside.
"""

from __future__ import annotations

import time
import warnings

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float, PRNGKeyArray

from .._design.safety import CONSTRAINTS, SafetyReport, margin_penalty
from .linear_task import bryson_log_weights
from .options import PSOOptions
from .pso import pso
from .refine import refine
from .stepper_task import StepperTask

__all__ = ["SafetyWarning", "DriveTuning", "safe_default", "tune_on_drive", "refine_on_drive",
           "finish_tuning"]


class SafetyWarning(UserWarning):
    """A tuned or default controller is outside the safety envelope."""


class DriveTuning(eqx.Module):
    """The result of `tune_on_drive` (or `safe_default`).

    **Fields:** `position` (the particle), `K` `(1, 5)`, `Q`, `R`, `cost` (the task cost
    on the drive, m^2 s), `report` (`SafetyReport` of the task's scenario), `safe` (bool),
    `violations` (names of the violated constraints), `evaluations` (fitness evaluations,
    gradient ones included), `run_s` (wall time), `stage` (`"pso"`, `"pso + gradient"` or
    `"default"`), `history` (the swarm's best fitness per iteration, or `None`).
    """

    position: Float[Array, " n_dims"]
    K: Float[Array, "1 5"]
    Q: Float[Array, "5 5"]
    R: Float[Array, "1 1"]
    cost: float = eqx.field(static=True)
    report: SafetyReport
    safe: bool = eqx.field(static=True)
    violations: tuple = eqx.field(static=True)
    evaluations: int = eqx.field(static=True)
    run_s: float = eqx.field(static=True)
    stage: str = eqx.field(static=True)
    history: Array | None = None


@eqx.filter_jit
def _inspect(task: StepperTask, p):
    design = task.design.gain(p)
    res = task.simulate(design.K)
    _, margins = task.evaluate_gain(design.K)
    return design, res, task.report(design.K, res), margins


def finish_tuning(
    task: StepperTask, p, evaluations, t0, stage, history=None, warn=True
) -> DriveTuning:
    """The `DriveTuning` of particle `p`: its design, run, report and verdict (the
    envelope in every scenario of the task), warning when it is unsafe."""
    p = jnp.asarray(p)
    design, res, report, margins = _inspect(task, p)
    K = design.K
    cost = float(task.cost_of(res))
    design_ok = bool(np.asarray(design.ok))
    violations = tuple(violation_names(margins)) if design_ok else ("design",)
    ok = design_ok and not violations and bool(np.isfinite(cost))
    if warn and not ok:
        warnings.warn(
            f"the {stage} controller is OUTSIDE the safety envelope on the drive: violated "
            f"{', '.join(violations) or 'a finite cost'}; it must not be used on a patient",
            SafetyWarning,
            stacklevel=3,
        )
    Q, R = task.weights(p)
    return DriveTuning(
        position=p, K=K, Q=Q, R=R, cost=float(cost), report=report, safe=bool(ok),
        violations=tuple(str(v) for v in violations), evaluations=int(evaluations),
        run_s=float(time.perf_counter() - t0), stage=str(stage),
        history=history,
    )  # fmt: skip


def safe_default(
    task: StepperTask,
    *,
    time_scales: tuple[float, ...] = tuple(np.geomspace(0.01, 3.0, 13)),
    force_shifts: tuple[float, ...] = tuple(np.arange(-2.0, 4.01, 0.5)),
    warn: bool = True,
) -> DriveTuning:
    """Bryson's rule on the drive, scaled until it is safe: the cheapest safe design of
    the rule's grid over its two scales (module doc), or the least violating, flagged.

    Bryson's rule (`bryson_log_weights`) assumes the step done in `T = 0.1 s` (velocity
    `r / T`, integral `r T`) and the forearm's weight as the force scale; the grid varies
    `T` over `time_scales` (s) and the force weight `R` by `force_shifts` decades.
    """
    t0 = time.perf_counter()
    logd = task.with_parametrisation("log_diag")
    r = float(np.asarray(logd.design.signal.H)[0, 0])
    rows = []
    for T in time_scales:
        p = bryson_log_weights(logd.design, x_max=jnp.array([r, r / T, r, r / T, r * T]))
        for s in force_shifts:
            rows.append(p.at[-1].add(s))
    P = jnp.stack(rows)
    J, m, ok = eqx.filter_jit(lambda t, P: t.evaluate_batch(P))(logd, P)
    J, m, ok = np.asarray(J), np.asarray(m), np.asarray(ok)
    good = ok & np.all(m >= 0, axis=1) & np.isfinite(J)
    if good.any():
        i = int(np.argmin(np.where(good, J, np.inf)))
    else:
        worst = np.where(ok, np.min(np.nan_to_num(m, nan=-np.inf), axis=1), -np.inf)
        i = int(np.argmax(worst))
    return finish_tuning(logd, P[i], P.shape[0], t0, "default", warn=warn)


def tune_on_drive(
    task: StepperTask,
    *,
    key: PRNGKeyArray,
    n_particles: int = 10,
    n_iters: int = 100,
    refine_steps: int = 0,
    barrier_weight: float = 1e-3,
    learning_rate: float = 0.01,
    options: PSOOptions | None = None,
    init_position: Float[Array, "particles n_dims"] | None = None,
    warn: bool = True,
) -> DriveTuning:
    """Tune `task`'s weights on the drive under the envelope (module doc).

    The PSO runs on `task.with_safe(True)`; `options` (a `PSOOptions`) replaces
    `n_particles`/`n_iters` when given; `init_position` starts the swarm from given
    particles (e.g. a known safe design among random ones). Returns a `DriveTuning`.
    """
    if not isinstance(task, StepperTask):
        raise TypeError(f"`task` must be a StepperTask; got {type(task).__name__}")
    t0 = time.perf_counter()
    safe_task = task.with_safe(True)
    opts = options if options is not None else PSOOptions(
        n_particles=n_particles, n_iters=n_iters, vectorized=True)
    res = pso(safe_task.fitness_batch, *safe_task.bounds, key=key, options=opts,
              init_position=init_position)
    out = finish_tuning(task, res.best_position, int(res.n_evaluations), t0, "pso",
                        history=res.history, warn=warn and refine_steps == 0)
    if refine_steps > 0:
        out = refine_on_drive(task, out, steps=refine_steps, barrier_weight=barrier_weight,
                              learning_rate=learning_rate, warn=warn)
    return out


def refine_on_drive(
    task: StepperTask,
    start: DriveTuning,
    *,
    steps: int = 20,
    barrier_weight: float = 1e-3,
    learning_rate: float = 0.01,
    warn: bool = True,
) -> DriveTuning:
    """Gradient steps (optax Adam, `seajax.refine`) from a safe `start` on the drive cost
    plus a log barrier of the margins (weight `barrier_weight` times the start's cost),
    through the sampled stepper loop; the refined point is kept only if it is safe and
    cheaper. An unsafe `start` is returned as it is (flagged)."""
    t0 = time.perf_counter() - start.run_s
    if not start.safe or steps < 1:
        return finish_tuning(task, start.position, start.evaluations, t0, start.stage,
                             history=start.history, warn=warn)
    J0 = start.cost

    def objective(p):  # the design by `seajax.lqr` (implicit gradients), the run in lock step
        design = task.design.gain(p)
        J, m = task.evaluate_gains(design.K[None])
        barrier = margin_penalty(m[0], kind="barrier", weight=barrier_weight * J0)
        return jnp.where(design.ok, J[0] + barrier, jnp.inf)

    lo, hi = task.bounds
    ref = refine(objective, start.position, optimizer=optax.adam(learning_rate),
                 max_steps=steps, lower=lo, upper=hi)  # fmt: skip
    evaluations = start.evaluations + int(ref.n_evaluations)
    cand = jnp.asarray(ref.x)
    Jc, mc, okc = eqx.filter_jit(lambda t, P: t.evaluate_batch(P))(task, cand[None])
    # an improvement beyond rounding (the engine and the lock step differ in the last bits)
    better = (bool(okc[0]) and bool(np.all(np.asarray(mc[0]) >= 0))
              and float(Jc[0]) < J0 * (1 - 1e-9))
    best, stage = (cand, "pso + gradient") if better else (start.position, start.stage)
    return finish_tuning(task, best, evaluations, t0, stage, history=start.history, warn=warn)


def violation_names(margins) -> list[str]:
    """Names of the constraints whose margin is negative or NaN (eager)."""
    return [n for n, v in zip(CONSTRAINTS, np.asarray(margins)) if not v >= 0]
