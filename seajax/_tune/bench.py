r"""A simulated bench experiment on the stepper drive: the record the identification starts from.

The paper identifies the actuator from simulated input/output data, then designs its LQR
(paper_notes.md item 10 on what it leaves open). For a model that an LQR can use, the input
must be the force the controller commands and the outputs what the drive's sensors read.
`bench_record` runs that experiment on the simulated drive (`StepperTask`: the stepper and
lead screw in torque mode, current loop, back-emf, detent torque, the drive's force limit):

- **Closed loop.** The SEA is a free two-mass body: pushed in open loop it drifts into its
  end stops. A holding controller (default: LQR by Bryson's rule on the design model,
  sampled at the task's rate) keeps it in its stroke, as a bench would; the record is then
  identified by the direct method (the applied force and the outputs, as if in open loop),
  which is consistent when the excitation dominates the noise.
- **Excitation.** A random-step reference for the output plate (levels in
  $\pm$`amplitude`, held 0.3-0.8 s) plus a random-sign force dither of `dither` N held
  `dither_hold` samples on the controller's command: the steps excite the slow rigid-body
  motion, the dither the spring mode and the mid frequencies.
- **No patient load**: the output plate moves freely (the device characterised on the
  bench, before it meets a patient); the patient's weight is the tuning scenario's.
- **Recorded**: the force the drive applied (`F_m`, N: the command after the drive's
  limit), and the carriage and output positions `x1`, `x2` (m, what motor and output
  encoders read) with white noise of `noise_std` m. Column names are the SEA's state names,
  so `seajax tune --model` can run the identified model's controller on the drive.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .._control.closed_loop import simulate_closed_loop
from .._control.controller import AbstractDiscreteController
from .._control.scenario import Scenario
from ..ident._data import IOData
from ..ident._signals import random_steps
from .linear_task import bryson_log_weights
from .stepper_task import StepperTask

__all__ = ["DitheredController", "bench_record"]


class _SampledReference(eqx.Module):
    """`r(t) = values[k]` on `[k dt, (k + 1) dt)` (the last value after the end), m."""

    values: Float[Array, " samples"]
    dt: Float[Array, ""]

    def __call__(self, t):
        k = jnp.clip(jnp.floor(t / self.dt + 1e-9).astype(jnp.int32), 0, self.values.shape[0] - 1)
        return self.values[k]


class DitheredController(AbstractDiscreteController):
    """A sampled controller with an excitation added to its force: at sample `k` the
    command is `inner`'s plus `dither[k]` (N; the last value after the end). Its state is
    `inner`'s and the sample counter."""

    inner: AbstractDiscreteController
    dither: Float[Array, " samples"]
    dt: Float[Array, ""]

    @property
    def n_v(self) -> int:
        return self.inner.n_v

    def init(self):
        return jnp.concatenate([self.inner.init(), jnp.zeros(1, self.dither.dtype)])

    def measure(self, x, v):
        return self.inner.measure(x, v)

    def integrator(self, c):
        return self.inner.integrator(c[:-1])

    def check(self) -> None:
        self.inner.check()

    def step(self, c, y, r):
        k = jnp.clip(c[-1].astype(jnp.int32), 0, self.dither.shape[0] - 1)
        c_inner, u, v = self.inner.step(c[:-1], y, r)
        d = self.dither[k]
        return jnp.concatenate([c_inner, c[-1:] + 1]), u + d, v + d


def bench_record(
    drive: StepperTask,
    *,
    key: PRNGKeyArray,
    duration: float = 4.0,
    amplitude: float = 0.02,
    dither: float = 2.0,
    dither_hold: int = 10,
    noise_std: float = 1e-6,
    K: Float[Array, "1 5"] | None = None,
) -> IOData:
    """Simulate the bench experiment (module doc) on `drive` and return its record.

    **Arguments:** `drive` (a `pso_lqr_task(plant="stepper")`: the drive, its sample time
    and force limit), `key` (reference, dither and noise), `duration` (s), `amplitude`
    (m) of the reference steps, `dither` (N) and `dither_hold` (samples) of the force
    dither, `noise_std` (m) of the position sensors, `K` the holding controller's gain
    `(1, 5)` on `[x1, v1, x2, v2, xi]` (default Bryson's rule on the design model).

    **Returns:** `IOData` with input `F_m` (N) and outputs `x1`, `x2` (m), sample time the
    drive task's. **Raises** `ValueError` for a bad number, `RuntimeError` when the
    simulated drive blew up (no finite record).
    """
    for name, v in (("duration", duration), ("amplitude", amplitude),
                    ("dither", dither), ("noise_std", noise_std)):  # fmt: skip
        if not (np.isfinite(v) and v >= 0) or (name == "duration" and v == 0):
            raise ValueError(f"`{name}` must be a finite number >= 0 (duration > 0); got {v!r}")
    if isinstance(dither_hold, bool) or not isinstance(dither_hold, int) or dither_hold < 1:
        raise ValueError(f"`dither_hold` must be an int >= 1; got {dither_hold!r}")
    dt = float(drive.design.dt)
    n = int(round(duration / dt)) + 1
    k_r, k_d, k_n = jr.split(key, 3)
    lo, hi = max(int(round(0.3 / dt)), 1), max(int(round(0.8 / dt)), 2)
    ref = jnp.asarray(random_steps(n, key=k_r, min_hold=lo, max_hold=hi, low=-amplitude,
                                   high=amplitude))[:, 0]  # fmt: skip
    signs = jr.rademacher(k_d, (n // dither_hold + 1,), dtype=ref.dtype)
    d = dither * jnp.repeat(signs, dither_hold)[:n]
    if K is None:
        design = drive.with_parametrisation("log_diag").design
        K = design.gain(bryson_log_weights(design)).K
    ctrl = DitheredController(inner=drive.controller(jnp.asarray(K, ref.dtype)), dither=d,
                              dt=drive.design.dt)  # fmt: skip
    ts = jnp.arange(n, dtype=ref.dtype) * dt
    scenario = Scenario(reference=_SampledReference(ref, jnp.asarray(dt, ref.dtype)))
    run = simulate_closed_loop(
        drive.params, ctrl, scenario, ts, model="stepper", method="rk4",
        force_limit=drive.force_limit, substeps=drive.substeps,
    )  # fmt: skip
    x, u = np.asarray(run.x), np.asarray(run.u)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise RuntimeError("the simulated bench experiment blew up (non-finite states)")
    y = x[:, [0, 2]] + noise_std * np.asarray(jr.normal(k_n, (n, 2), ref.dtype))
    return IOData(
        u[:, None], y, dt, input_names=("F_m",), output_names=("x1", "x2"),
        input_units=("N",), output_units=("m", "m"),
        source=f"bench_record(duration={duration}, dither={dither} N, seed key)",
    )  # fmt: skip
