"""seajax: differentiable simulation, identification and LQR tuning of series elastic actuators.

Importing seajax first sets the XLA flag that keeps batched LAPACK calls from deadlocking
on small CPUs with jaxlib 0.10 (see `seajax/_xla.py`), the one that runs XLA's matrix
products on one thread (`SEAJAX_SERIAL_DOTS=0` keeps XLA's default), and, with
`SEAJAX_FAST_COMPILE=1`, the one that makes XLA compile faster. seajax does not switch JAX to
float64 by itself: entry points (the CLI, notebooks, tests) call
`jax.config.update("jax_enable_x64", True)`; all numbers in the docs are float64.
It turns JAX's persistent compilation cache on in a per-user folder unless the program
chose one (`seajax/_cache.py`; `SEAJAX_CACHE_DIR` moves it, `SEAJAX_CACHE_DIR=off` turns
it off).
"""

from ._xla import ensure_fast_compile_flags as _ensure_fast_compile_flags
from ._xla import ensure_safe_xla_flags as _ensure_safe_xla_flags
from ._xla import ensure_serial_dots_flag as _ensure_serial_dots_flag
from ._xla import release_compiled_code as release_compiled_code
from ._cache import compilation_cache_dir as compilation_cache_dir
from ._cache import configure_compilation_cache as configure_compilation_cache

_ensure_safe_xla_flags()
_ensure_serial_dots_flag()
_ensure_fast_compile_flags()
configure_compilation_cache()  # JAX's persistent cache in a per-user folder (`_cache.py`)

# --- plant ---
from ._params import SEAParams as SEAParams
from ._params import forearm_mass_from_body as forearm_mass_from_body
from ._plant.discretize import c2d as c2d
from ._plant.discretize import lsim as lsim
from ._plant.linear import LinearModel as LinearModel
from ._plant.linear import linear_model as linear_model
from ._plant.linear import mechanical_energy as mechanical_energy
from ._plant.linear import output_matrices as output_matrices
from ._plant.load import forearm_load as forearm_load
from ._plant.load import min_jerk_elbow as min_jerk_elbow
from ._plant.load import sinusoidal_elbow as sinusoidal_elbow
from ._plant.signals import ConstantInput as ConstantInput
from ._plant.signals import SampledInput as SampledInput
from ._plant.simulate import simulate as simulate
from ._plant.simulate import integrate as integrate
from ._plant.stepper import stall_force as stall_force
from ._plant.stepper import stepper_initial_state as stepper_initial_state
from ._plant.stepper import stepper_mechanical as stepper_mechanical
from ._plant.patient import Patient as Patient
from ._plant.patient import sample_patients as sample_patients
from ._plant.trials import MotionTrials as MotionTrials
from ._plant.trials import motion_trials as motion_trials

# --- control ---
from ._control.closed_loop import ClosedLoopResult as ClosedLoopResult
from ._control.closed_loop import closed_loop as closed_loop
from ._control.closed_loop import simulate_closed_loop as simulate_closed_loop
from ._control.controller import AbstractContinuousController as AbstractContinuousController
from ._control.controller import AbstractController as AbstractController
from ._control.controller import AbstractDiscreteController as AbstractDiscreteController
from ._control.controller import ControllerMatrices as ControllerMatrices
from ._control.controller import SampledStateFeedback as SampledStateFeedback
from ._control.controller import StateFeedback as StateFeedback
from ._control.controller import closed_loop_matrices as closed_loop_matrices
from ._control.controller import sea_lqr as sea_lqr
from ._control.scenario import ForearmLoad as ForearmLoad
from ._control.scenario import Scenario as Scenario
from ._control.scenario import SensorNoise as SensorNoise
from ._control.scenario import StepLoad as StepLoad
from ._control.scenario import StepReference as StepReference
from ._control.scenario import StrokeReference as StrokeReference
from ._control.batched import LQRBatch as LQRBatch
from ._control.batched import lqr_batched as lqr_batched
from ._control.lqr import LQRResult as LQRResult
from ._control.lqr import augment_integral as augment_integral
from ._control.lqr import dlqr as dlqr
from ._control.lqr import lqr as lqr
from ._control.lqr import reference_feedforward as reference_feedforward
from ._control.measures import CostMeasures as CostMeasures
from ._control.measures import StepInfo as StepInfo
from ._control.measures import cost_measures as cost_measures
from ._control.measures import effort as effort
from ._control.measures import iae as iae
from ._control.measures import ise as ise
from ._control.measures import ise_lyapunov as ise_lyapunov
from ._control.measures import itae as itae
from ._control.measures import itse as itse
from ._control.measures import overshoot as overshoot
from ._control.measures import peak_deflection as peak_deflection
from ._control.measures import peak_interaction_force as peak_interaction_force
from ._control.measures import rise_time as rise_time
from ._control.measures import settling_time as settling_time
from ._control.measures import steady_state_error as steady_state_error
from ._control.measures import step_info as step_info
from ._control.measures import weighted_sum as weighted_sum
from ._control.riccati import RiccatiSolution as RiccatiSolution
from ._control.riccati import care as care
from ._control.riccati import dare as dare
from ._control.riccati import riccati_failures as riccati_failures
from ._linalg.lyapunov import solve_continuous_lyapunov as solve_continuous_lyapunov
from ._linalg.lyapunov import solve_discrete_lyapunov as solve_discrete_lyapunov
from ._control.structure import ControllabilityReport as ControllabilityReport
from ._control.structure import ctrb as ctrb
from ._control.structure import is_detectable as is_detectable
from ._control.structure import is_stabilizable as is_stabilizable
from ._control.structure import matrix_rank as matrix_rank
from ._control.structure import obsv as obsv
from ._control.structure import sea_controllability as sea_controllability

# --- tuning ---
from ._control.exact_cost import closed_loop_recurrence as closed_loop_recurrence
from ._control.exact_cost import exact_cost as exact_cost
from ._control.exact_cost import exact_cost_batched as exact_cost_batched
from ._control.exo import ExoSignal as ExoSignal
from ._control.exo import ramp_signal as ramp_signal
from ._control.exo import sine_signal as sine_signal
from ._control.exo import step_signal as step_signal
from ._control.riccati import care_batched as care_batched
from ._linalg.lyapunov import stein_quadratic as stein_quadratic
from ._linalg.lyapunov import stein_sum as stein_sum
from ._tune.checkpoint import CheckpointError as CheckpointError
from ._tune.checkpoint import ProgressBar as ProgressBar
from ._tune.checkpoint import load_checkpoint as load_checkpoint
from ._tune.checkpoint import save_checkpoint as save_checkpoint
from ._tune.options import PSOOptions as PSOOptions
from ._tune.pso import PSOResult as PSOResult
from ._tune.pso import pso as pso
from ._tune.pso import pso_resumable as pso_resumable
from ._tune.pso import pso_run as pso_run
from ._tune.swarm import PSOState as PSOState
from ._tune.swarm import pso_ask as pso_ask
from ._tune.swarm import pso_init as pso_init
from ._tune.swarm import pso_tell as pso_tell
from ._tune.refine import RefineResult as RefineResult
from ._tune.refine import refine as refine
from ._tune.refine import refine_lqr as refine_lqr
from ._tune.refine import refine_resumable as refine_resumable
from ._tune.sweep import batched_fitness as batched_fitness
from ._tune.sweep import device_mesh as device_mesh
from ._tune.sweep import evaluate_points as evaluate_points
from ._tune.sweep import pso_sweep as pso_sweep
from ._tune.task import LQRTask as LQRTask
from ._tune.task import StepperTask as StepperTask
from ._tune.task import bryson_log_weights as bryson_log_weights
from ._tune.task import pso_lqr_task as pso_lqr_task
from ._tune.constraints import feasibility_fitness as feasibility_fitness
from ._tune.constraints import decode_feasibility as decode_feasibility
from ._tune.safe import DriveTuning as DriveTuning
from ._tune.safe import SafetyWarning as SafetyWarning
from ._tune.safe import safe_default as safe_default
from ._tune.safe import tune_on_drive as tune_on_drive
from ._tune.robust import RobustResult as RobustResult
from ._tune.robust import tune_robust as tune_robust
from ._tune.table7 import Table7 as Table7
from ._tune.table7 import default_scenarios as default_scenarios
from ._tune.table7 import plot_fig11 as plot_fig11
from ._tune.table7 import table7 as table7

# --- identification: `seajax.ident` is a subpackage, imported on first use
# (`seajax.ident` or `import seajax.ident`): it pulls in SciPy and optimistix, which
# tuning does not need, and `import seajax` stays about 0.5 s lighter. The names of the
# top level that build on it (the bench record, tuning on an identified model, the
# design pipeline) are imported on first use too (`__getattr__` below).
_ON_FIRST_USE = {
    "bench_record": "._tune.bench",
    "DitheredController": "._tune.bench",
    "IdentifiedTask": "._tune.identified",
    "ModelTuning": "._tune.identified",
    "DriveCheck": "._tune.identified",
    "identified_task": "._tune.identified",
    "tune_on_model": "._tune.identified",
    "verify_on_drive": "._tune.identified",
    "design_pipeline": "._tune.pipeline",
    "PipelineResult": "._tune.pipeline",
}

# --- errors and warnings (docs/errors.md) ---
from ._io import OutputPathError as OutputPathError
from ._precision import PrecisionWarning as PrecisionWarning

# --- design ---
from ._design.codesign import CoDesignResult as CoDesignResult
from ._design.codesign import CoDesignTask as CoDesignTask
from ._design.codesign import check_on_stepper as check_on_stepper
from ._design.codesign import codesign_task as codesign_task
from ._design.codesign import evaluate_design as evaluate_design
from ._design.codesign import optimise_codesign as optimise_codesign
from ._design.codesign import paper_trials as paper_trials
from ._design.codesign import pso_codesign as pso_codesign
from ._design.pareto import ParetoFront as ParetoFront
from ._design.pareto import pareto_figure as pareto_figure
from ._design.pareto import pareto_sweep as pareto_sweep
from ._design.deploy import DiscreteController as DiscreteController
from ._design.c_export import c_header as c_header
from ._design.deploy import discrete_closed_loop as discrete_closed_loop
from ._design.deploy import discretize_lqg as discretize_lqg
from ._design.c_export import export_c_header as export_c_header
from ._design.deploy import export_json as export_json
from ._design.deploy import load_json as load_json
from ._design.observer import LQEResult as LQEResult
from ._design.observer import LQGController as LQGController
from ._design.observer import dlqe as dlqe
from ._design.observer import lqe as lqe
from ._design.observer import lqg_closed_loop as lqg_closed_loop
from ._design.observer import lqg_matrices as lqg_matrices
from ._design.observer import sea_lqg as sea_lqg
from ._design.safety import CONSTRAINTS as CONSTRAINTS
from ._design.safety import SafeDesign as SafeDesign
from ._design.safety import SafetyLimits as SafetyLimits
from ._design.safety import SafetyReport as SafetyReport
from ._design.safety import bandwidth as bandwidth
from ._design.safety import safety_penalty as safety_penalty
from ._design.safety import safety_report as safety_report
from ._design.safety import select_safe as select_safe

__version__ = "0.1.0"


def __getattr__(name):
    import importlib

    if name == "ident":
        return importlib.import_module(".ident", __name__)
    if name in _ON_FIRST_USE:  # they build on seajax.ident (comment above)
        value = getattr(importlib.import_module(_ON_FIRST_USE[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'seajax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | {"ident"} | set(_ON_FIRST_USE))
