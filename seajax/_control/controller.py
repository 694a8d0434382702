r"""The controller interface of the closed-loop engine, and state feedback (LQR/LQI).

A controller is an `eqx.Module` with a state `c` (`n_c`, possibly empty) that reads the
plant through its sensors and the reference `r` (m) and commands the motor force `u` (N):

- `measure(x, v) -> y`: its sensors, from the plant's mechanical state
  `x = [x1, v1, x2, v2]` (m, m/s) and the sensor noise `v` (`n_v`);
- continuous time (`AbstractContinuousController`): $u = \mathrm{output}(c, y, r)$ before
  saturation, $\dot c = \mathrm{dynamics}(c, y, r, u)$ with `u` the applied (saturated)
  force; a linear one also gives `linear()`, its `ControllerMatrices`, from which the
  exact path forms the closed loop (`ControllerMatrices.close`);
- discrete time (`AbstractDiscreteController`): every `dt` seconds
  `step(c, y, r) -> (c_next, u, v)` with `u` the force it outputs and held until the next
  sample and `v` its command before its own limit;
- `init()`: the state at rest; `integrator(c)`: the integral-action part `xi` (m s).

Implemented by `StateFeedback` (`sea_lqr`), `seajax.LQGController` (`sea_lqg`) and
`seajax.DiscreteController` (`discretize_lqg`).

State feedback (state `s = [x; xi]`): $u = -K\,[x + n;\ \xi] + k_r r$,
$\dot\xi = C_i x - r$. Two tracking designs (paper_notes.md item 16): integral action
(LQI: `C_i = [0, 0, 1, 0]`, `k_r = 0`) and reference feed-forward (`n_i = 0`,
$k_r = N_u + K N_x$, see `reference_feedforward`).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._params import SEAParams
from .._plant.linear import linear_model
from .lqr import LQRResult, lqr, reference_feedforward

__all__ = [
    "AbstractController",
    "AbstractContinuousController",
    "AbstractDiscreteController",
    "ControllerMatrices",
    "StateFeedback",
    "SampledStateFeedback",
    "sea_lqr",
    "closed_loop_matrices",
    "TRACKED_OUTPUT",
]

# y = x2, end-effector position (m); NumPy, so that importing seajax starts no JAX backend
TRACKED_OUTPUT = np.array([[0.0, 0.0, 1.0, 0.0]])


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


class ControllerMatrices(eqx.Module):
    r"""The linear form of a controller in the unsaturated loop.

    $$\dot c = A c + B_y y + B_r r,\qquad u = C c + D_y y + D_r r,\qquad y = C_y x + D_v v$$

    (`x` the plant's mechanical state, `v` the sensor noise; a controller whose dynamics
    read the applied force has it substituted by `u`, exact without saturation).
    """

    A: Float[Array, "n_c n_c"]
    B_y: Float[Array, "n_c n_y"]
    B_r: Float[Array, "n_c 1"]
    C: Float[Array, "1 n_c"]
    D_y: Float[Array, "1 n_y"]
    D_r: Float[Array, "1 1"]  # N/m
    C_y: Float[Array, "n_y 4"]
    D_v: Float[Array, "n_y n_v"]

    def close(
        self, A: Float[Array, "4 4"], B_u: Float[Array, "4 1"], B_d: Float[Array, "4 1"]
    ) -> tuple[Float[Array, "n_s n_s"], Float[Array, "n_s n_w"]]:
        r"""The loop around the plant $\dot x = Ax + B_u u + B_d F_{load}$:
        $\dot s = A_{cl} s + B_w w$, $s = [x; c]$, $w = [r, F_{load}, v]$,

        $$A_{cl} = \begin{bmatrix} A + B_u D_y C_y & B_u C\\ B_y C_y & A_c\end{bmatrix},\quad
          B_w = \begin{bmatrix} B_u D_r & B_d & B_u D_y D_v\\ B_r & 0 & B_y D_v\end{bmatrix}.$$
        """
        zero = jnp.zeros((self.A.shape[0], 1), A.dtype)
        Acl = jnp.block([[A + B_u @ (self.D_y @ self.C_y), B_u @ self.C],
                         [self.B_y @ self.C_y, self.A]])  # fmt: skip
        Bw = jnp.block([[B_u @ self.D_r, B_d, B_u @ (self.D_y @ self.D_v)],
                        [self.B_r, zero, self.B_y @ self.D_v]])  # fmt: skip
        return Acl, Bw


class AbstractController(eqx.Module):
    """What every controller gives the engine (see the module doc)."""

    @abc.abstractmethod
    def init(self) -> Float[Array, " n_c"]:
        """The controller state at rest."""

    @abc.abstractmethod
    def measure(self, x: Float[Array, " 4"], v: Float[Array, " n_v"]) -> Float[Array, " n_y"]:
        """The sensors `y` from the mechanical state `x` (m, m/s) and the noise `v`."""

    @abc.abstractmethod
    def integrator(self, c: Float[Array, " n_c"]) -> Float[Array, " n_i"]:
        """The integral-action part `xi` of the state (m s; empty without integrator)."""

    @property
    @abc.abstractmethod
    def n_v(self) -> int:
        """The number of sensor-noise channels."""

    def check(self) -> None:
        """Raise `ValueError` for a malformed controller (called by the engine)."""


class AbstractContinuousController(AbstractController):
    """A continuous-time controller: `output` and `dynamics` (module doc)."""

    @abc.abstractmethod
    def output(self, c, y, r) -> Float[Array, " 1"]:
        """The force command before saturation, N."""

    @abc.abstractmethod
    def dynamics(self, c, y, r, u) -> Float[Array, " n_c"]:
        """$\\dot c$, given the applied force `u` (N)."""

    def linear(self) -> ControllerMatrices | None:
        """The `ControllerMatrices` of a linear controller (`None`: not linear)."""
        return None


class AbstractDiscreteController(AbstractController):
    """A sampled controller: `step` every `dt` seconds, the force held in between."""

    dt: eqx.AbstractVar[Float[Array, ""]]

    @abc.abstractmethod
    def step(self, c, y, r) -> tuple[Float[Array, " n_c"], Float[Array, ""], Float[Array, ""]]:
        """One sample: `(c, y, r) -> (c_next, u (N), command before its own limit (N))`."""


class _StateFeedbackSensors(AbstractController):
    """What state feedback reads and holds, continuous or sampled: the measured state
    `x + v` (`n_v = 4`) and the tracked output `C_int x` without noise; its state is the
    integrator `xi` (`n_i` entries)."""

    K: eqx.AbstractVar[Float[Array, "n_u n_s"]]
    C_int: eqx.AbstractVar[Float[Array, "n_i n_x"]]

    @property
    def n_i(self) -> int:
        return self.C_int.shape[0]

    @property
    def n_v(self) -> int:
        return 4

    def check(self) -> None:
        if self.K.shape != (1, 4 + self.n_i):
            raise ValueError(
                f"`controller.K` must have shape (1, {4 + self.n_i}); got {self.K.shape}"
            )

    def init(self):
        return jnp.zeros(self.n_i, self.K.dtype)

    def measure(self, x, v):
        return jnp.concatenate([x + v, self.C_int @ x])

    def integrator(self, c):
        return c


class StateFeedback(_StateFeedbackSensors, AbstractContinuousController):
    r"""State feedback with optional integral action and reference gain.

    $u = -K [x + n; \xi] + k_r r$, $\dot\xi = C_i x - r$ (before saturation).

    Its sensors (`measure`) are the measured state $x + n$, noise `n` (`n_v = 4`), and
    the tracked output $C_i x$, read without noise: the integrator integrates the true
    tracking error, the scenario's noise enters through the feedback only.

    **Fields:** `K` `(1, n_x + n_i)` (N/m, N s/m, N/(m s)), `k_r` `(1,)` (N/m),
    `C_int` `(n_i, n_x)` (`n_i = 0` for no integrator), `design` (the `LQRResult`
    behind `K`, or `None`).
    """

    K: Float[Array, "n_u n_s"]
    k_r: Float[Array, " n_u"]
    C_int: Float[Array, "n_i n_x"]
    design: LQRResult | None = None

    def __call__(self, x, xi, r):
        s = jnp.concatenate([x, xi])
        return -self.K @ s + self.k_r * r

    def output(self, c, y, r):
        return self(y[:4], c, r)

    def dynamics(self, c, y, r, u):
        return y[4:] - r

    def linear(self) -> ControllerMatrices:
        ni, dt = self.n_i, self.K.dtype
        Kx, Ki = self.K[:, :4], self.K[:, 4:]
        eye4 = jnp.eye(4, dtype=dt)
        return ControllerMatrices(
            A=jnp.zeros((ni, ni), dt),
            B_y=jnp.concatenate([jnp.zeros((ni, 4), dt), jnp.eye(ni, dtype=dt)], axis=1),
            B_r=-jnp.ones((ni, 1), dt), C=-Ki,
            D_y=jnp.concatenate([-Kx, jnp.zeros((1, ni), dt)], axis=1),
            D_r=self.k_r[:, None],
            C_y=jnp.concatenate([eye4, self.C_int.astype(dt)], axis=0),
            D_v=jnp.concatenate([eye4, jnp.zeros((ni, 4), dt)], axis=0),
        )  # fmt: skip


class SampledStateFeedback(_StateFeedbackSensors, AbstractDiscreteController):
    r"""State feedback run as a drive runs it: sampled every `dt`, the force held between.

    At sample $k$: $u_k = \mathrm{sat}_{u_{max}}(-K[x_k + n_k; \xi_k] + k_r r_k)$, then
    $\xi_{k+1} = \xi_k + dt\,(C_i x_k - r_k)$ (the integrator of the continuous LQI as
    a forward-Euler sum of the true tracking error, read without noise as in
    `StateFeedback`). The digital emulation of a continuous design: with the loop an order
    of magnitude slower than the sample rate it behaves as the continuous one.

    **Fields:** `K` `(1, 4 + n_i)`, `k_r` `(1,)`, `C_int` `(n_i, 4)` (as `StateFeedback`),
    `dt` (s), `u_max` (N, the controller's own output limit; `inf` for none).
    """

    K: Float[Array, "n_u n_s"]
    k_r: Float[Array, " n_u"]
    C_int: Float[Array, "n_i n_x"]
    dt: Float[Array, ""] = eqx.field(converter=_f)
    u_max: Float[Array, ""] = eqx.field(converter=_f, default=float("inf"))

    @classmethod
    def from_continuous(cls, controller: StateFeedback, dt, u_max=float("inf")):
        """The sampled form of a continuous `StateFeedback` (same gains)."""
        return cls(K=controller.K, k_r=controller.k_r, C_int=controller.C_int, dt=dt,
                   u_max=u_max)  # fmt: skip

    def step(self, c, y, r):
        v = -self.K @ jnp.concatenate([y[:4], c]) + self.k_r * r
        u = jnp.clip(v, -self.u_max, self.u_max)
        return c + self.dt * (y[4:] - r), u[0], v[0]


def sea_lqr(
    params: SEAParams,
    Q: Float[Array, "n_s n_s"],
    R: Float[Array, "1 1"],
    *,
    tracking: str = "integral",
    include_rotor: bool = False,
    newton_steps: int = 1,
    throw: bool = True,
) -> StateFeedback:
    r"""Design the SEA's LQR for end-effector position tracking (Eqs. 27-28).

    The design model is `linear_model(params, include_rotor=...)` with the control
    column `F_m` only (paper_notes.md item 3).

    - `tracking="integral"` (LQI): augmented state `[x1, v1, x2, v2, xi]`,
      $\dot\xi = x_2 - r$; `Q` is 5x5. This is the PSO benchmark's design.
    - `tracking="feedforward"`: `Q` is 4x4, $u = N_u r - K(x - N_x r)$.
    - `tracking="none"`: pure regulator (the paper's Eq. 27 as written), `Q` 4x4, `k_r=0`.

    `R` is 1x1 (N^-2 in the cost). Differentiable in `params`, `Q` and `R`.
    """
    if tracking not in ("integral", "feedforward", "none"):
        raise ValueError(
            f"`tracking` must be 'integral', 'feedforward' or 'none'; got {tracking!r}"
        )
    model = linear_model(params, include_rotor=include_rotor)
    A, Bu = model.A, model.B_control
    C = jnp.asarray(TRACKED_OUTPUT, A.dtype)
    R = jnp.atleast_2d(_f(R))
    if tracking == "integral":
        res = lqr(A, Bu, Q, R, integral_action=C, newton_steps=newton_steps, throw=throw)
        return StateFeedback(K=res.K, k_r=jnp.zeros(1, A.dtype), C_int=C, design=res)
    res = lqr(A, Bu, Q, R, newton_steps=newton_steps, throw=throw)
    if tracking == "feedforward":
        Nx, Nu = reference_feedforward(A, Bu, C)
        k_r = (Nu + res.K @ Nx)[:, 0]
    else:
        k_r = jnp.zeros(1, A.dtype)
    return StateFeedback(K=res.K, k_r=k_r, C_int=jnp.zeros((0, 4), A.dtype), design=res)


def closed_loop_matrices(
    A: Float[Array, "n_x n_x"],
    B_u: Float[Array, "n_x 1"],
    B_d: Float[Array, "n_x 1"],
    controller: StateFeedback,
) -> tuple[Float[Array, "n_s n_s"], Float[Array, "n_s 6"]]:
    r"""The linear closed loop $\dot s = A_{cl} s + B_w w$, $w = [r, F_{load}, n]$.

    $A_{cl} = A_a - B_a K$ with $A_a = [[A, 0], [C_i, 0]]$, $B_a = [B_u; 0]$;
    $B_w = [B_a k_r - [0; 1],\ [B_d; 0],\ -B_a K_x]$ ($K_x$ the first `n_x` columns of `K`):
    `controller.linear().close(A, B_u, B_d)`.
    """
    return controller.linear().close(A, B_u, B_d)
