r"""Robust tuning over a population of patients (beyond the paper).

A patient changes the forearm load of Eq. 21: the forearm mass (2.2 % of a body mass of
40-120 kg, paper Sec. 2.3 [29]) and the speed of the elbow movement (a flexion from
30 deg at a constant rate; rehabilitation movements are slow, so a full 120 deg sweep
takes 1 to 2.5 s, and the 1 s horizon sees its first part). The actuator, the reference
and the cost are the benchmark task's (`pso_lqr_task`). Robust tuning minimises the mean
or the worst case of the task cost over a training batch of patients, vmapped; it is
compared with nominal tuning (the paper's single 2.1 kg forearm) on held-out patients.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, Float, PRNGKeyArray

from .._params import SEAParams
from .options import PSOOptions
from .pso import pso
from .task import LQRTask, pso_lqr_task

__all__ = ["Patients", "sample_patients", "patient_tasks", "population_cost", "RobustResult",
           "tune_robust"]

_DEG = math.pi / 180


class Patients(eqx.Module):
    """A batch of patients: body mass (kg), forearm mass (kg), 30->150 deg duration (s)."""

    body_mass: Float[Array, " patients"]
    forearm_mass: Float[Array, " patients"]
    move_duration: Float[Array, " patients"]

    def __len__(self) -> int:
        return int(self.body_mass.shape[0])


def sample_patients(
    key: PRNGKeyArray,
    n: int,
    *,
    body_mass: tuple[float, float] = (40.0, 120.0),
    forearm_fraction: float = 0.022,
    move_duration: tuple[float, float] = (1.0, 2.5),
) -> Patients:
    """`n` patients, body mass and movement duration uniform in their ranges (kg, s)."""
    if n < 1:
        raise ValueError(f"`n` must be >= 1; got {n}")
    for name, (lo, hi) in (("body_mass", body_mass), ("move_duration", move_duration)):
        if not (0 < lo <= hi):
            raise ValueError(f"`{name}` must be a range (low, high) with 0 < low <= high; "
                             f"got {(lo, hi)}")
    k1, k2 = jr.split(key)
    bm = jr.uniform(k1, (n,), minval=body_mass[0], maxval=body_mass[1])
    dur = jr.uniform(k2, (n,), minval=move_duration[0], maxval=move_duration[1])
    return Patients(body_mass=bm, forearm_mass=forearm_fraction * bm, move_duration=dur)


def patient_tasks(
    patients: Patients, params: SEAParams | None = None, *, parametrisation: str = "log_diag",
    horizon: float = 1.0,
) -> LQRTask:
    """One benchmark task per patient, stacked along a leading axis (for `jax.vmap`)."""
    params = SEAParams() if params is None else params
    tasks = []
    for m, dur in zip(patients.forearm_mass.tolist(), patients.move_duration.tolist()):
        theta_end = 30 * _DEG + 120 * _DEG * horizon / dur
        tasks.append(pso_lqr_task(params.replace(forearm_mass=m), theta_end=theta_end,
                                  horizon=horizon, parametrisation=parametrisation))
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *tasks)


def population_cost(
    p: Float[Array, " n_dims"], tasks: LQRTask, *, mode: str = "mean"
) -> Float[Array, ""]:
    """Mean or worst-case (`mode="worst"`) task cost of particle `p` over stacked `tasks`."""
    if mode not in ("mean", "worst"):
        raise ValueError(f"`mode` must be 'mean' or 'worst'; got {mode!r}")
    costs = jax.vmap(lambda t: t.fitness(p))(tasks)
    return jnp.mean(costs) if mode == "mean" else jnp.max(costs)


class RobustResult(eqx.Module):
    """Nominal against robust tuning, both scored on held-out patients.

    Fields: the two best particles, and per held-out patient the cost of each
    (`holdout_nominal`, `holdout_robust`), plus the training-set objective of each.
    """

    nominal_position: Float[Array, " n_dims"]
    robust_position: Float[Array, " n_dims"]
    train_nominal: Float[Array, ""]
    train_robust: Float[Array, ""]
    holdout_nominal: Float[Array, " patients"]
    holdout_robust: Float[Array, " patients"]
    mode: str = eqx.field(static=True)


def tune_robust(
    params: SEAParams | None = None,
    *,
    key: PRNGKeyArray,
    n_train: int = 32,
    n_holdout: int = 32,
    mode: str = "mean",
    n_particles: int = 20,
    n_iters: int = 100,
    body_mass: tuple[float, float] = (40.0, 120.0),
    forearm_fraction: float = 0.022,
) -> RobustResult:
    """Tune the log-diagonal LQR weights for the nominal patient and for a population.

    Both PSO runs (same budget) use the `"log_diag"` parametrisation. The nominal run sees
    only the paper's patient (2.1 kg forearm, 1 s sweep); the robust run minimises
    `population_cost(..., mode)` over `n_train` sampled patients, with the nominal optimum
    as one of its initial particles (so it is never worse on its own objective). Both are
    then scored on `n_holdout` new patients.
    """
    if mode not in ("mean", "worst"):
        raise ValueError(f"`mode` must be 'mean' or 'worst'; got {mode!r}")
    params = SEAParams() if params is None else params
    k_train, k_hold, k_pso = jr.split(key, 3)
    train = patient_tasks(sample_patients(k_train, n_train, body_mass=body_mass,
                                          forearm_fraction=forearm_fraction), params)
    hold = patient_tasks(sample_patients(k_hold, n_holdout, body_mass=body_mass,
                                         forearm_fraction=forearm_fraction), params)
    nominal = pso_lqr_task(params, parametrisation="log_diag")
    lo, hi = nominal.bounds
    options = PSOOptions(n_particles=n_particles, n_iters=n_iters, vectorized=True)
    res_nom = pso(lambda P: nominal.fitness_batch(P), lo, hi, key=k_pso, options=options)

    def robust_fit(P):
        costs = jax.vmap(lambda t: t.fitness_batch(P))(train)  # (patients, particles)
        return jnp.mean(costs, 0) if mode == "mean" else jnp.max(costs, 0)

    # the robust swarm starts with the nominal optimum among its particles, so the robust
    # result is never worse than nominal tuning on the robust (training) objective
    k_init, k_pso2 = jr.split(k_pso)
    init = jr.uniform(k_init, (n_particles, lo.shape[0]), minval=lo, maxval=hi, dtype=lo.dtype)
    init = init.at[0].set(res_nom.best_position)
    res_rob = pso(robust_fit, lo, hi, key=k_pso2, options=options, init_position=init)

    @jax.jit
    def score(P, tasks):  # (2, n_dims) particles -> (patients, 2) costs, the fast path
        return jax.vmap(lambda t: t.fitness_batch(P))(tasks)

    both = jnp.stack([res_nom.best_position, res_rob.best_position])
    h = score(both, hold)
    tr = score(both, train)
    agg = jnp.mean if mode == "mean" else jnp.max
    return RobustResult(
        nominal_position=res_nom.best_position,
        robust_position=res_rob.best_position,
        train_nominal=agg(tr[:, 0]),
        train_robust=agg(tr[:, 1]),
        holdout_nominal=h[:, 0],
        holdout_robust=h[:, 1],
        mode=mode,
    )
