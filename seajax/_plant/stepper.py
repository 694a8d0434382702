r"""The two-phase hybrid stepper, lead screw and two-mass spring system (paper Eqs. 1-13).

State (7): `[i_a, i_b, theta, omega, x2, v2, phi]`: phase currents (A), rotor angle (rad)
and speed (rad/s), output-plate position (m) and velocity (m/s), and the commanded
electrical angle of the microstepping drive (rad; constant in torque mode).

Corrected equations (paper_notes.md item 5): the phase-b back-emf is the cosine term (Eq. 2, not
Eq. 4's repeated sine), the phase torques add as in Eq. 7 (not Eqs. 8-10's average),
and the rotor has viscous friction and a detent torque:

$$L \dot i_a = V_a - R i_a + k_m \omega \sin(N_r\theta),\qquad
  L \dot i_b = V_b - R i_b - k_m \omega \cos(N_r\theta)$$
$$T_m = -k_m i_a \sin(N_r\theta) + k_m i_b \cos(N_r\theta),\qquad
  T_{det} = -T_d \sin(4 N_r \theta)$$

Lead screw: a *rigid kinematic tie* $x_1 = \rho\theta$, $\rho = \mathrm{lead}/2\pi$, with
constant efficiency $\eta$: the screw delivers $F = \eta T_{screw}/\rho$ (paper_notes.md item 4,
`F = 2 pi eta T / lead`). The carriage therefore has no state of its own, and its mass
and the spring/damper/end-stop forces reflect onto the rotor:

$$(J + M_1\rho^2/\eta)\,\dot\omega = T_m + T_{det} - b\,\omega - (\rho/\eta)\,F_{ext},\quad
  F_{ext} = 4k(x_1 - x_2) + 2C_1(v_1 - v_2) - F_{stop}$$
$$(M_2 + M_3)\,\dot v_2 = 4k(x_1 - x_2) + 2C_1(v_1 - v_2) - C_2 v_2 + F_{load}$$

A rigid tie was chosen over a compliant screw: a steel screw is far stiffer than the
50-100 N/mm springs, and a stiff screw compliance would add a fast mode and nothing
measurable. The constant efficiency is applied in both directions (a back-driving
refinement is left out and documented).

Drives:

Both drives are current-regulated (chopper) drives, as real stepper drives are: phase
current references $i^*$ are tracked by a proportional current loop (bandwidth
`current_bandwidth`, Hz) with back-emf and $L\,di^*/dt$ feed-forward,
$V = R i^* + e + L \dot i^* + k_p (i^* - i)$, clipped to the supply voltage. At speed the
back-emf eats the voltage headroom, which gives the torque-speed curve and loss of step.

- `"microstep"`: open-loop microstepping, the paper's identification inputs. Inputs
  `[omega_cmd (rad/s), duty (1), F_load (N)]`; $\dot\phi = N_r\,\mathrm{clip}(\omega_{cmd},
  \pm\omega_{max})$, $i_a^* = I\cos\phi$, $i_b^* = I\sin\phi$, $I = d\,I_{rated}$,
  $d \in [0, 1]$. The paper's "PWM" input is read as the duty that sets the current
  amplitude (paper_notes.md item 10). At standstill the rotor settles at $N_r\theta = \phi$ and
  the holding torque is $-k_m I \sin(N_r\,\delta\theta)$ (Eqs. 5-6 with the commanded
  angle instead of the measured one).
- `"torque"`: commutated (field-oriented) torque mode, Eqs. 5-6 commutating on the
  measured rotor angle. Inputs `[F_cmd (N), F_load (N)]`: the screw force command becomes
  the torque command $T^* = \rho F_{cmd}/\eta$, clipped to $\pm k_m I_{rated}$, and the
  current references $i_a^* = -I\sin N_r\theta$, $i_b^* = I\cos N_r\theta$,
  $I = T^*/k_m$. Between 95 % and 100 % of the speed limit the torque command in the
  direction of motion fades to zero.

Hard limits in both drives: phase voltages clipped to the supply voltage, carriage end
stops at `stroke_min`/`stroke_max` (a stiff spring-damper that only pushes), motor speed.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._linalg.trig import sincos
from .._params import SEAParams

__all__ = [
    "stepper_field",
    "stepper_mechanical",
    "stepper_initial_state",
    "stall_force",
    "STEPPER_STATE_NAMES",
    "DRIVES",
]

STEPPER_STATE_NAMES = ("i_a", "i_b", "theta", "omega", "x2", "v2", "phi")
DRIVES = {"microstep": 3, "torque": 2}  # drive -> number of inputs
CURRENT_BANDWIDTH = 1000.0  # Hz, the torque-mode current loop


def end_stop_force(x1, v1, params: SEAParams) -> Array:
    """Force of the carriage end stops on the carriage, N (pushes only, never pulls)."""
    pen_hi = x1 - params.stroke_max
    pen_lo = params.stroke_min - x1
    f_hi = jnp.where(
        pen_hi > 0, jnp.maximum(params.stop_stiffness * pen_hi + params.stop_damping * v1, 0), 0
    )
    f_lo = jnp.where(
        pen_lo > 0, jnp.maximum(params.stop_stiffness * pen_lo - params.stop_damping * v1, 0), 0
    )
    return f_lo - f_hi


def stall_force(params: SEAParams) -> Array:
    """Largest screw force the drive commands, N: `eta * k_m * I_rated / rho` (at standstill)."""
    return params.efficiency * params.torque_constant * params.rated_current / params.screw_ratio


def stepper_field(
    t,
    x: Float[Array, " 7"],
    u: Float[Array, " n_u"],
    params: SEAParams,
    drive: str = "torque",
    current_bandwidth: float = CURRENT_BANDWIDTH,
) -> Float[Array, " 7"]:
    """Vector field of the stepper + lead screw + two-mass plant (see the module doc).

    `u` is `[omega_cmd, duty, F_load]` for `drive="microstep"`, `[F_cmd, F_load]` for
    `drive="torque"`.
    """
    if drive not in DRIVES:
        raise ValueError(f"`drive` must be one of {sorted(DRIVES)}; got {drive!r}")
    xs, us = jnp.shape(x), jnp.shape(u)
    if len(xs) < 1 or xs[0] != 7:
        raise ValueError(f"`x` must have shape (7,) (the stepper state); got {xs}")
    if len(us) < 1 or us[0] != DRIVES[drive] or us[1:] != xs[1:]:
        raise ValueError(
            f"`u` must have shape ({DRIVES[drive]},) for drive={drive!r}; got {us}"
            + (f" (with trailing batch axes {xs[1:]} of `x`)" if xs[1:] else "")
        )
    i_a, i_b, theta, omega, x2, v2, phi = x
    p = params
    nr = p.n_r
    rho, eta = p.screw_ratio, p.efficiency
    s, c = sincos(nr * theta)
    e_a = -p.torque_constant * omega * s  # Eq. 1
    e_b = p.torque_constant * omega * c  # Eq. 2
    vmax = p.supply_voltage
    if drive == "microstep":
        omega_cmd = jnp.clip(u[0], -p.speed_limit, p.speed_limit)
        amp = jnp.clip(u[1], 0.0, 1.0) * p.rated_current
        f_load = u[2]
        dphi = nr * omega_cmd
        cp, sp = jnp.cos(phi), jnp.sin(phi)
        ia_ref, ib_ref = amp * cp, amp * sp
        dia_ref, dib_ref = -amp * dphi * sp, amp * dphi * cp
    else:
        f_cmd, f_load = u[0], u[1]
        t_max = p.torque_constant * p.rated_current
        t_cmd = jnp.clip(rho * f_cmd / eta, -t_max, t_max)
        # fade the torque in the direction of motion out between 95 % and 100 % of the
        # speed limit
        over = (omega * jnp.sign(t_cmd) - 0.95 * p.speed_limit) / (0.05 * p.speed_limit)
        t_cmd = t_cmd * jnp.clip(1.0 - over, 0.0, 1.0)
        amp = t_cmd / p.torque_constant
        ia_ref, ib_ref = -amp * s, amp * c
        dia_ref, dib_ref = -amp * nr * omega * c, -amp * nr * omega * s
        dphi = jnp.zeros_like(phi)
    kp = 2 * jnp.pi * current_bandwidth * p.inductance
    v_a = p.resistance * ia_ref + e_a + p.inductance * dia_ref + kp * (ia_ref - i_a)
    v_b = p.resistance * ib_ref + e_b + p.inductance * dib_ref + kp * (ib_ref - i_b)
    v_a = jnp.clip(v_a, -vmax, vmax)
    v_b = jnp.clip(v_b, -vmax, vmax)
    di_a = (v_a - p.resistance * i_a - e_a) / p.inductance
    di_b = (v_b - p.resistance * i_b - e_b) / p.inductance
    torque = p.torque_constant * (-i_a * s + i_b * c)  # Eq. 7, phase torques added
    detent = -p.detent_torque * 4 * s * c * (c - s) * (c + s)  # sin(4 N_r theta)
    x1, v1 = rho * theta, rho * omega
    spring = 4 * p.k * (x1 - x2) + 2 * p.c1 * (v1 - v2)
    f_ext = spring - end_stop_force(x1, v1, p)
    j_eff = p.rotor_inertia + p.m1 * rho**2 / eta
    domega = (torque + detent - p.rotor_friction * omega - rho * f_ext / eta) / j_eff
    dv2 = (spring - p.c2 * v2 + f_load) / p.m_out
    return jnp.stack([di_a, di_b, omega, domega, v2, dv2, dphi])


def stepper_mechanical(xs: Float[Array, "... 7"], params: SEAParams) -> Float[Array, "... 4"]:
    """The two-mass state `[x1, v1, x2, v2]` of stepper states (`x1 = rho theta`)."""
    rho = params.screw_ratio
    return jnp.stack([rho * xs[..., 2], rho * xs[..., 3], xs[..., 4], xs[..., 5]], axis=-1)


def stepper_initial_state(
    params: SEAParams, mech: Float[Array, " 4"] | None = None
) -> Float[Array, " 7"]:
    """A stepper state at rest with zero currents from a two-mass state `[x1, v1, x2, v2]`.

    The drive angle `phi` starts aligned with the rotor (`phi = N_r theta`).
    """
    if mech is None:
        mech = jnp.zeros(4)
    mech = jnp.asarray(mech, dtype=jnp.result_type(float))
    if mech.shape != (4,):
        raise ValueError(f"`mech` must have shape (4,) ([x1, v1, x2, v2]); got {mech.shape}")
    theta = mech[0] / params.screw_ratio
    omega = mech[1] / params.screw_ratio
    z = jnp.zeros_like(theta)
    return jnp.stack([z, z, theta, omega, mech[2], mech[3], params.n_r * theta])
