r"""Cost measures of a closed-loop response (paper Table 7), each a documented formula.

Integral measures take samples `f_k = f(t_k)` on a grid and a quadrature `rule`:
`"trapezoid"` (default, $\sum_k \tfrac12(f_k + f_{k+1})(t_{k+1} - t_k)$) or `"rectangle"`
($\sum_{k=0}^{N} f_k\,\Delta t$ over all samples with $\Delta t = t_1 - t_0$: the PSO
benchmark task's convention, `docs/pso_lqr_task.md`).

Step-response measures follow python-control's `step_info` exactly (same keys, same
definitions, values measured from 0 as python-control does): rise time 10-90 %,
settling time into a 2 % band, overshoot in percent.

For a linear closed loop from a known initial state the ISE also has an exact closed
form, `ise_lyapunov` (a Lyapunov equation), which must agree with the simulated ISE.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax.scipy.linalg import expm
from jaxtyping import Array, Float

from .._plant.discretize import balance
from .riccati import solve_continuous_lyapunov

__all__ = [
    "integrate_samples",
    "ise",
    "iae",
    "itae",
    "itse",
    "effort",
    "StepInfo",
    "step_info",
    "overshoot",
    "rise_time",
    "settling_time",
    "steady_state_error",
    "peak_interaction_force",
    "peak_deflection",
    "ise_lyapunov",
    "CostMeasures",
    "cost_measures",
    "weighted_sum",
    "DEFAULT_WEIGHTS",
    "DEFAULT_FLOORS",
]


def _check_tf(t, f, name="e"):
    t = jnp.asarray(t, dtype=jnp.result_type(float))
    f = jnp.asarray(f, dtype=t.dtype)
    if t.ndim != 1 or f.shape != t.shape:
        raise ValueError(
            f"`t` and `{name}` must be 1-D of equal length; got {t.shape} and {f.shape}"
        )
    return t, f


def integrate_samples(
    t: Float[Array, " times"], f: Float[Array, " times"], *, rule: str = "trapezoid"
) -> Array:
    r"""$\int f\,dt$ from samples: `"trapezoid"` or `"rectangle"` (see the module doc)."""
    t, f = _check_tf(t, f, "f")
    if rule == "trapezoid":
        return jnp.sum(0.5 * (f[1:] + f[:-1]) * jnp.diff(t))
    if rule == "rectangle":
        return jnp.sum(f) * (t[1] - t[0])
    raise ValueError(f"`rule` must be 'trapezoid' or 'rectangle'; got {rule!r}")


def ise(t, e, *, rule: str = "trapezoid") -> Array:
    r"""Integral of squared error, $\mathrm{ISE} = \int e(t)^2\,dt$ (m^2 s for a position error)."""
    t, e = _check_tf(t, e)
    return integrate_samples(t, e**2, rule=rule)


def iae(t, e, *, rule: str = "trapezoid") -> Array:
    r"""Integral of absolute error, $\mathrm{IAE} = \int |e(t)|\,dt$ (m s)."""
    t, e = _check_tf(t, e)
    return integrate_samples(t, jnp.abs(e), rule=rule)


def itae(t, e, *, rule: str = "trapezoid") -> Array:
    r"""Time-weighted absolute error, $\mathrm{ITAE} = \int (t - t_0)|e(t)|\,dt$ (m s^2)."""
    t, e = _check_tf(t, e)
    return integrate_samples(t, (t - t[0]) * jnp.abs(e), rule=rule)


def itse(t, e, *, rule: str = "trapezoid") -> Array:
    r"""Time-weighted squared error, $\mathrm{ITSE} = \int (t - t_0) e(t)^2\,dt$ (m^2 s^2)."""
    t, e = _check_tf(t, e)
    return integrate_samples(t, (t - t[0]) * e**2, rule=rule)


def effort(t, u, *, rule: str = "trapezoid") -> Array:
    r"""Control effort, $\int u(t)^2\,dt$ (N^2 s for the motor force)."""
    t, u = _check_tf(t, u, "u")
    return integrate_samples(t, u**2, rule=rule)


class StepInfo(eqx.Module):
    """python-control's `step_info` values (same keys via `as_dict()`), seconds and percent."""

    RiseTime: Array
    SettlingTime: Array
    SettlingMin: Array
    SettlingMax: Array
    Overshoot: Array
    Undershoot: Array
    Peak: Array
    PeakTime: Array
    SteadyStateValue: Array

    def as_dict(self) -> dict:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


def step_info(
    t: Float[Array, " times"],
    y: Float[Array, " times"],
    *,
    yfinal=None,
    settling_threshold: float = 0.02,
    rise_limits: tuple[float, float] = (0.1, 0.9),
) -> StepInfo:
    r"""Step-response characteristics, python-control `step_info` conventions, jit-able.

    With $y_\infty$ = `yfinal` (default the last sample) and $\sigma = \mathrm{sign}\,y_\infty$:

    - `RiseTime`: $t_{hi} - t_{lo}$, first times with $\sigma(y - 0.9 y_\infty) \ge 0$ and
      $\sigma(y - 0.1 y_\infty) \ge 0$;
    - `SettlingTime`: the sample after the last one with $|y/y_\infty - 1| \ge 0.02$
      (`nan` if the last sample is outside the band; `t_0` if never outside);
    - `Overshoot`: $100 (\max \sigma y - |y_\infty|)/|y_\infty|$ if positive, else 0 (%);
    - `Undershoot`: $-100\, y_{us}/y_\infty$ for the most opposite sample if of opposite
      sign, else 0 (%); `Peak`, `PeakTime`: largest $|y|$ and its time;
    - `SettlingMin`/`SettlingMax`: extremes after the rise (clipped by $y_\infty$).
    """
    t, y = _check_tf(t, y, "y")
    yinf = y[-1] if yfinal is None else jnp.asarray(yfinal, t.dtype)
    sg = jnp.sign(yinf)
    lo = jnp.argmax(sg * (y - rise_limits[0] * yinf) >= 0)
    hi = jnp.argmax(sg * (y - rise_limits[1] * yinf) >= 0)
    rise = t[hi] - t[lo]
    outside = jnp.abs(y / yinf - 1) >= settling_threshold
    n = y.shape[0]
    idx = jnp.arange(n)
    last_out = jnp.max(jnp.where(outside, idx, -1))
    settled = last_out + 1
    settling = jnp.where(settled < n, t[jnp.clip(settled, 0, n - 1)], jnp.nan)
    after = idx >= hi
    smin = jnp.minimum(jnp.min(jnp.where(after, y, jnp.inf)), yinf)
    smax = jnp.maximum(jnp.max(jnp.where(after, y, -jnp.inf)), yinf)
    dy = jnp.abs(jnp.max(sg * y)) - jnp.abs(yinf)
    os_ = jnp.where(dy > 0, jnp.abs(100.0 * dy / yinf), 0.0)
    ius = jnp.argmin(sg * y)
    us = jnp.where(sg * y[ius] < 0, -100.0 * y[ius] / yinf, 0.0)
    ip = jnp.argmax(jnp.abs(y))
    return StepInfo(
        RiseTime=rise, SettlingTime=settling, SettlingMin=smin, SettlingMax=smax,
        Overshoot=os_, Undershoot=us, Peak=jnp.abs(y[ip]), PeakTime=t[ip],
        SteadyStateValue=yinf,
    )  # fmt: skip


def overshoot(t, y, *, yfinal=None) -> Array:
    """Percent overshoot (python-control `step_info["Overshoot"]`)."""
    return step_info(t, y, yfinal=yfinal).Overshoot


def rise_time(t, y, *, yfinal=None) -> Array:
    """10-90 % rise time, s (python-control `step_info["RiseTime"]`)."""
    return step_info(t, y, yfinal=yfinal).RiseTime


def settling_time(t, y, *, yfinal=None, threshold: float = 0.02) -> Array:
    """Time to enter and stay in a `threshold` band (2 %) around `yfinal`, s (python-control)."""
    return step_info(t, y, yfinal=yfinal, settling_threshold=threshold).SettlingTime


def steady_state_error(y, r, *, window: int = 1) -> Array:
    r"""Steady-state error $r - y$ at the end of the record, averaged over the last
    `window` samples (units of `y`; signed)."""
    y, r = jnp.asarray(y), jnp.asarray(r)
    return jnp.mean(r[-window:] - y[-window:])


def peak_interaction_force(force) -> Array:
    r"""Peak interaction force $\max_k |F_k|$, N (the spring force on the limb; safety)."""
    return jnp.max(jnp.abs(jnp.asarray(force)))


def peak_deflection(deflection) -> Array:
    r"""Peak spring deflection $\max_k |x_{1,k} - x_{2,k}|$, m (safety, spring travel)."""
    return jnp.max(jnp.abs(jnp.asarray(deflection)))


def ise_lyapunov(
    A_cl: Float[Array, "n n"],
    C: Float[Array, "n_y n"],
    s0: Float[Array, " n"],
    *,
    T: float | None = None,
) -> Array:
    r"""Exact ISE of the autonomous linear system $\dot s = A_{cl} s$, $e = C s$, $s(0) = s_0$.

    $$\int_0^T e^T e\,dt = s_0^T (P - \Phi^T P \Phi) s_0,\quad
      A_{cl}^T P + P A_{cl} + C^T C = 0,\quad \Phi = e^{A_{cl} T}$$

    (`T=None`: infinite horizon, $s_0^T P s_0$; `A_cl` Hurwitz). For a step of a constant
    reference, apply it to the deviation from the equilibrium, $s_0 - s_\infty$.
    """
    A_cl = jnp.asarray(A_cl)
    C = jnp.atleast_2d(jnp.asarray(C, A_cl.dtype))
    s0 = jnp.asarray(s0, A_cl.dtype)
    P = solve_continuous_lyapunov(A_cl.T, -C.T @ C)
    if T is None:
        return s0 @ P @ s0
    d = balance(A_cl)
    Ab = A_cl * d[None, :] / d[:, None]
    Phi = d[:, None] * expm(Ab * T) / d[None, :]  # D expm(D^-1 A D T) D^-1
    return s0 @ (P - Phi.T @ P @ Phi) @ s0


class CostMeasures(eqx.Module):
    """All measures of one closed-loop response (see `cost_measures`), each a scalar."""

    ise: Array  # m^2 s
    iae: Array  # m s
    itae: Array  # m s^2
    itse: Array  # m^2 s^2
    effort: Array  # N^2 s
    overshoot: Array  # %
    rise_time: Array  # s
    settling_time: Array  # s
    steady_state_error: Array  # m
    peak_force: Array  # N
    peak_deflection: Array  # m


def cost_measures(result, *, rule: str = "trapezoid") -> CostMeasures:
    """Every measure of a `ClosedLoopResult` (error `x2 - r`, effort of `F_m`).

    Step measures use `yfinal` = the final reference value (the set point), not the last
    output sample, so a response that has not settled shows it.
    """
    t, e = result.ts, result.error
    info = step_info(t, result.y, yfinal=result.r[-1])
    return CostMeasures(
        ise=ise(t, e, rule=rule),
        iae=iae(t, e, rule=rule),
        itae=itae(t, e, rule=rule),
        itse=itse(t, e, rule=rule),
        effort=effort(t, result.u, rule=rule),
        overshoot=info.Overshoot,
        rise_time=info.RiseTime,
        settling_time=info.SettlingTime,
        steady_state_error=steady_state_error(result.y, result.r),
        peak_force=peak_interaction_force(result.interaction_force),
        peak_deflection=peak_deflection(result.deflection),
    )


DEFAULT_WEIGHTS = {"ise": 0.4, "overshoot": 0.2, "settling_time": 0.2, "effort": 0.2}
DEFAULT_FLOORS = {
    "ise": 1e-12, "iae": 1e-9, "itae": 1e-9, "itse": 1e-12, "effort": 1e-9, "overshoot": 1.0,
    "rise_time": 1e-3, "settling_time": 1e-3, "steady_state_error": 1e-6, "peak_force": 1e-3,
    "peak_deflection": 1e-6,
}  # fmt: skip


def weighted_sum(
    measures: CostMeasures,
    scales: CostMeasures,
    *,
    weights: dict[str, float] | None = None,
) -> Array:
    r"""The "weighted sum" of Table 7, defined (the paper does not): normalised measures.

    $$J_w = \sum_i w_i\, \frac{|m_i|}{\max(|s_i|, f_i)}$$

    `measures` $m$ of the design under test, `scales` $s$ of a reference design (e.g. the
    default LQR in the same scenario, which then scores $\sum_i w_i = 1$ over the measures
    above their floors; a zero overshoot scores 0), floors $f_i$
    (`DEFAULT_FLOORS`: 1 % overshoot, 1 ms, ... so a zero reference value does not divide
    by zero). Default weights `DEFAULT_WEIGHTS`: ISE 0.4, overshoot 0.2, settling time 0.2,
    effort 0.2. A non-finite measure (e.g. never settled) makes $J_w$ = inf.
    """
    weights = DEFAULT_WEIGHTS if weights is None else weights
    unknown = sorted(set(weights) - set(DEFAULT_FLOORS))
    if unknown:
        raise ValueError(
            f"`weights` has unknown measure(s) {unknown}; known: {sorted(DEFAULT_FLOORS)}"
        )
    total = jnp.asarray(0.0)
    for name, w in weights.items():
        m = jnp.abs(getattr(measures, name))
        s = jnp.maximum(jnp.abs(getattr(scales, name)), DEFAULT_FLOORS[name])
        term = w * m / s
        total = total + jnp.where(jnp.isfinite(term), term, jnp.inf)
    return total
