r"""The safety envelope of a controlled SEA: what a patient's limb and the hardware must not see.

For a closed-loop response (any plant, any controller) `safety_report` measures:

- `interaction_force`: $\max_t |4k(x_1 - x_2) + 2C_1(v_1 - v_2)|$, N, the force the
  springs and rods pass to the limb (`ClosedLoopResult.interaction_force`).
  Limit 160 N: ISO/TS 15066 Annex A, lower arm/wrist, quasi-static contact.
- `deflection`: $\max_t |x_1 - x_2|$, m. Limit 10 mm: assumed spring travel (about
  25 % of a 40 mm die spring).
- `stroke`: the carriage $x_1$ inside `[stroke_min, stroke_max]`, m: the end stops,
  `SEAParams.stroke_min/max`.
- `speed`: $\max_t |\dot x_1|/\rho$, rad/s (motor). Limit `SEAParams.speed_limit`.
- `force`: $\max_t |u_{cmd}|$, N (commanded screw force). Limit `stall_force(params)`:
  the drive's limit, i.e. no saturation.
- `voltage`: $\max_t |V|$, V (phase-voltage estimate, below). Limit
  `SEAParams.supply_voltage`.
- `bandwidth`: the -3 dB frequency of reference $\to x_2$, Hz. Limits 1-10 Hz (below).
- `stable`: the closed-loop design model is Hurwitz.

The phase-voltage estimate is the field-oriented steady state of the torque-mode drive
($i_d = 0$, $i_q = T/k_m$, $T = \rho F/\eta$, $\omega_e = N_r\omega$):
$V = \sqrt{(R i_q + k_m\omega)^2 + (\omega_e L i_q)^2}$ (no $L\,di/dt$ term).

Each margin is normalised so that `>= 0` is safe: $1 - v/v_{max}$ for the peaks,
the distance to the nearer end stop over half the stroke,
$\min(f_{bw}/f_{min} - 1,\ 1 - f_{bw}/f_{max})$ for the bandwidth. The paper names
patient safety as its concern but gives no limit (its Sec. 1); the defaults above are
assumptions, to be replaced by the clinician's values.
The 1 Hz minimum bandwidth is a performance floor: therapy movements of the elbow are
slow (about 0.5-1 Hz), so a loop that cannot follow 1 Hz lags the patient. The 10 Hz
ceiling keeps the position loop an order of magnitude under the spring resonance
(about 125 Hz at 50 N/mm with the reflected rotor) and 100x under a 1 kHz sample rate,
and stops a tuner from buying tracking error with an ever stiffer loop that the patient
would feel as a rigid robot (the point of a series elastic actuator is the opposite).

`safety_penalty` turns the margins into a differentiable exterior penalty or an interior
log barrier for tuning; `SafeDesign` and `select_safe` carry the `ok` flag with every
controller so that a violating design is never returned as "best" silently.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._control.structure import is_hurwitz
from .._jit import compiled_outside_jit
from .._params import SEAParams
from .._plant.stepper import stall_force

__all__ = [
    "CONSTRAINTS",
    "SafetyLimits",
    "SafetyReport",
    "SafeDesign",
    "safety_report",
    "envelope_peaks",
    "envelope_report",
    "safety_penalty",
    "margin_penalty",
    "select_safe",
    "bandwidth",
    "phase_voltage",
]

CONSTRAINTS = (
    "interaction_force",
    "deflection",
    "stroke",
    "speed",
    "force",
    "voltage",
    "bandwidth",
    "stable",
)


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _opt(x):
    return None if x is None else _f(x)


class SafetyLimits(eqx.Module):
    r"""The limits of the safety envelope (see the module table for sources).

    Fields left `None` are taken from the plant by `resolve(params)`: `stroke_min`,
    `stroke_max` (m, `SEAParams` end stops), `max_speed` (rad/s, `SEAParams.speed_limit`),
    `max_force` (N, `stall_force(params)`), `max_voltage` (V, `SEAParams.supply_voltage`).

    **Fields:** `max_interaction_force` (N, default 160), `max_deflection` (m, default
    0.01), `min_bandwidth`, `max_bandwidth` (Hz, default 1 and 10), and the
    plant-derived ones above.
    """

    max_interaction_force: Float[Array, ""] = eqx.field(converter=_f, default=160.0)
    max_deflection: Float[Array, ""] = eqx.field(converter=_f, default=0.01)
    min_bandwidth: Float[Array, ""] = eqx.field(converter=_f, default=1.0)
    max_bandwidth: Float[Array, ""] = eqx.field(converter=_f, default=10.0)
    stroke_min: Float[Array, ""] | None = eqx.field(converter=_opt, default=None)
    stroke_max: Float[Array, ""] | None = eqx.field(converter=_opt, default=None)
    max_speed: Float[Array, ""] | None = eqx.field(converter=_opt, default=None)
    max_force: Float[Array, ""] | None = eqx.field(converter=_opt, default=None)
    max_voltage: Float[Array, ""] | None = eqx.field(converter=_opt, default=None)

    def __check_init__(self):
        for name in ("max_interaction_force", "max_deflection", "min_bandwidth",
                     "max_bandwidth", "max_speed", "max_force", "max_voltage"):  # fmt: skip
            v = getattr(self, name)
            if v is None:
                continue
            try:
                vv = np.asarray(v)
            except Exception:  # traced
                continue
            if not np.all(vv > 0):
                raise ValueError(f"SafetyLimits.{name} must be > 0; got {vv!r}")

    def resolve(self, params: SEAParams) -> SafetyLimits:
        """A copy with every `None` field filled from `params` (see the class doc)."""
        fill = {
            "stroke_min": params.stroke_min,
            "stroke_max": params.stroke_max,
            "max_speed": params.speed_limit,
            "max_force": stall_force(params),
            "max_voltage": params.supply_voltage,
        }
        out = self
        for name, value in fill.items():
            if getattr(out, name) is None:
                out = eqx.tree_at(lambda s, n=name: getattr(s, n), out, _f(value),
                                  is_leaf=lambda x: x is None)  # fmt: skip
        return out


class SafetyReport(eqx.Module):
    r"""The safety envelope of one closed-loop response.

    **Fields** (peaks over the record): `peak_interaction_force` (N), `peak_deflection`
    (m), `x1_min`, `x1_max` (m, carriage), `peak_speed` (rad/s, motor), `peak_command`
    (N, commanded force before saturation), `peak_voltage` (V), `bandwidth` (Hz),
    `stable` (bool), `margins` `(8,)` in the order of `CONSTRAINTS` (`>= 0` safe),
    `limits` (the resolved `SafetyLimits`).

    **Properties:** `ok` (every margin `>= 0`; NaN fails), `violations` (names of the
    violated constraints; eager), `as_dict()`.
    """

    peak_interaction_force: Float[Array, ""]
    peak_deflection: Float[Array, ""]
    x1_min: Float[Array, ""]
    x1_max: Float[Array, ""]
    peak_speed: Float[Array, ""]
    peak_command: Float[Array, ""]
    peak_voltage: Float[Array, ""]
    bandwidth: Float[Array, ""]
    stable: Bool[Array, ""]
    margins: Float[Array, " 8"]
    limits: SafetyLimits

    @property
    def ok(self) -> Bool[Array, "..."]:
        return jnp.all(self.margins >= 0, axis=-1)  # NaN fails; +inf (not checked) passes

    @property
    def violations(self) -> list[str]:
        """Names of the violated constraints (a single, unbatched report; eager)."""
        m = np.asarray(self.margins)
        if m.ndim != 1:
            raise ValueError(
                f"`violations` needs an unbatched report; margins have shape {m.shape}"
            )
        return [name for name, v in zip(CONSTRAINTS, m) if not v >= 0]

    def as_dict(self) -> dict:
        d = {
            k: float(np.asarray(getattr(self, k)))
            for k in ("peak_interaction_force", "peak_deflection", "x1_min", "x1_max",
                      "peak_speed", "peak_command", "peak_voltage", "bandwidth")
        }  # fmt: skip
        d["stable"] = bool(np.asarray(self.stable))
        d["margins"] = {n: float(v) for n, v in zip(CONSTRAINTS, np.asarray(self.margins))}
        d["ok"] = bool(np.asarray(self.ok))
        d["violations"] = self.violations
        return d


def phase_voltage(
    params: SEAParams, force: Float[Array, "..."], v1: Float[Array, "..."]
) -> Float[Array, "..."]:
    r"""Phase-voltage amplitude the torque-mode drive needs, V (field-oriented steady state).

    $V = \sqrt{(R i_q + k_m\omega)^2 + (N_r\omega L i_q)^2}$ with $\omega = v_1/\rho$
    (rad/s) and $i_q = \rho F / (\eta k_m)$ (A) for the screw force `force` (N).
    """
    rho, eta = params.screw_ratio, params.efficiency
    omega = jnp.asarray(v1) / rho
    iq = rho * jnp.asarray(force) / (eta * params.torque_constant)
    vq = params.resistance * iq + params.torque_constant * omega
    vd = params.n_r * omega * params.inductance * iq
    s2 = vq**2 + vd**2
    pos = s2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s2, 1.0)), 0.0)  # NaN-free gradient at 0


def _gain(A, b, c, w, dt=None):
    n = A.shape[0]
    s = 1j * w if dt is None else jnp.exp(1j * w * dt)  # continuous, or discrete: z = e^{jw dt}
    M = s * jnp.eye(n, dtype=jnp.complex128 if A.dtype == jnp.float64 else jnp.complex64) - A
    return jnp.abs(c @ jnp.linalg.solve(M, b.astype(M.dtype)))


def bandwidth(
    A: Float[Array, "n n"],
    b: Float[Array, " n"],
    c: Float[Array, " n"],
    *,
    dbdrop: float = -3.0,
    f_min: float = 1e-3,
    f_max: float = 1e3,
    n_grid: int = 200,
    n_bisect: int = 40,
    dt: float | None = None,
) -> Float[Array, ""]:
    r"""First frequency where $|G(j\omega)|$ drops `dbdrop` dB below the DC gain, Hz.

    `dt` (s): a discrete-time loop $x_{k+1} = A x_k + b r_k$ sampled every `dt`, its
    response $G(e^{j\omega\,dt})$ (DC gain at $z = 1$, `A` Schur stable), searched up to
    the Nyquist frequency at most; `None` (default): continuous time, as follows.

    $G(s) = c^T (sI - A)^{-1} b$ (single input, single output; `A` Hurwitz), python-control's
    `bandwidth` convention. A log grid of `n_grid` points on `[f_min, f_max]` brackets the
    first crossing, `n_bisect` bisections in $\log f$ refine it to rounding, and one Newton
    step with the gradient flowing gives the implicit derivative
    $\partial f/\partial\theta = -g_\theta / g_f$ ($g = |G(j2\pi f)|^2 - c^2|G(0)|^2$).
    Returns `f_max` when no crossing lies below it (bandwidth at least `f_max`) and `nan`
    when the DC gain is zero.
    """
    A = _f(A)
    b, c = _f(b).astype(A.dtype), _f(c).astype(A.dtype)
    if dt is not None:
        dt = float(dt)
        f_max = min(f_max, 0.5 / dt)
    level = 10.0 ** (dbdrop / 20.0)
    return _bandwidth(A, b, c, level=level, f_min=float(f_min), f_max=float(f_max),
                      n_grid=int(n_grid), n_bisect=int(n_bisect), dt=dt)  # fmt: skip


@compiled_outside_jit(static_argnames=("level", "f_min", "f_max", "n_grid", "n_bisect", "dt"))
def _bandwidth(A, b, c, *, level, f_min, f_max, n_grid, n_bisect, dt):
    """`bandwidth` once its arguments are checked: one compiled program for each setting."""
    if dt is None:
        g0 = jnp.abs(c @ jnp.linalg.solve(-A, b))
    else:
        g0 = jnp.abs(c @ jnp.linalg.solve(jnp.eye(A.shape[0], dtype=A.dtype) - A, b))
    target = level * g0

    def g(logf):
        return _gain(A, b, c, 2 * jnp.pi * jnp.exp(logf), dt) - target

    logs = jnp.linspace(np.log(f_min), np.log(f_max), n_grid)
    vals = jax.vmap(g)(jax.lax.stop_gradient(logs))
    below = vals < 0
    i = jnp.argmax(below)
    found = jnp.any(below)
    lo = jnp.where(i > 0, logs[jnp.maximum(i - 1, 0)], logs[0])
    hi = logs[i]
    gs = jax.lax.stop_gradient

    def bis(_, lh):
        lo_, hi_ = lh
        mid = 0.5 * (lo_ + hi_)
        neg = gs(g(mid)) < 0
        return jnp.where(neg, lo_, mid), jnp.where(neg, mid, hi_)

    lo, hi = jax.lax.fori_loop(0, n_bisect, bis, (gs(lo), gs(hi)))
    x = gs(0.5 * (lo + hi))
    slope = gs(jax.grad(g)(x))
    x = x - g(x) / jnp.where(slope == 0, 1.0, slope)  # value unchanged; implicit gradient
    f = jnp.exp(x)
    f = jnp.where(found, f, f_max)
    return jnp.where(g0 > 0, f, jnp.nan)


def safety_report(
    result,
    params: SEAParams,
    *,
    limits: SafetyLimits | None = None,
    u_command: Float[Array, " times"] | None = None,
    closed_loop: tuple[Array, Array, Array] | None = None,
) -> SafetyReport:
    r"""Measure a closed-loop response against the safety envelope (module table).

    **Arguments:**

    - `result`: a `ClosedLoopResult` (`closed_loop`, `lqg_closed_loop`,
      `discrete_closed_loop`): uses `x`, `u`, `deflection`.
    - `params`: the plant's `SEAParams` (spring stiffness, screw, motor).
    - `limits`: `SafetyLimits` (default `SafetyLimits()`), resolved against `params`.
    - `u_command`: the force command before saturation, N (default `result.u`; pass it
      when the loop saturates so that saturation counts as a violation).
    - `closed_loop`: `(A_cl, b_r, c_y)`: the closed-loop design model, reference input
      column and output row for the bandwidth and stability, or `(A_cl, b_r, c_y, dt)`
      for a sampled loop (Schur stability, the discrete response); `None` skips both
      (margins `+inf`, i.e. not checked).

    **Returns:** a `SafetyReport`. jit-, vmap- and grad-able (peaks are `max`, whose
    gradient is that of the peak sample).
    """
    limits = (SafetyLimits() if limits is None else limits).resolve(params)
    u_cmd = result.u if u_command is None else jnp.asarray(u_command)
    peaks = envelope_peaks(result.x, result.interaction_force, result.u, u_cmd, params, limits)
    return envelope_report(peaks, limits, closed_loop=closed_loop)


def envelope_peaks(x, interaction_force, u, u_command, params: SEAParams, limits: SafetyLimits):
    """The peaks the envelope limits, over the samples of one run (axis 0), as a tuple
    `(|F_int|, |x1 - x2|, min x1, max x1, motor speed, |u_cmd|, phase voltage)`.

    `limits` must be resolved (`SafetyLimits.resolve`). The running form (a running max
    over samples, as the lock-step fitness keeps it) is `envelope_sample` with `max`.
    """
    return tuple(jnp.max(v, axis=0) if i not in (2,) else jnp.min(v, axis=0)
                 for i, v in enumerate(envelope_sample(x, interaction_force, u, u_command,
                                                       params, limits)))  # fmt: skip


def envelope_sample(x, interaction_force, u, u_command, params: SEAParams, limits):
    """The per-sample quantities of `envelope_peaks` (`x` `(..., 4)`: one sample, a run,
    or a batch of particles at one sample)."""
    x1, v1, x2 = x[..., 0], x[..., 1], x[..., 2]
    volts = phase_voltage(params, jnp.clip(u, -limits.max_force, limits.max_force), v1)
    return (jnp.abs(interaction_force), jnp.abs(x1 - x2), x1, x1,
            jnp.abs(v1) / params.screw_ratio, jnp.abs(u_command), volts)  # fmt: skip


def envelope_report(peaks, limits: SafetyLimits, *, closed_loop=None) -> SafetyReport:
    """The `SafetyReport` of the peaks of `envelope_peaks` (resolved `limits`)."""
    peak_f, peak_d, x1min, x1max, speed, peak_u, volts = peaks
    dtype = jnp.result_type(peak_f)
    half = 0.5 * (limits.stroke_max - limits.stroke_min)
    stroke_margin = jnp.minimum(limits.stroke_max - x1max, x1min - limits.stroke_min) / half
    if closed_loop is None:
        bw = jnp.asarray(jnp.inf, dtype)
        stable = jnp.asarray(True)
        bw_margin = jnp.asarray(jnp.inf, dtype)
        st_margin = jnp.asarray(jnp.inf, dtype)
    else:
        A_cl, b_r, c_y, *dt = closed_loop
        if dt:  # a sampled loop (A_cl, b_r, c_y, dt)
            stable = jnp.max(jnp.abs(jnp.linalg.eigvals(A_cl))) < 1.0
            bw = bandwidth(A_cl, b_r, c_y, dt=float(dt[0]))
        else:
            stable = is_hurwitz(A_cl)
            bw = bandwidth(A_cl, b_r, c_y)
        bw_margin = jnp.minimum(bw / limits.min_bandwidth - 1.0, 1.0 - bw / limits.max_bandwidth)
        bw_margin = jnp.where(jnp.isfinite(bw), bw_margin, -1.0)
        st_margin = jnp.where(stable, 1.0, -1.0).astype(dtype)
    margins = jnp.stack([
        1 - peak_f / limits.max_interaction_force,
        1 - peak_d / limits.max_deflection,
        stroke_margin,
        1 - speed / limits.max_speed,
        1 - peak_u / limits.max_force,
        1 - volts / limits.max_voltage,
        bw_margin,
        st_margin,
    ])  # fmt: skip
    return SafetyReport(
        peak_interaction_force=peak_f, peak_deflection=peak_d, x1_min=x1min, x1_max=x1max,
        peak_speed=speed, peak_command=peak_u, peak_voltage=volts, bandwidth=bw,
        stable=stable, margins=margins, limits=limits,
    )  # fmt: skip


def safety_penalty(
    report: SafetyReport,
    *,
    kind: str = "quadratic",
    weight: float = 1.0,
    cap: float = 1.0,
) -> Float[Array, ""]:
    r"""A differentiable safety term for tuning, from the margins $m_i$ of `report`.

    - `"quadratic"` (exterior penalty, zero inside the envelope):
      $P = w\sum_i \max(0, -m_i)^2$;
    - `"barrier"` (interior log barrier, `+inf` outside):
      $P = -w\sum_i \log\min(m_i, \text{cap})$ for all $m_i > 0$, else $+\infty$.

    An unstable closed loop gives `+inf` in both. Add it to the tuning cost; a design
    with a finite barrier is strictly inside the envelope.
    """
    if kind not in ("quadratic", "barrier"):
        raise ValueError(f"`kind` must be 'quadratic' or 'barrier'; got {kind!r}")
    return jnp.where(report.stable, margin_penalty(report.margins, kind=kind, weight=weight,
                                                   cap=cap), jnp.inf)  # fmt: skip


def margin_penalty(
    margins: Float[Array, " n"], *, kind: str = "quadratic", weight: float = 1.0, cap: float = 1.0
) -> Float[Array, ""]:
    """`safety_penalty` of the margins alone (`>= 0` safe; NaN violated)."""
    if kind not in ("quadratic", "barrier"):
        raise ValueError(f"`kind` must be 'quadratic' or 'barrier'; got {kind!r}")
    m = margins
    finite = jnp.where(jnp.isfinite(m), m, jnp.where(jnp.isnan(m), -1.0, 1e300))
    if kind == "quadratic":
        p = weight * jnp.sum(jnp.maximum(0.0, -finite) ** 2)
    else:
        safe = jnp.all(finite > 0)
        clipped = jnp.minimum(jnp.where(finite > 0, finite, 1.0), cap)
        p = jnp.where(safe, -weight * jnp.sum(jnp.log(clipped)), jnp.inf)
    return p


class SafeDesign(eqx.Module):
    """A controller with its cost and its safety report: the `ok` flag travels with it.

    **Fields:** `controller` (any controller Module), `cost` (the tuning cost),
    `report` (`SafetyReport`). **Property:** `ok` (= `report.ok`).
    """

    controller: eqx.Module
    cost: Float[Array, ""]
    report: SafetyReport

    @property
    def ok(self) -> Bool[Array, "..."]:
        return self.report.ok


def select_safe(
    costs: Float[Array, " n"], reports: SafetyReport, *, warn: bool = True
) -> tuple[int, bool]:
    """Index of the lowest-cost design among those inside the envelope; eager.

    `reports` is a batched `SafetyReport` (leading axis `n`, e.g. from `jax.vmap`).
    Returns `(index, ok)`. When no design is safe, returns the one with the least
    violation (largest worst margin) and `ok=False`, and warns (`warn=True`): a violating
    design is never returned as best silently.
    """
    c = np.asarray(costs, dtype=float)
    ok = np.asarray(reports.ok)
    if c.ndim != 1 or ok.shape != c.shape:
        raise ValueError(
            f"`costs` must be 1-D matching the reports' batch {ok.shape}; got {c.shape}"
        )
    good = ok & np.isfinite(c)
    if good.any():
        return int(np.argmin(np.where(good, c, np.inf))), True
    worst = np.nan_to_num(np.min(np.asarray(reports.margins), axis=-1), nan=-np.inf)
    i = int(np.argmax(worst))
    if warn:
        warnings.warn(
            f"select_safe: no design satisfies the safety envelope; returning index {i}, "
            f"the least violating (worst margin {worst[i]:.3g}), flagged ok=False",
            stacklevel=2,
        )
    return i, False
