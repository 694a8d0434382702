"""The paper's motion trials (Table 2, Fig. 6) as one vmapped call on the stepper model."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._params import SEAParams
from .load import ELBOW_MAX, ELBOW_MIN, min_jerk_elbow
from .simulate import simulate
from .stepper import stepper_mechanical

__all__ = ["TrialInput", "MotionTrials", "motion_trials", "PAPER_TRIALS"]

RPM = 2 * jnp.pi / 60  # rad/s per rpm

# Table 2: (stiffness per spring, N/m; motor speed, rpm)
PAPER_TRIALS = ((50e3, 150.0), (50e3, 350.0), (100e3, 350.0), (100e3, 150.0))


class TrialInput(eqx.Module):
    """Microstepping inputs of one trial: a speed ramp, a duty, and the forearm load.

    `u(t) = [omega(t), duty, m_arm g sin(theta(t))]` with the commanded speed ramped
    linearly from 0 to `speed` (rad/s) over `ramp` (s), as a real drive ramps to avoid
    losing steps, and the elbow in a minimum-jerk flexion 30 -> 150 deg over `duration`.
    """

    speed: Float[Array, ""]
    duty: Float[Array, ""]
    ramp: Float[Array, ""]
    duration: Float[Array, ""]
    forearm_weight: Float[Array, ""]  # N, m_arm * g

    def __call__(self, t):
        omega = self.speed * jnp.clip(t / self.ramp, 0.0, 1.0)
        theta = min_jerk_elbow(t, duration=self.duration, start=ELBOW_MIN, end=ELBOW_MAX)
        return jnp.stack([omega, self.duty, self.forearm_weight * jnp.sin(theta)])


class MotionTrials(eqx.Module):
    """Result of `motion_trials`: stroke (output-plate position) of each trial over time."""

    ts: Float[Array, " times"]  # s
    stiffness: Float[Array, " trials"]  # N/m per spring
    speed_rpm: Float[Array, " trials"]  # rpm
    states: Float[Array, "trials times 7"]  # stepper states
    stroke: Float[Array, "trials times"]  # m, x2
    deflection: Float[Array, "trials times"]  # m, x1 - x2

    @property
    def final_stroke(self) -> Float[Array, " trials"]:
        """Stroke at the end of each trial, m."""
        return self.stroke[:, -1]


def _concrete_scalar(x) -> bool:
    """A Python or NumPy number, or a concrete 0-d array (not a tracer)."""
    return not isinstance(x, jax.core.Tracer) and np.ndim(x) == 0


def motion_trials(
    params: SEAParams,
    trials=PAPER_TRIALS,
    *,
    duration: float = 1.0,
    n_samples: int = 501,
    duty: float = 1.0,
    ramp: float = 0.05,
    rtol: float = 1e-6,
    atol: float = 1e-9,
) -> MotionTrials:
    """Run the Table 2 / Fig. 6 trials on the stepper model in one `jax.vmap` call.

    Each trial sets the spring stiffness (N/m per spring) and the motor speed (rpm) and
    drives the stepper open loop (microstepping at `duty` of the rated current) for
    `duration` s against the forearm load of an elbow flexion. The stroke is the output
    plate's position `x2`.

    **Arguments:** `params` (the other parameters), `trials` a sequence of
    `(k, rpm)` pairs (default Table 2), `duration` (s), `n_samples` output samples,
    `duty`, `ramp` (s, speed ramp), solver tolerances `rtol`, `atol`.

    **Raises:** `ValueError` for `trials` not `(k > 0, rpm)` pairs, `n_samples` < 2,
    `duration` or `ramp` not > 0, `duty` outside [0, 1] (concrete values), and the
    errors of `simulate`.
    """
    trials = jnp.asarray(trials, dtype=jnp.result_type(float))
    if trials.ndim != 2 or trials.shape[1] != 2:
        raise ValueError(f"`trials` must be a sequence of (k, rpm) pairs; got shape {trials.shape}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer) or n_samples < 2:
        raise ValueError(f"`n_samples` must be an int >= 2; got {n_samples!r}")
    for name, value in (("duration", duration), ("ramp", ramp)):
        if _concrete_scalar(value) and not (np.isfinite(value) and value > 0):
            raise ValueError(f"`{name}` must be a finite number > 0, s; got {value!r}")
    if _concrete_scalar(duty) and not (0 <= duty <= 1):
        raise ValueError(f"`duty` must be in [0, 1]; got {duty!r}")
    if not isinstance(trials, jax.core.Tracer):
        k = np.asarray(trials[:, 0])
        if not np.all(np.isfinite(np.asarray(trials))) or not np.all(k > 0):
            raise ValueError(
                f"`trials` must hold finite (k > 0, rpm) pairs; got {np.asarray(trials)!r}"
            )
    ts = jnp.linspace(0.0, duration, n_samples)

    def one(k, rpm):
        p = params.replace(k=k)
        inp = TrialInput(
            speed=rpm * RPM,
            duty=jnp.asarray(duty, ts.dtype),
            ramp=jnp.asarray(ramp, ts.dtype),
            duration=jnp.asarray(duration, ts.dtype),
            forearm_weight=p.forearm_mass * p.g,
        )
        return simulate(p, inp, ts, model="stepper", drive="microstep", rtol=rtol, atol=atol)

    states = jax.jit(jax.vmap(one))(trials[:, 0], trials[:, 1])
    mech = stepper_mechanical(states, params)
    return MotionTrials(
        ts=ts,
        stiffness=trials[:, 0],
        speed_rpm=trials[:, 1],
        states=states,
        stroke=mech[..., 2],
        deflection=mech[..., 0] - mech[..., 2],
    )
