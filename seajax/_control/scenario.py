r"""What a closed loop is asked to do: a reference, loads on the output, sensor noise.

A `Scenario` holds the reference $r(t)$ of the end-effector position `x2` (m), the
disturbances summed into the load $F_{load}(t)$ on the output mass (N; paper_notes.md
item 3), and optional white sensor noise. The closed-loop engine
(`seajax._control.closed_loop.simulate_closed_loop`) samples it on its time grid and
interpolates linearly between samples (first-order hold), or, for a discrete controller
held between samples, evaluates the load where the plant needs it.

Loads that depend on the patient (`ForearmLoad`: Eq. 21, $m_{arm} g \sin\theta$) take
their mass and gravity from the `SEAParams` the loop is simulated with unless they are
given: `Scenario.resolve(params)` fills them in, and the engine calls it, so one scenario
serves every patient of a batch.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, Float, PRNGKeyArray

from .._params import SEAParams

__all__ = [
    "StepReference",
    "StrokeReference",
    "ForearmLoad",
    "StepLoad",
    "SensorNoise",
    "Scenario",
]

_DEG = math.pi / 180


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _opt(x):
    return None if x is None else _f(x)


def _params_default(name: str) -> float:
    """The `SEAParams` default of field `name` (the paper's value)."""
    return next(f.default for f in dataclasses.fields(SEAParams) if f.name == name)


class StepReference(eqx.Module):
    """Set-point step of the end-effector position: `r(t) = amplitude` for `t >= t_step`, m."""

    amplitude: Float[Array, ""] = eqx.field(converter=_f, default=0.02)  # m
    t_step: Float[Array, ""] = eqx.field(converter=_f, default=0.0)  # s

    def __call__(self, t):
        return jnp.where(t >= self.t_step, self.amplitude, 0.0)


def _min_jerk(s):
    s = jnp.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class StrokeReference(eqx.Module):
    r"""Stroke profile of an elbow movement: a minimum-jerk move of `x2` from `start` to
    `end` (m) over `duration` (s) beginning at `t_start` (s).

    $r(t) = r_0 + (r_1 - r_0)(10\sigma^3 - 15\sigma^4 + 6\sigma^5)$,
    $\sigma = \mathrm{clip}((t - t_0)/T, 0, 1)$: the stroke that follows a min-jerk elbow
    flexion (`seajax.min_jerk_elbow`) through a linkage with a constant ratio.
    """

    start: Float[Array, ""] = eqx.field(converter=_f, default=0.0)  # m
    end: Float[Array, ""] = eqx.field(converter=_f, default=0.02)  # m
    duration: Float[Array, ""] = eqx.field(converter=_f, default=0.5)  # s
    t_start: Float[Array, ""] = eqx.field(converter=_f, default=0.0)  # s

    def __call__(self, t):
        return self.start + (self.end - self.start) * _min_jerk((t - self.t_start) / self.duration)


class ForearmLoad(eqx.Module):
    r"""Forearm weight during an elbow movement (paper Eq. 21), N on the output mass.

    $F_{load}(t) = m_{arm} g \sin\theta(t)$, with $\theta$ moving from `theta_start` to
    `theta_end` (rad; default 30 -> 150 deg) over `duration` (s): `profile="linear"` (the
    PSO benchmark task), `"min_jerk"` or `"sinusoidal"` (flexion and back, period
    `2 * duration`).

    `mass` (kg) and `g` (m/s^2) left `None` are the patient's: `resolve(params)` takes
    `params.forearm_mass` and `params.g`, and every closed loop resolves its scenario
    against the `SEAParams` it simulates, so a patient with another forearm mass sees
    another load. Given explicitly, they win. Called on its own while unresolved, the
    load uses the `SEAParams()` defaults (2.1 kg, 9.81 m/s^2; paper_notes.md item 9).
    """

    mass: Float[Array, ""] | None = eqx.field(converter=_opt, default=None)  # kg
    g: Float[Array, ""] | None = eqx.field(converter=_opt, default=None)  # m/s^2
    theta_start: Float[Array, ""] = eqx.field(converter=_f, default=30 * _DEG)  # rad
    theta_end: Float[Array, ""] = eqx.field(converter=_f, default=150 * _DEG)  # rad
    duration: Float[Array, ""] = eqx.field(converter=_f, default=1.0)  # s
    profile: str = eqx.field(static=True, default="linear")

    def __check_init__(self):
        if self.profile not in ("linear", "min_jerk", "sinusoidal"):
            raise ValueError(
                f"`profile` must be 'linear', 'min_jerk' or 'sinusoidal'; got {self.profile!r}"
            )

    def resolve(self, params: SEAParams) -> ForearmLoad:
        """A copy with an unset `mass` and `g` taken from `params` (explicit ones kept)."""
        mass = params.forearm_mass if self.mass is None else self.mass
        g = params.g if self.g is None else self.g
        return dataclasses.replace(self, mass=mass, g=g)

    def theta(self, t):
        """The elbow angle at `t` (s), rad."""
        s = t / self.duration
        if self.profile == "linear":
            shape = jnp.clip(s, 0.0, 1.0)
        elif self.profile == "min_jerk":
            shape = _min_jerk(s)
        else:
            shape = 0.5 - 0.5 * jnp.cos(jnp.pi * s)
        return self.theta_start + (self.theta_end - self.theta_start) * shape

    def __call__(self, t):
        mass = _f(_params_default("forearm_mass")) if self.mass is None else self.mass
        g = _f(_params_default("g")) if self.g is None else self.g
        return mass * g * jnp.sin(self.theta(t))


class StepLoad(eqx.Module):
    """Step change of the load on the output mass: `magnitude` N from `t_step` s on."""

    magnitude: Float[Array, ""] = eqx.field(converter=_f, default=10.0)  # N
    t_step: Float[Array, ""] = eqx.field(converter=_f, default=0.5)  # s

    def __call__(self, t):
        return jnp.where(t >= self.t_step, self.magnitude, 0.0)


class SensorNoise(eqx.Module):
    """White Gaussian noise on the controller's sensors, sampled on the time grid.

    `std` one per sensor: for state feedback the measured state `[x1, v1, x2, v2]`
    (m, m/s); for an observer-based controller its `n_y` sensors (m). `key` an explicit
    PRNG key (same key, same noise). Between samples the noise is linearly interpolated
    (first-order hold), like the other inputs.
    """

    std: Float[Array, " n_v"] = eqx.field(converter=_f)
    key: PRNGKeyArray

    def sample(self, ts: Float[Array, " times"]) -> Float[Array, "times n_v"]:
        return self.std * jr.normal(self.key, (ts.shape[0], self.std.shape[-1]), dtype=ts.dtype)


class Scenario(eqx.Module):
    """A reference `r(t)` (m) for `x2`, disturbances summed into `F_load(t)` (N), optional noise.

    **Fields:** `reference` (a callable Module `t -> r`), `disturbances` (a tuple of callable
    Modules `t -> F`, N, summed), `noise` (`SensorNoise` or `None`).
    """

    reference: eqx.Module = eqx.field(default_factory=StepReference)
    disturbances: tuple = ()
    noise: SensorNoise | None = None

    def resolve(self, params: SEAParams) -> Scenario:
        """The scenario for the plant `params`: disturbances with a `resolve` method (e.g.
        `ForearmLoad` without a mass) take their unset values from `params`."""
        dists = tuple(
            d.resolve(params) if hasattr(d, "resolve") else d for d in self.disturbances
        )
        return dataclasses.replace(self, disturbances=dists)

    def load(self, t) -> Float[Array, ""]:
        """The total load on the output mass at `t` (s), N: the sum of the disturbances."""
        d = jnp.zeros_like(t)
        for dist in self.disturbances:
            d = d + dist(t)
        return d

    def sample(
        self, ts: Float[Array, " times"], params: SEAParams | None = None
    ) -> Float[Array, "times n_w"]:
        """Input samples `[r, F_load, noise...]` on `ts` (noise: zeros of the 4 states when
        there is none); resolved against `params` first when it is given."""
        sc = self if params is None else self.resolve(params)
        r = jax.vmap(sc.reference)(ts)
        d = jax.vmap(sc.load)(ts)
        n = jnp.zeros((ts.shape[0], 4), ts.dtype) if sc.noise is None else sc.noise.sample(ts)
        return jnp.concatenate([r[:, None], d[:, None], n], axis=1)
