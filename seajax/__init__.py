"""seajax: differentiable simulation, identification and LQR tuning of series elastic actuators.

Importing seajax first sets the XLA flag that keeps batched LAPACK calls from deadlocking
on small CPUs with jaxlib 0.10 (see `seajax/_xla.py`). seajax does not switch JAX to
float64 by itself: entry points (the CLI, notebooks, tests) call
`jax.config.update("jax_enable_x64", True)`; all numbers in the docs are float64.
"""

from ._xla import ensure_safe_xla_flags as _ensure_safe_xla_flags

_ensure_safe_xla_flags()

# --- plant (issue 2) ---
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
from ._plant.trials import MotionTrials as MotionTrials
from ._plant.trials import motion_trials as motion_trials

# --- control (issue 3) ---

# --- tuning (issue 4) ---

# --- identification (issue 5): `seajax.ident` is a subpackage ---

__version__ = "0.1.0"
