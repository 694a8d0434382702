"""The plant under control: linear or stepper, with the patient's limb, and its fixed-step
hold (the engine's `method="rk4"` and the lock-step batched strategy share both).

`make_plant(params, model, patient=...)` builds `_Plant`, whose `field(t, z, u, d)` takes
states, force and load with their components first, so one field serves one run (`z`
`(n_state,)`) and many in lock step (`z` `(n_state, N)`). `_rk4_hold` advances it by
classical Runge-Kutta steps with the force held over a sample.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._params import SEAParams
from .._plant.linear import linear_model
from .._plant.patient import Patient
from .._plant.stepper import stepper_field, stepper_initial_state, stepper_mechanical

__all__ = ["make_plant", "RK4_UNROLL"]

RK4_UNROLL = False
"""Unroll the sub-steps of `_rk4_hold` (10.6-11.9 s to compile the lock-step fitness
against 6.5-7.7 s in a `fori_loop`, 5 % faster to run; DESIGN.md)."""


class _Plant(eqx.Module):
    """The plant under control: its field with inputs `[u, F_load]` and its mechanical state.

    `params` already carry the patient's inertia and damping (`Patient.load`); the field
    adds the patient's stiffness and catch force (`Patient.plate_force`) to the load."""

    params: SEAParams
    A: Float[Array, "4 4"] | None
    B: Float[Array, "4 2"] | None
    patient: Patient | None
    model: str = eqx.field(static=True)

    @property
    def n_state(self) -> int:
        return 4 if self.model == "linear" else 7

    def mechanical(self, z: Float[Array, "... n_state"]) -> Float[Array, "... 4"]:
        if self.model == "linear":
            return z
        return stepper_mechanical(z, self.params)

    def rest(self, dtype) -> Float[Array, " n_state"]:
        """The state at rest at zero (the stepper's drive angle aligned with the rotor)."""
        if self.model == "linear":
            return jnp.zeros(4, dtype)
        return stepper_initial_state(self.params)

    def rows(self, z: Float[Array, "n_state ..."]) -> Float[Array, "4 ..."]:
        """The mechanical state of a state with its components first (any trailing batch)."""
        if self.model == "linear":
            return z
        rho = self.params.screw_ratio
        return jnp.stack([rho * z[2], rho * z[3], z[4], z[5]])

    def field(self, t, z, u: Float[Array, " 1 ..."], d: Float[Array, " 1 ..."]):
        """The plant's field; states, force and load with their components first (a
        trailing batch axis runs particles in lock step)."""
        if self.patient is not None:
            x = self.rows(z)
            d = d + self.patient.plate_force(x[2], x[3])
        w = jnp.concatenate([u, d])
        if self.model == "linear":
            return self.A @ z + self.B @ w
        return stepper_field(t, z, w, self.params, drive="torque")


def make_plant(params, model, *, include_rotor=False, patient=None) -> _Plant:
    """The plant of `model` with the patient's limb on its output plate."""
    if patient is not None:
        params = patient.load(params)
    if model == "linear":
        lm = linear_model(params, include_rotor=include_rotor)
        return _Plant(params=params, A=lm.A, B=lm.B, patient=patient, model=model)
    return _Plant(params=params, A=None, B=None, patient=patient, model=model)


def _rk4_hold(plant, scenario, z, u, t0, h, n):
    """`n` classical Runge-Kutta steps of `h` with the force `u` held, the load evaluated
    at the stage times (unrolled: one fused program per sample)."""
    u1 = u[None]

    def f(t, zz):
        return plant.field(t, zz, u1, jnp.broadcast_to(scenario.load(t), jnp.shape(u))[None])

    def step(j, z):
        t = t0 + j * h
        k1 = f(t, z)
        k2 = f(t + h / 2, z + h / 2 * k1)
        k3 = f(t + h / 2, z + h / 2 * k2)
        k4 = f(t + h, z + h * k3)
        return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    if RK4_UNROLL:
        for j in range(n):
            z = step(j, z)
        return z
    return jax.lax.fori_loop(0, n, step, z)
