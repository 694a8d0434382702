r"""Robust tuning over a population of patients, on the drive, under the safety envelope.

A patient changes the dynamics the gain acts on (`seajax.Patient`: the limb's inertia,
passive stiffness and damping on the output plate, a spastic catch; population in
`sample_patients`, sources in `docs/patients.md`), not only the load. Robust tuning
minimises an aggregate of the task cost on the drive (`pso_lqr_task(plant="stepper")`)
over a training batch of patients, every patient a `jax.vmap` lane:

- `"mean"`: the mean cost;
- `"worst"`: the largest cost;
- `"cvar"`: the conditional value at risk at level `alpha`, the mean of the worst
  `ceil(alpha n)` costs (Rockafellar & Uryasev 2000; between the mean, `alpha = 1`, and the
  worst case, `alpha = 1/n`);

with the envelope as a constraint for every training patient (Deb's rules on the largest
violation over the batch, `seajax._tune.constraints`). The nominal controller is the same
safe tuning for the paper's patient alone (the forearm's weight, Eq. 21). Both are then
scored on held-out patients: cost and safety for each.
"""

from __future__ import annotations

import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from .._params import SEAParams
from .._plant.patient import Patient, sample_patients
from .constraints import feasibility_fitness, violation
from .options import PSOOptions
from .pso import pso
from .safe import SafetyWarning, tune_on_drive
from .stepper_task import StepperTask
from .task import pso_lqr_task

__all__ = ["MODES", "aggregate", "population_fitness", "RobustResult", "tune_robust"]

MODES = ("mean", "worst", "cvar")


def aggregate(costs: Float[Array, "patients ..."], mode: str, alpha: float = 0.25) -> Array:
    """Mean, worst case or CVaR at level `alpha` of `costs` over axis 0 (module doc)."""
    if mode not in MODES:
        raise ValueError(f"`mode` must be one of {MODES}; got {mode!r}")
    if mode == "mean":
        return jnp.mean(costs, axis=0)
    if mode == "worst":
        return jnp.max(costs, axis=0)
    if not 0 < alpha <= 1:
        raise ValueError(f"`alpha` must be in (0, 1]; got {alpha!r}")
    k = max(1, math.ceil(alpha * costs.shape[0]))
    return jnp.mean(jnp.sort(costs, axis=0)[-k:], axis=0)


def _stack(patients: Patient, task: StepperTask):
    return jax.vmap(lambda q: task.with_patient(q))(patients)


def population_fitness(
    task: StepperTask, patients: Patient, P: Float[Array, "particles n_dims"], *,
    mode: str = "worst", alpha: float = 0.25,
) -> tuple[Array, Array, Array]:
    """`(fitness, costs (patients, particles), margins (patients, particles, 8))` of a
    swarm over a batch of patients; the fitness applies Deb's rules with the largest
    violation over the patients."""
    J, m, ok = jax.vmap(lambda q: task.with_patient(q).evaluate_batch(P))(patients)
    cost = jnp.where(ok & jnp.isfinite(J), J, jnp.inf)
    v = jnp.max(jnp.where(ok, violation(m), jnp.inf), axis=0)
    return feasibility_fitness(aggregate(cost, mode, alpha), v), cost, m


class RobustResult(eqx.Module):
    """Nominal against robust tuning on the drive, both scored on held-out patients.

    **Fields:** `nominal_position`, `robust_position` (particles), `train_nominal`,
    `train_robust` (the training objective of each), `holdout_nominal`,
    `holdout_robust` (cost per held-out patient), `holdout_safe_nominal`,
    `holdout_safe_robust` (inside the envelope, per held-out patient),
    `robust_feasible` (safe for every training patient), `mode`, `alpha`.
    """

    nominal_position: Float[Array, " n_dims"]
    robust_position: Float[Array, " n_dims"]
    train_nominal: Float[Array, ""]
    train_robust: Float[Array, ""]
    holdout_nominal: Float[Array, " patients"]
    holdout_robust: Float[Array, " patients"]
    holdout_safe_nominal: Bool[Array, " patients"]
    holdout_safe_robust: Bool[Array, " patients"]
    robust_feasible: Bool[Array, ""]
    mode: str = eqx.field(static=True)
    alpha: float = eqx.field(static=True, default=0.25)


def tune_robust(
    params: SEAParams | None = None,
    *,
    key: PRNGKeyArray,
    n_train: int = 16,
    n_holdout: int = 16,
    mode: str = "worst",
    alpha: float = 0.25,
    n_particles: int = 20,
    n_iters: int = 40,
    nominal: Float[Array, " n_dims"] | None = None,
    population: dict | None = None,
) -> RobustResult:
    """Tune for the paper's patient and for a population, on the drive (module doc).

    Both runs are safe log-diagonal PSOs with the same budget (`n_particles` x
    `n_iters`); the robust swarm starts with the nominal optimum among its particles.
    `nominal` skips the nominal run (a particle already tuned for the paper's patient);
    `population` holds keywords of `sample_patients` (ranges of body mass, stature,
    grades, thresholds). Patients are drawn with independent keys for training and
    hold-out.
    """
    if mode not in MODES:
        raise ValueError(f"`mode` must be one of {MODES}; got {mode!r}")
    for name, v in (("n_train", n_train), ("n_holdout", n_holdout)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"`{name}` must be an int >= 1; got {v!r}")
    params = SEAParams() if params is None else params
    population = {} if population is None else dict(population)
    k_train, k_hold, k_nom, k_rob, k_init = jr.split(key, 5)
    train = sample_patients(k_train, n_train, **population)
    hold = sample_patients(k_hold, n_holdout, **population)
    task = pso_lqr_task(params, plant="stepper", parametrisation="log_diag", safe=True)
    options = PSOOptions(n_particles=n_particles, n_iters=n_iters, vectorized=True)
    if nominal is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SafetyWarning)  # reported per patient below
            nominal = tune_on_drive(task, key=k_nom, options=options, warn=False).position
    nominal = jnp.asarray(nominal)

    def fit(P):
        return population_fitness(task, train, P, mode=mode, alpha=alpha)[0]

    lo, hi = task.bounds
    init = jr.uniform(k_init, (n_particles, lo.shape[0]), minval=lo, maxval=hi, dtype=lo.dtype)
    init = init.at[0].set(nominal)
    res = pso(fit, lo, hi, key=k_rob, options=options, init_position=init)

    @eqx.filter_jit
    def score(task, pats, P):
        _, cost, m = population_fitness(task, pats, P, mode=mode, alpha=alpha)
        return cost, jnp.all(m >= 0, axis=-1)

    both = jnp.stack([nominal, res.best_position])
    # held-out and training patients scored in one call (one compilation)
    everyone = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), hold, train)
    cost, safe = score(task, everyone, both)
    h_cost, h_safe = cost[:n_holdout], safe[:n_holdout]
    t_cost, t_safe = cost[n_holdout:], safe[n_holdout:]
    agg = aggregate(t_cost, mode, alpha)
    return RobustResult(
        nominal_position=nominal, robust_position=res.best_position,
        train_nominal=agg[0], train_robust=agg[1],
        holdout_nominal=h_cost[:, 0], holdout_robust=h_cost[:, 1],
        holdout_safe_nominal=h_safe[:, 0], holdout_safe_robust=h_safe[:, 1],
        robust_feasible=jnp.all(t_safe[:, 1]), mode=mode, alpha=float(alpha),
    )  # fmt: skip


def holdout_summary(res: RobustResult) -> dict:
    """Mean and worst held-out cost of each controller, their safety counts, and the
    worst-case improvement `1 - worst_robust / worst_nominal` (eager)."""
    hn, hr = np.asarray(res.holdout_nominal), np.asarray(res.holdout_robust)
    return {
        "mean_nominal": float(hn.mean()), "mean_robust": float(hr.mean()),
        "worst_nominal": float(hn.max()), "worst_robust": float(hr.max()),
        "worst_case_improvement": float(1 - hr.max() / hn.max()),
        "safe_nominal": int(np.sum(res.holdout_safe_nominal)),
        "safe_robust": int(np.sum(res.holdout_safe_robust)), "n_holdout": int(hn.size),
    }  # fmt: skip
