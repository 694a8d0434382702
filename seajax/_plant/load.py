"""The forearm load (paper Eq. 21) and elbow trajectories over 30-150 deg."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._params import SEAParams

__all__ = ["forearm_load", "min_jerk_elbow", "sinusoidal_elbow", "ELBOW_MIN", "ELBOW_MAX"]

ELBOW_MIN = jnp.pi / 6  # 30 deg, rad
ELBOW_MAX = 5 * jnp.pi / 6  # 150 deg, rad


def _require_positive(name: str, value) -> None:
    """A concrete scalar `value` must be finite and > 0 (traced ones pass through)."""
    if isinstance(value, jax.core.Tracer) or np.ndim(value) != 0:
        return
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"`{name}` must be a finite number > 0, s; got {value!r}")


def forearm_load(theta, params: SEAParams, *, arm_ratio=1.0) -> Array:
    r"""Force of the forearm's weight on the output plate, N (paper Eq. 21).

    $$F_{load} = r_{arm}\, m_{arm}\, g \sin\theta$$

    `theta` is the elbow angle in rad (30-150 deg in the paper's trials). The paper takes
    the whole forearm weight as acting along the actuator axis (`arm_ratio = 1`), which
    ignores the moment arm between the elbow and the actuator attachment (paper_notes.md item 9).
    `arm_ratio = l_com / l_attach` (forearm centre-of-mass distance over the actuator's
    attachment distance from the elbow, both m) scales the force for a real linkage; the
    direction of the actuator line is taken fixed along the sin component, as in Eq. 21.
    """
    return arm_ratio * params.forearm_mass * params.g * jnp.sin(theta)


def min_jerk_elbow(t, *, duration=1.0, start=ELBOW_MIN, end=ELBOW_MAX) -> Array:
    r"""Minimum-jerk elbow flexion from `start` to `end` (rad) over `duration` (s).

    $$\theta(t) = \theta_0 + (\theta_1 - \theta_0)(10 s^3 - 15 s^4 + 6 s^5),\quad
    s = \mathrm{clip}(t / T, 0, 1)$$

    Holds `end` after `duration`. Extension is `start > end`.
    """
    _require_positive("duration", duration)
    s = jnp.clip(jnp.asarray(t) / duration, 0.0, 1.0)
    return start + (end - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def sinusoidal_elbow(t, *, period=2.0, low=ELBOW_MIN, high=ELBOW_MAX) -> Array:
    r"""Repeated flexion/extension between `low` and `high` (rad) with `period` (s).

    $$\theta(t) = \tfrac{1}{2}(\theta_{lo} + \theta_{hi}) - \tfrac{1}{2}(\theta_{hi} -
    \theta_{lo}) \cos(2\pi t / P)$$

    Starts at rest at `low`, reaches `high` at `t = P/2`.
    """
    _require_positive("period", period)
    t = jnp.asarray(t)
    return 0.5 * (low + high) - 0.5 * (high - low) * jnp.cos(2 * jnp.pi * t / period)
