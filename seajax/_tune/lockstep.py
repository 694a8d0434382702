r"""Many sampled state-feedback loops in lock step: the engine's batched strategy.

`lockstep(params, K, scenario, ts, ...)` runs `N` gains `K` `(N, 1, n_s)` as
`SampledStateFeedback` controllers on one plant (linear or stepper, with an optional
patient), all particles advancing together, and returns what a tuner needs of each run
without the trajectories: the sums of the task cost and the peaks of the safety envelope
(`seajax._design.safety.envelope_peaks`). It is the same loop as
`simulate_closed_loop(..., controller=SampledStateFeedback(...), method="rk4")` vmapped
over the gains (the same plant field, `_Plant.field`, and the same Runge-Kutta hold,
`_rk4_hold`; `tests/test_stepper_task.py` checks the two agree), arranged for speed:

- the states are kept with their components first and the particles last, `(7, N)`, so
  every operation of the field is one contiguous vector loop over the particles (a
  `jax.vmap` of the engine puts the particles first, `(N, 7)`, and ran 2.3x slower on
  the stepper: 460 against 1,070 runs/s, 1,000 particles, 2-core CPU);
- the cost and the peaks are reduced sample by sample in the scan's carry, so memory
  stays `O(N)` instead of `O(N x samples)`.

Differentiable (reverse mode through the scan), `jit`- and `vmap`-able (e.g. over
patients).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._control.closed_loop import _limit, _noise
from .._control.loop_plant import _rk4_hold, make_plant
from .._control.scenario import Scenario
from .._design.safety import envelope_sample
from .._params import SEAParams
from .._plant.patient import Patient

__all__ = ["LockstepRun", "ScenarioTable", "lockstep"]


class ScenarioTable(eqx.Module):
    r"""A scenario as the samples the lock step reads: the reference and the noise at the
    samples, the load on the half-step grid of the Runge-Kutta sub-steps.

    Scenarios of different kinds (a step, a stroke; a forearm, a step load) become arrays
    of the same shapes, so a tuple of them stacks and `jax.vmap` runs them all at once.
    `ScenarioTable.build(scenario, params, ts, substeps)` samples a `Scenario` (resolved
    against `params`); the load is then exact at the stage times, which lie on the grid.
    """

    r: Float[Array, " samples"]
    noise: Float[Array, "samples 4"]
    load_grid: Float[Array, " fine"]
    t0: Float[Array, ""]
    half_step: Float[Array, ""]

    @classmethod
    def build(cls, scenario: Scenario, params: SEAParams, ts, substeps: int) -> ScenarioTable:
        sc = scenario.resolve(params)
        dt = ts[1] - ts[0]
        half = dt / (2 * substeps)
        fine = ts[0] + jnp.arange(2 * substeps * (ts.shape[0] - 1) + 1, dtype=ts.dtype) * half
        return cls(r=jax.vmap(sc.reference)(ts), noise=_noise(sc, None, ts, 4),
                   load_grid=jax.vmap(sc.load)(fine), t0=ts[0], half_step=half)  # fmt: skip

    def load(self, t):
        """The load at a stage time `t` (on the half-step grid), N."""
        i = jnp.round((t - self.t0) / self.half_step).astype(jnp.int32)
        return self.load_grid[jnp.clip(i, 0, self.load_grid.shape[0] - 1)]


class LockstepRun(eqx.Module):
    r"""What `lockstep` keeps of each run (leading axis: the particles).

    **Fields:** `sum_e2` $\sum_k (x_{2,k} - r_k)^2$ (m^2), `sum_u2` $\sum_k u_k^2$ (N^2,
    the applied force), over every sample of `ts`; `peaks` the envelope's peaks
    (`envelope_peaks` order); `final` the plant state at the last sample `(N, n_state)`.
    """

    sum_e2: Float[Array, " N"]
    sum_u2: Float[Array, " N"]
    peaks: tuple
    final: Float[Array, "N n_state"]


def lockstep(
    params: SEAParams,
    K: Float[Array, "N 1 n_s"],
    C_int: Float[Array, "n_i 4"],
    scenario: Scenario | ScenarioTable,
    ts: Float[Array, " samples"],
    *,
    limits,  # a resolved SafetyLimits (for the peaks' voltage estimate)
    model: str = "stepper",
    force_limit: float | str | None = "stall",
    patient: Patient | None = None,
    substeps: int = 10,
    include_rotor: bool = False,
) -> LockstepRun:
    """Run the gains `K` as sampled state feedback in lock step on `ts` (module doc).

    `ts` is the uniform sample grid (the controller's `dt = ts[1] - ts[0]`);
    `scenario` a `Scenario` or its `ScenarioTable` (built against the loaded plant's
    parameters, with the patient's forearm mass); the noise (if any) is one record shared
    by every particle.
    """
    K = jnp.asarray(K)
    if K.ndim != 3 or K.shape[1] != 1:
        raise ValueError(f"`K` must have shape (N, 1, n_s); got {K.shape}")
    n, n_s = K.shape[0], K.shape[2]
    n_i = C_int.shape[0]
    if n_s != 4 + n_i:
        raise ValueError(f"`K` must have {4 + n_i} columns for {n_i} integrators; got {n_s}")
    plant = make_plant(params, model, include_rotor=include_rotor, patient=patient)
    p = plant.params
    table = (scenario if isinstance(scenario, ScenarioTable)
             else ScenarioTable.build(scenario, p, ts, substeps))  # fmt: skip
    limit = _limit(force_limit, params)
    dt = ts[1] - ts[0]
    V, r = table.noise, table.r
    z0 = jnp.broadcast_to(plant.rest(ts.dtype)[:, None], (plant.n_state, n))
    Kt = jnp.transpose(K[:, 0, :])  # (n_s, N)

    def sense(z, xi, k):
        x = plant.rows(z)  # (4, N)
        s = jnp.concatenate([x + V[k][:, None], xi])
        v = -jnp.sum(Kt * s, axis=0)  # (N,)
        u = v if limit is None else jnp.clip(v, -limit, limit)
        e = x[2] - r[k]
        f_int = 4 * p.k * (x[0] - x[2]) + 2 * p.c1 * (x[1] - x[3])
        q = envelope_sample(jnp.transpose(x), f_int, u, v, params, limits)
        return x, u, e, q

    def accumulate(acc, e, u, q):
        s2, peaks = acc
        new = tuple(jnp.minimum(a, b) if i == 2 else jnp.maximum(a, b)
                    for i, (a, b) in enumerate(zip(peaks, q)))  # fmt: skip
        return (s2 + jnp.stack([e**2, u**2]), new)

    def body(carry, k):
        z, xi, acc = carry
        x, u, e, q = sense(z, xi, k)
        acc = accumulate(acc, e, u, q)
        z = _rk4_hold(plant, table, z, u, ts[k], dt / substeps, substeps)
        xi = xi + dt * (C_int @ x - r[k])
        return (z, xi, acc), None

    x0, u0, e0, q0 = sense(z0, jnp.zeros((n_i, n), ts.dtype), 0)
    acc0 = (jnp.zeros((2, n), ts.dtype), tuple(jnp.full_like(a, jnp.inf) if i == 2 else
                                                jnp.full_like(a, -jnp.inf)
                                                for i, a in enumerate(q0)))  # fmt: skip
    carry = (z0, jnp.zeros((n_i, n), ts.dtype), acc0)
    nt = ts.shape[0]
    (zN, xiN, acc), _ = jax.lax.scan(body, carry, jnp.arange(nt - 1))
    _, uN, eN, qN = sense(zN, xiN, nt - 1)  # the last sample: measured, not applied
    s2, peaks = accumulate(acc, eN, uN, qN)
    return LockstepRun(sum_e2=s2[0], sum_u2=s2[1], peaks=peaks, final=jnp.transpose(zN))
