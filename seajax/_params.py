"""`SEAParams`: every physical parameter of the series elastic actuator, in SI units."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["SEAParams", "forearm_mass_from_body"]


def _arr(x) -> Array:
    return jnp.asarray(x, dtype=jnp.result_type(float))


# Fields that must be strictly positive, and those that may be zero.
_POSITIVE = (
    "m1",
    "m2",
    "m3",
    "k",
    "lead",
    "efficiency",
    "resistance",
    "inductance",
    "torque_constant",
    "rated_current",
    "rotor_inertia",
    "supply_voltage",
    "g",
    "speed_limit",
    "stop_stiffness",
)
_NON_NEGATIVE = ("c1", "c2", "rotor_friction", "detent_torque", "forearm_mass", "stop_damping")


class SEAParams(eqx.Module):
    r"""Parameters of the SEA: stepper motor, lead screw, two masses, four springs, forearm.

    Every numeric field is an array leaf, so a batch of actuators is a `SEAParams` whose
    leaves carry a leading axis (build it with `jax.vmap` or `SEAParams.stack`), and
    gradients flow to every field. Defaults are the paper's values where it gives a
    usable one; where it is silent or contradicts itself (NOTES items 4-9) the default
    is a named datasheet assumption, stated per field below.

    **Fields** (unit; source):

    - `m1`: carriage (middle plate) mass, kg; Table 3 (0.2 kg).
    - `m2`, `m3`: output plates, kg; Table 3 (0.2 kg each). They move as one body of
      mass `m2 + m3` (Eq. 12, NOTES item 10).
    - `k`: stiffness of *each* of the four springs, N/m; Table 2 trial 1 (50 N/mm).
      Table 3's 0.01 N/m is rejected (NOTES item 6): it makes the spring irrelevant.
    - `c1`: damping of each of the two carriage-output rods, N s/m; Table 3 (0.01).
    - `c2`: damping of the output-plate guide, N s/m; Table 3 (0.01).
    - `lead`: lead-screw lead (travel per revolution), m. Paper silent (Eq. 11 has a
      pitch `N` in mm but no value; NOTES item 4): 8 mm, a Tr8x8 trapezoidal screw.
    - `efficiency`: lead-screw efficiency, 1. Paper silent: 0.4, typical of a
      trapezoidal screw. Force `F = 2 pi eta T / lead` (NOTES item 4).
    - `resistance`: phase winding resistance, Ohm. Datasheet assumption (NEMA 17,
      17HS4401-class, 1.7 A): 1.5 Ohm.
    - `inductance`: phase winding inductance, H. Same datasheet: 2.8 mH (L/R = 1.9 ms).
    - `torque_constant`: `k_m` of Eqs. 1-7, N m/A (equals the back-emf constant in
      V s/rad). Same datasheet: 0.4 N m holding torque at 1.7 A -> 0.235 N m/A.
    - `rated_current`: drive current limit per phase, A. Same datasheet: 1.7 A. The
      microstepping drive regulates the phase-current amplitude to `duty * rated_current`;
      in torque mode the current command is clipped to it.
    - `n_r`: number of rotor teeth, 50 for a 1.8 deg step (Table 3; `p` and `N_r` of
      Eqs. 1-7 are this one number, NOTES item 5). A Python int (it fixes no shape but
      is a count, not a tunable number).
    - `rotor_inertia`: rotor inertia `J` (Eq. 7), kg m^2. Table 3 says 0.45 g m^2 =
      4.5e-4 kg m^2, about 80x a NEMA 17 rotor (NOTES item 8); datasheet value 5.4e-6
      kg m^2 (54 g cm^2) is used.
    - `rotor_friction`: rotor viscous friction, N m s/rad. Paper silent (Eq. 7 has
      none, NOTES item 5): 1e-4.
    - `detent_torque`: amplitude of the detent (cogging) torque, N m, acting as
      `-T_d sin(4 N_r theta)`. Paper silent: 0.015 N m (datasheet order).
    - `supply_voltage`: drive supply, V. Paper silent: 24 V. Phase voltages are clipped
      to +-supply_voltage (this, with the back-emf, sets the torque-speed curve).
    - `forearm_mass`: `m_arm` of Eq. 21, kg; paper 2.1 kg. (2.2 % of 70 kg is 1.54 kg,
      NOTES item 9; use `forearm_mass_from_body` for a patient.)
    - `g`: gravitational acceleration, m/s^2; 9.81.
    - `stroke_min`, `stroke_max`: carriage end stops, m. Paper silent: +-0.1 m.
    - `stop_stiffness`, `stop_damping`: end-stop contact law, N/m and N s/m (1e6, 200).
    - `speed_limit`: motor speed limit, rad/s. Paper silent: 600 rpm (62.8 rad/s),
      above Table 2's 350 rpm.
    """

    m1: Float[Array, ""] = eqx.field(converter=_arr, default=0.2)
    m2: Float[Array, ""] = eqx.field(converter=_arr, default=0.2)
    m3: Float[Array, ""] = eqx.field(converter=_arr, default=0.2)
    k: Float[Array, ""] = eqx.field(converter=_arr, default=50e3)
    c1: Float[Array, ""] = eqx.field(converter=_arr, default=0.01)
    c2: Float[Array, ""] = eqx.field(converter=_arr, default=0.01)
    lead: Float[Array, ""] = eqx.field(converter=_arr, default=8e-3)
    efficiency: Float[Array, ""] = eqx.field(converter=_arr, default=0.4)
    resistance: Float[Array, ""] = eqx.field(converter=_arr, default=1.5)
    inductance: Float[Array, ""] = eqx.field(converter=_arr, default=2.8e-3)
    torque_constant: Float[Array, ""] = eqx.field(converter=_arr, default=0.235)
    rated_current: Float[Array, ""] = eqx.field(converter=_arr, default=1.7)
    rotor_inertia: Float[Array, ""] = eqx.field(converter=_arr, default=5.4e-6)
    rotor_friction: Float[Array, ""] = eqx.field(converter=_arr, default=1e-4)
    detent_torque: Float[Array, ""] = eqx.field(converter=_arr, default=0.015)
    supply_voltage: Float[Array, ""] = eqx.field(converter=_arr, default=24.0)
    forearm_mass: Float[Array, ""] = eqx.field(converter=_arr, default=2.1)
    g: Float[Array, ""] = eqx.field(converter=_arr, default=9.81)
    stroke_min: Float[Array, ""] = eqx.field(converter=_arr, default=-0.1)
    stroke_max: Float[Array, ""] = eqx.field(converter=_arr, default=0.1)
    stop_stiffness: Float[Array, ""] = eqx.field(converter=_arr, default=1e6)
    stop_damping: Float[Array, ""] = eqx.field(converter=_arr, default=200.0)
    speed_limit: Float[Array, ""] = eqx.field(converter=_arr, default=600.0 * 2 * math.pi / 60)
    n_r: int = eqx.field(static=True, default=50)

    def __check_init__(self):
        # Concrete values are checked at once; traced values (inside jit/vmap/grad)
        # cannot be inspected and pass through.
        for name in _POSITIVE + _NON_NEGATIVE + ("stroke_min", "stroke_max"):
            value = getattr(self, name)
            try:
                v = np.asarray(value)
            except Exception:  # a tracer
                continue
            if not np.all(np.isfinite(v)):
                raise ValueError(f"SEAParams.{name} must be finite; got {_show(v)}")
            if name in _POSITIVE and not np.all(v > 0):
                raise ValueError(f"SEAParams.{name} must be > 0; got {_show(v)}")
            if name in _NON_NEGATIVE and not np.all(v >= 0):
                raise ValueError(f"SEAParams.{name} must be >= 0; got {_show(v)}")
        if not isinstance(self.n_r, int) or self.n_r <= 0:
            raise ValueError(f"SEAParams.n_r must be a positive int; got {self.n_r!r}")
        try:
            lo, hi = np.asarray(self.stroke_min), np.asarray(self.stroke_max)
        except Exception:
            return
        if not np.all(lo < hi):
            raise ValueError(
                f"SEAParams.stroke_min must be < stroke_max; got {_show(lo)} and {_show(hi)}"
            )
        eff = np.asarray(self.efficiency) if _concrete(self.efficiency) else None
        if eff is not None and not np.all(eff <= 1):
            raise ValueError(f"SEAParams.efficiency must be in (0, 1]; got {_show(eff)}")

    @property
    def m_out(self) -> Array:
        """Output mass `m2 + m3`, kg (the two output plates move as one body)."""
        return self.m2 + self.m3

    @property
    def screw_ratio(self) -> Array:
        """`lead / (2 pi)`, m/rad: carriage travel per radian of motor rotation."""
        return self.lead / (2 * jnp.pi)

    def replace(self, **changes) -> SEAParams:
        """A copy with some fields changed, e.g. `params.replace(k=100e3)`."""
        unknown = sorted(set(changes) - set(_field_names()))
        if unknown:
            raise ValueError(f"SEAParams has no field(s) {unknown}; fields are {_field_names()}")
        values = {name: getattr(self, name) for name in _field_names()}
        values.update(changes)
        return SEAParams(**values)

    @staticmethod
    def stack(params: list[SEAParams]) -> SEAParams:
        """Stack a list of `SEAParams` (same `n_r`) into one batched `SEAParams`."""
        if not params:
            raise ValueError("SEAParams.stack needs at least one SEAParams; got an empty list")
        import jax

        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)


def _field_names() -> list[str]:
    import dataclasses

    return [f.name for f in dataclasses.fields(SEAParams)]


def _concrete(x) -> bool:
    try:
        np.asarray(x)
        return True
    except Exception:
        return False


def _show(v) -> str:
    v = np.asarray(v)
    return repr(v.item()) if v.ndim == 0 else repr(v)


def forearm_mass_from_body(body_mass, fraction: float = 0.022) -> Array:
    """Forearm mass from body mass, kg: `fraction * body_mass` (2.2 %, paper Sec. 2.3 [29]).

    The paper quotes 2.1 kg for a 70 kg body, but 2.2 % of 70 kg is 1.54 kg (NOTES item 9);
    this function follows the stated fraction.
    """
    return fraction * jnp.asarray(body_mass, dtype=jnp.result_type(float))
