"""The linear two-mass SEA model (paper Eqs. 12-20, paper_notes.md items 1-2 fixed)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._params import LINEAR_FIELDS, ROTOR_FIELDS, SEAParams, check_params, require_unbatched

__all__ = ["linear_model", "linear_field", "LinearModel", "output_matrices", "mechanical_energy"]

STATE_NAMES = ("x1", "v1", "x2", "v2")
INPUT_NAMES = ("F_m", "F_load")


class LinearModel(eqx.Module):
    """Continuous-time state space `x' = A x + B u`, `y = C x + D u` of the SEA.

    Unpacks as `A, B = linear_model(params)`; `C` and `D` are the identification outputs
    (see `output_matrices`). State `[x1, v1, x2, v2]` (m, m/s), inputs `[F_m, F_load]` (N).
    """

    A: Float[Array, "4 4"]
    B: Float[Array, "4 2"]
    C: Float[Array, "n_y 4"]
    D: Float[Array, "n_y 2"]

    def __iter__(self):
        return iter((self.A, self.B))

    @property
    def B_control(self) -> Float[Array, "4 1"]:
        """The control column (motor force `F_m`) of `B`."""
        return self.B[:, :1]

    @property
    def B_disturbance(self) -> Float[Array, "4 1"]:
        """The disturbance column (forearm load `F_load`) of `B` (paper_notes.md item 3)."""
        return self.B[:, 1:]


def linear_model(params: SEAParams, *, include_rotor: bool = False) -> LinearModel:
    r"""The SEA's linear state space, paper Eqs. 12-20 with paper_notes.md items 1-2 fixed.

    $$M_1 \ddot x_1 + 2C_1(\dot x_1 - \dot x_2) + 4k(x_1 - x_2) = F_m \quad (13)$$
    $$M_{23}\ddot x_2 - 2C_1\dot x_1 + (2C_1 + C_2)\dot x_2 - 4k(x_1 - x_2) = F_{load} \quad (12)$$

    with $M_{23} = M_2 + M_3$.

    The output-plate damping is `-(2 C1 + C2)/(M2 + M3)` (Eq. 12, passive), not
    Eq. 17's `(C2 - 2 C1)/(M2 + M3)` (paper_notes.md item 1); `B` keeps both input columns
    (Eq. 18, paper_notes.md item 2), `F_load` entering the output mass.

    **Arguments:**

    - `params`: a `SEAParams`.
    - `include_rotor`: if `True`, the carriage also carries the motor rotor reflected
      through a rigid lead screw: mass `M1 + eta J / rho^2` and a viscous friction to
      ground `eta b / rho^2` (N s/m), with `rho = lead / (2 pi)`. This is
      the linearisation of the stepper plant in torque mode, for designing a controller
      that will run on `simulate(..., model="stepper")`. `F_m` is then the screw force
      `2 pi eta T / lead`. Default `False`: the paper's model.

    **Returns:** a `LinearModel` (`A`: 4x4, `B`: 4x2, `C`, `D` as in `output_matrices`);
    `A, B = linear_model(params)` unpacks.

    **Raises:** `TypeError` if `params` is not a `SEAParams`; `ValueError` if it is
    batched (a field with a batch axis: map with `jax.vmap`) or, for concrete values, a
    field it reads breaks its rule (e.g. a mass <= 0). For traced values (under `jit`,
    `vmap`, `grad`) the same rules are checked at run time (`eqx.error_if`, a
    `RuntimeError` naming the field).
    """
    require_unbatched(params, "linear_model")
    A, B = _matrices(params, include_rotor)
    A, B = check_params(params, (A, B), LINEAR_FIELDS + (ROTOR_FIELDS if include_rotor else ()))
    C, D = output_matrices()
    return LinearModel(A=A, B=B, C=C, D=D)


def _matrices(params: SEAParams, include_rotor: bool = False) -> tuple[Array, Array]:
    """`A, B` of `linear_model` without its checks (for vector fields called every step)."""
    m1 = params.m1
    c_ground = jnp.zeros_like(params.m1)
    if include_rotor:
        rho = params.screw_ratio
        m1 = m1 + params.efficiency * params.rotor_inertia / rho**2
        c_ground = params.efficiency * params.rotor_friction / rho**2
    mo = params.m_out
    k4, c1, c2 = 4 * params.k, 2 * params.c1, params.c2
    z, o = jnp.zeros_like(m1), jnp.ones_like(m1)
    A = jnp.stack(
        [
            jnp.stack([z, o, z, z]),
            jnp.stack([-k4 / m1, -(c1 + c_ground) / m1, k4 / m1, c1 / m1]),
            jnp.stack([z, z, z, o]),
            jnp.stack([k4 / mo, c1 / mo, -k4 / mo, -(c1 + c2) / mo]),
        ]
    )
    B = jnp.stack(
        [
            jnp.stack([z, z]),
            jnp.stack([o / m1, z]),
            jnp.stack([z, z]),
            jnp.stack([z, o / mo]),
        ]
    )
    return A, B


def output_matrices(outputs: str = "velocities") -> tuple[Array, Array]:
    """Output matrices `C, D` of the linear model.

    - `"velocities"` (default): `y = [v1, v2]`, the carriage and output-plate velocities,
      the identification outputs (paper Sec. 3.1; its "M2 and M3" move as one body, so
      seajax reads them as the carriage and the output, paper_notes.md item 10).
    - `"positions"`: `y = [x1, x2]`.
    - `"deflection"`: `y = [x1, x1 - x2]`, motor encoder and spring deflection (the
      realistic sensor set for an observer).
    - `"full"`: `y = x` (Eq. 20).
    """
    table = {
        "velocities": [[0, 1, 0, 0], [0, 0, 0, 1]],
        "positions": [[1, 0, 0, 0], [0, 0, 1, 0]],
        "deflection": [[1, 0, 0, 0], [1, 0, -1, 0]],
        "full": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    }
    if outputs not in table:
        raise ValueError(f"`outputs` must be one of {sorted(table)}; got {outputs!r}")
    C = jnp.asarray(table[outputs], dtype=jnp.result_type(float))
    return C, jnp.zeros((C.shape[0], 2), dtype=C.dtype)


def mechanical_energy(params: SEAParams, x: Float[Array, "... 4"]) -> Float[Array, "..."]:
    """Kinetic plus spring energy of the two-mass state `[x1, v1, x2, v2]`, J."""
    x1, v1, x2, v2 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    return 0.5 * params.m1 * v1**2 + 0.5 * params.m_out * v2**2 + 2 * params.k * (x1 - x2) ** 2


def linear_field(t, x: Float[Array, " 4"], u: Float[Array, " 2"], params: SEAParams) -> Array:
    """Vector field `x' = A x + B u` of the linear SEA (no limits), for the diffrax adapter.

    The values are unchecked (it runs at every solver step: `simulate` checks `params`
    once per call); the shapes are checked (free, at trace time)."""
    if jnp.shape(x) != (4,) or jnp.shape(u) != (2,):
        raise ValueError(
            f"`x` and `u` must have shapes (4,) and (2,); got {jnp.shape(x)} and {jnp.shape(u)}"
        )
    A, B = _matrices(params)
    return A @ x + B @ u
