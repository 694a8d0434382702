r"""Algebraic Riccati equations in pure JAX: one family, one result type.

- `care`: matrix sign function of the Hamiltonian with determinant scaling
  (Byers 1987; Kenney & Laub 1995), Newton-Kleinman polishing, implicit gradients.
- `dare`: the structured doubling algorithm (Chu, Fan & Lin 2005), Hewer polishing,
  implicit gradients.
- `care_batched`: the batched strategy of the CARE (particle axis internal, sweep
  inverse, repair by `care`), forward only.

All three return a `RiccatiSolution` whose flags mean the same (`_solution.py`), and take
`linsolve` with the one meaning of `seajax._linalg.solve`.
"""

# the private names below were importable from the former `riccati.py`: kept for importers
from ..._linalg.lyapunov import lyap_op as _lyap_op  # noqa: F401
from ..._linalg.lyapunov import solve_continuous_lyapunov as solve_continuous_lyapunov
from ..._linalg.lyapunov import solve_discrete_lyapunov as solve_discrete_lyapunov
from ..._linalg.lyapunov import stein_op as _stein_op  # noqa: F401
from ..._linalg.solve import LINSOLVES as LINSOLVES
from ..._linalg.solve import check_square as _check_square  # noqa: F401
from ..._linalg.solve import gauss_jordan as _gauss_jordan  # noqa: F401
from ..._linalg.solve import inv_logdet as _inv_logdet  # noqa: F401
from ..._linalg.solve import is_positive_definite as _leading_minors_positive  # noqa: F401
from ..._linalg.solve import solve as _solve  # noqa: F401
from ..._linalg.solve import solve_sym_operator as _solve_sym_operator  # noqa: F401
from ._checks import _check_are_args as _check_are_args
from ._checks import _check_finite as _check_finite
from ._checks import _check_iteration_args as _check_iteration_args
from ._checks import _check_r_numpy as _check_r_numpy
from ._checks import _diagnose as _diagnose
from ._checks import _is_traced as _is_traced
from ._checks import _maybe_throw as _maybe_throw
from ._solution import RESIDUAL_TOL as RESIDUAL_TOL
from ._solution import RiccatiSolution as RiccatiSolution
from ._solution import all_finite as _all_finite  # noqa: F401
from ._solution import fro as _fro  # noqa: F401
from ._solution import riccati_failures as riccati_failures
from ._solution import sym as _sym  # noqa: F401
from .batched import care_batched as care_batched
from .care import care as care
from .dare import dare as dare

__all__ = [
    "RiccatiSolution",
    "care",
    "dare",
    "care_batched",
    "solve_continuous_lyapunov",
    "solve_discrete_lyapunov",
    "riccati_failures",
]
