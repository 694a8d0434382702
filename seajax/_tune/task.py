r"""The paper's PSO-LQR job as a library object, on the linear model or on the drive.

`pso_lqr_task(plant="linear")` is the benchmark task of `docs/pso_lqr_task.md`: the cost
of an LQI design computed exactly on the paper's linear model (`LQRTask`,
`seajax._tune.linear_task`). `pso_lqr_task(plant="stepper")` is the same job with the
gain acting on the nonlinear stepper drive, sampled, with a patient on the output plate
and the safety envelope measured (`StepperTask`, `seajax._tune.stepper_task`). Both have
`fitness`, `fitness_batch`, `bounds`, `weights` and `with_parametrisation`.
"""

from __future__ import annotations

from .._params import SEAParams
from .linear_task import FITNESS_RESIDUAL_TOL as FITNESS_RESIDUAL_TOL
from .linear_task import PARAMETRISATIONS as PARAMETRISATIONS
from .linear_task import LQRTask as LQRTask
from .linear_task import bryson_log_weights as bryson_log_weights
from .linear_task import linear_task
from .stepper_task import StepperTask as StepperTask
from .stepper_task import stepper_task

__all__ = ["LQRTask", "StepperTask", "pso_lqr_task", "PARAMETRISATIONS", "bryson_log_weights",
           "PLANTS"]

PLANTS = ("linear", "stepper")


def pso_lqr_task(
    params: SEAParams | None = None, *, plant: str = "linear", **options
) -> LQRTask | StepperTask:
    """The benchmark task (`docs/pso_lqr_task.md`) on `plant` `"linear"` or `"stepper"`.

    `options` are those of `linear_task` (`reference`, `horizon`, `dt`, `theta_start`,
    `theta_end`, `effort_weight`, `r_scale`, `parametrisation`) and, for the stepper,
    of `stepper_task` (`patient`, `safe`, `limits`, `substeps`).

    **Returns:** an `LQRTask` (linear) or a `StepperTask` (stepper); `task.fitness_batch`
    is the swarm fitness, `task.bounds` the box.
    """
    if plant not in PLANTS:
        raise ValueError(f"`plant` must be one of {PLANTS}; got {plant!r}")
    if plant == "linear":
        return linear_task(params, **options)
    return stepper_task(params, **options)
