r"""Identification data from the simulated SEA (paper Sec. 3.1, paper_notes.md item 10).

The paper's identification experiment has two inputs, "motor speed and PWM", and two
outputs, "the velocities of M2 and M3"; its excitation, sample time, noise and length are
not given (paper_notes.md item 10). seajax's reading:

- `model="stepper"`, `drive="microstep"` (default, the paper's set-up): inputs
  `[omega_cmd (rad/s), duty (1)]` of the open-loop microstepping drive; the forearm load
  `F_load = m_arm g sin(theta(t))` (Eq. 21) of an elbow movement acts as an *unmeasured*
  disturbance on the output plate. Outputs: the carriage velocity `v1 = rho omega` and
  the output-plate velocity `v2` (m/s): M2 and M3 move as one body (Eq. 12), so "M2 and
  M3" are read as the carriage and the output.
- `model="linear"`: inputs `[F_m, F_load]` (N) of Eqs. 12-20, both recorded. The motor
  force is the excitation plus a feed-forward `-F_load` that holds the arm's weight
  (without it the free two-mass body accelerates away under the 10-20 N of Eq. 21);
  the load carries an independent perturbation (`load_excitation`) so that both input
  paths can be identified.

Defaults: sample time `dt = 1 ms` (the spring mode of the default parameters is near
195 Hz, so 1 kHz sampling keeps it below Nyquist), 4000 samples (4 s), Gaussian
measurement noise of `noise_std = 2e-3 m/s` on each velocity, a speed command of random
doublets (a level held, then its negative, so the carriage returns and stays inside the
stroke) with levels up to 350 rpm (Table 2), ramped over 50 ms, and a duty stepping in
[0.5, 1].
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import PRNGKeyArray

from .._params import SEAParams
from .._plant.load import forearm_load, min_jerk_elbow, sinusoidal_elbow
from .._plant.simulate import simulate
from .._plant.stepper import stepper_mechanical
from ._checks import require_ints
from ._data import IOData
from ._signals import multisine, prbs, random_steps

__all__ = ["sea_dataset", "elbow_load"]

RPM = 2 * np.pi / 60


def elbow_load(t, params, *, profile: str = "sinusoidal", period: float = 2.0) -> np.ndarray:
    """Forearm load `F_load(t)` (N) of an elbow movement over 30-150 deg (Eq. 21).

    `profile`: "sinusoidal" (repeated flexion/extension, `period` s), "min_jerk" (one
    flexion lasting `period` s, then held) or "none" (zero).
    """
    t = jnp.asarray(t)
    if profile == "none":
        return np.zeros(t.shape)
    if profile == "sinusoidal":
        theta = sinusoidal_elbow(t, period=period)
    elif profile == "min_jerk":
        theta = min_jerk_elbow(t, duration=period)
    else:
        raise ValueError(f"`profile` must be 'sinusoidal', 'min_jerk' or 'none'; got {profile!r}")
    return np.asarray(forearm_load(theta, params))


def _doublets(key, n, hold_min, hold_max, amp):
    kh, kl = jr.split(key)
    m = n // (2 * hold_min) + 2
    holds = np.asarray(jr.randint(kh, (m,), hold_min, hold_max + 1))
    levels = np.asarray(jr.uniform(kl, (m,), minval=-amp, maxval=amp))
    seq = np.concatenate(
        [np.concatenate([np.full(h, v), np.full(h, -v)]) for h, v in zip(holds, levels)]
    )
    return seq[:n]


def sea_dataset(
    params=None,
    *,
    key: PRNGKeyArray,
    model: str = "stepper",
    n_samples: int = 4000,
    dt: float = 1e-3,
    excitation: str = "doublets",
    max_speed_rpm: float = 350.0,
    duty_range: tuple[float, float] = (0.5, 1.0),
    force_amplitude: float = 5.0,
    load: str = "sinusoidal",
    load_period: float = 2.0,
    noise_std: float = 2e-3,
    ramp_time: float = 0.05,
    load_excitation: float = 2.0,
    rtol: float = 1e-6,
    atol: float = 1e-9,
) -> IOData:
    """Simulate an identification experiment on the SEA and return it as `IOData`.

    **Arguments:**

    - `params`: `SEAParams` (default: `SEAParams()`); `key`: randomness (excitation and
      noise), explicit.
    - `model`: "stepper" (microstep drive, inputs `[omega_cmd, duty]`) or "linear"
      (inputs `[F_m, F_load]`).
    - `n_samples`, `dt` (s): record length and sample time; inputs are held (ZOH).
    - `excitation`: "doublets" (default), "prbs", "steps" or "multisine", applied to
      the speed command (stepper) or the motor force (linear).
    - `max_speed_rpm`: speed-command amplitude (stepper); `duty_range`: duty levels
      (stepper; random steps); `force_amplitude`: N (linear).
    - `load`, `load_period`: the elbow-movement load (see `elbow_load`).
    - `noise_std`: standard deviation of the velocity measurement noise, m/s.
    - `ramp_time`: the speed command (stepper) is smoothed by a moving average of this
      length, s, so that every change is a ramp, as drives ramp to avoid losing steps
      (an instant reversal at 350 rpm makes the simulated stepper lose synchronism).
      0 disables it.
    - `load_excitation`: linear model: amplitude (N) of an independent PRBS added to the
      recorded `F_load`. A smooth elbow movement alone is persistently exciting of low
      order only (a sinusoid: order 2), so the load path could not be identified from
      it; 0 disables it.
    - `rtol`, `atol`: diffrax tolerances (stepper).

    **Returns:** `IOData` with outputs `("v1", "v2")` in m/s.
    """
    params = SEAParams() if params is None else params
    if model not in ("stepper", "linear"):
        raise ValueError(f"`model` must be 'stepper' or 'linear'; got {model!r}")
    if excitation not in ("doublets", "prbs", "steps", "multisine"):
        raise ValueError(
            f"`excitation` must be 'doublets', 'prbs', 'steps' or 'multisine'; got {excitation!r}"
        )
    require_ints(("n_samples", n_samples, 10))
    if not (dt > 0):
        raise ValueError(f"`dt` must be > 0 s; got {dt!r}")
    if not (noise_std >= 0):
        raise ValueError(f"`noise_std` must be >= 0 m/s; got {noise_std!r}")
    k_exc, k_duty, k_noise, k_load = jr.split(key, 4)
    n = int(n_samples)
    ts = np.arange(n) * dt
    f_load = elbow_load(ts, params, profile=load, period=load_period)
    amp = max_speed_rpm * RPM if model == "stepper" else force_amplitude
    if excitation == "doublets":
        w = _doublets(k_exc, n, max(int(0.05 / dt), 1), max(int(0.3 / dt), 2), amp)
    elif excitation == "prbs":
        w = np.asarray(prbs(n, key=k_exc, clock=max(int(0.05 / dt), 1), low=-amp, high=amp))[:, 0]
    elif excitation == "steps":
        w = np.asarray(
            random_steps(
                n,
                key=k_exc,
                min_hold=max(int(0.05 / dt), 1),
                max_hold=max(int(0.3 / dt), 2),
                low=-amp,
                high=amp,
            )
        )[:, 0]
    else:
        w = np.asarray(multisine(n, key=k_exc, dt=dt, band=(0.5, 0.4 / dt), amplitude=amp))[:, 0]
    if model == "stepper":
        win = int(round(ramp_time / dt))
        if win > 1:
            w = np.convolve(np.concatenate([np.zeros(win - 1), w]), np.ones(win) / win, "valid")
        lo, hi = duty_range
        duty = np.asarray(
            random_steps(
                n,
                key=k_duty,
                min_hold=max(int(0.2 / dt), 1),
                max_hold=max(int(0.8 / dt), 2),
                low=lo,
                high=hi,
            )
        )[:, 0]
        u_plant = np.stack([w, duty, f_load], axis=1)
        xs = simulate(
            params,
            jnp.asarray(u_plant),
            jnp.asarray(ts),
            model="stepper",
            drive="microstep",
            hold="zoh",
            rtol=rtol,
            atol=atol,
        )
        mech = np.asarray(stepper_mechanical(xs, params))
        y = mech[:, [1, 3]]
        u = np.stack([w, duty], axis=1)
        names, units = ("omega_cmd", "duty"), ("rad/s", "1")
    else:
        f_rec = f_load
        if load_excitation > 0:
            f_rec = (
                f_load
                + np.asarray(
                    prbs(
                        n,
                        key=k_load,
                        clock=max(int(0.01 / dt), 1),
                        low=-load_excitation,
                        high=load_excitation,
                    )
                )[:, 0]
            )
        u = np.stack([w - f_load, f_rec], axis=1)
        xs = simulate(
            params, jnp.asarray(u), jnp.asarray(ts), model="linear", hold="zoh", method="exact"
        )
        y = np.asarray(xs)[:, [1, 3]]
        names, units = ("F_m", "F_load"), ("N", "N")
    y = y + noise_std * np.asarray(jr.normal(k_noise, y.shape))
    return IOData(
        u,
        y,
        dt,
        input_names=names,
        output_names=("v1", "v2"),
        input_units=units,
        output_units=("m/s", "m/s"),
        source=f"sea_dataset(model={model!r})",
    )
