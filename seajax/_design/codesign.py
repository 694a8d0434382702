r"""Co-design of the spring, the lead screw and the LQR weights under the safety envelope.

Design vector (8 numbers, all in a box): $z = [\ln k,\ \ln \ell,\ \log_{10}\mathrm{diag}\,Q\ (5),\
\log_{10} R]$ with $k$ the stiffness of each of the four springs (10-200 N/mm, the issue's
range) and $\ell$ the screw lead (2-16 mm: Tr8x2 to ball screws). The controller is the
LQI of `sea_lqr` on the torque-mode linearisation (`include_rotor=True`: the lead sets
the reflected rotor inertia $\eta J/\rho^2$, the stall force $2\pi\eta k_m I/\ell$ and
the motor speed $2\pi v_1/\ell$, so the lead trades force against speed).

Cost of a design for a task (a `Scenario` on a grid `ts`):

$$J(z) = \ln \mathrm{ISE}(z) + w \sum_i \max(0, -m_i(z))^2$$

with the ISE of $x_2 - r$ from the fast exact linear closed loop (`closed_loop(...,
method="exact")`, differentiable, vmapped over designs) and the margins $m_i$ of
`safety_report` (interaction force capped at `cap`, deflection, stroke, motor speed,
force without saturation, voltage, bandwidth, stability). The exact path has no
saturation; the `force` margin keeps the command below the stall force, which is what
makes the linear prediction valid. Chosen designs are checked on the stepper plant with
diffrax (`check_on_stepper`).

Optimisers: `optimise_codesign` (optax Adam through the closed loop, the box mapped by a
sigmoid) and `pso_codesign` (`seajax._tune.pso.pso`, the issue-4 swarm). The Pareto
front over stiffness and force cap is in `seajax._design.pareto`.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from .._control.closed_loop import ClosedLoopResult, closed_loop
from .._control.controller import closed_loop_matrices, sea_lqr
from .._control.measures import ise
from .._control.scenario import ForearmLoad, Scenario, StrokeReference
from .._params import SEAParams
from .._plant.linear import linear_model
from .._plant.trials import PAPER_TRIALS
from .safety import SafetyLimits, SafetyReport, safety_penalty, safety_report

__all__ = [
    "CoDesignTask",
    "codesign_task",
    "CoDesignEval",
    "evaluate_design",
    "CoDesignResult",
    "optimise_codesign",
    "pso_codesign",
    "paper_trials",
    "TrialPoints",
    "check_on_stepper",
    "BASELINE_LOG_WEIGHTS",
]

RPM = 2 * math.pi / 60
# log10 diag Q for [x1, v1, x2, v2, xi] and log10 R: a Bryson-style start (positions to
# 10 mm, velocities to 1 m/s, integral to 1 mm s, force to 1 kN).
BASELINE_LOG_WEIGHTS = (4.0, 0.0, 4.0, 0.0, 6.0, -6.0)


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


class CoDesignTask(eqx.Module):
    r"""A co-design job: the plant, the movement, the limits and the design box.

    **Fields:** `params` (base `SEAParams`; `k` and `lead` are overwritten by the design),
    `scenario` (`Scenario`), `ts` (s, uniform), `limits` (`SafetyLimits`, unresolved:
    the plant-derived limits follow each design's lead), `lower`, `upper` `(8,)` the box
    of $z$ (module doc), `penalty_weight` (weight $w$ of the safety penalty).
    """

    params: SEAParams
    scenario: Scenario
    ts: Float[Array, " times"]
    limits: SafetyLimits
    lower: Float[Array, " 8"]
    upper: Float[Array, " 8"]
    penalty_weight: Float[Array, ""] = eqx.field(converter=_f, default=100.0)

    def design(self, z: Float[Array, " 8"]) -> tuple[SEAParams, Array, Array]:
        """`(params, Q, R)` of a design vector `z`."""
        z = _f(z)
        p = self.params.replace(k=jnp.exp(z[0]), lead=jnp.exp(z[1]))
        return p, jnp.diag(10.0 ** z[2:7]), (10.0 ** z[7]).reshape(1, 1)

    def z0(self, stiffness: float | None = None, lead: float | None = None) -> Float[Array, " 8"]:
        """The baseline design: the base parameters' `k`, `lead` and `BASELINE_LOG_WEIGHTS`."""
        k = self.params.k if stiffness is None else stiffness
        ld = self.params.lead if lead is None else lead
        return jnp.concatenate([jnp.log(_f(jnp.stack([k, ld]))), _f(BASELINE_LOG_WEIGHTS)])


def codesign_task(
    params: SEAParams | None = None,
    *,
    stroke: float = 0.03,
    duration: float = 1.5,
    horizon: float = 2.0,
    dt: float = 2e-3,
    limits: SafetyLimits | None = None,
    forearm_mass: float | None = None,
    penalty_weight: float = 100.0,
    k_range: tuple[float, float] = (10e3, 200e3),
    lead_range: tuple[float, float] = (2e-3, 16e-3),
) -> CoDesignTask:
    r"""The default co-design task: an elbow flexion 30 -> 150 deg with the arm's weight.

    Reference: a min-jerk stroke of `stroke` m over `duration` s from t = 0
    (`StrokeReference`); disturbance: the forearm load $m g \sin\theta(t)$ along the same
    min-jerk flexion (`ForearmLoad(profile="min_jerk")`, Eq. 21), applied at t = 0 from
    rest: the arm is released onto the device (the worst case for the interaction force).
    Its mass and `g` are those of the simulated `params` (`forearm_mass` kg replaces
    `params.forearm_mass`). Horizon `horizon` s, grid `dt`.
    `k_range` N/m per spring (issue: 10-200 N/mm), `lead_range` m.
    """
    params = SEAParams() if params is None else params
    if forearm_mass is not None:
        params = params.replace(forearm_mass=forearm_mass)
    n = horizon / dt
    if not (dt > 0 and horizon > duration and abs(n - round(n)) < 1e-9 * n):
        raise ValueError(
            f"`horizon` must be a multiple of `dt` and longer than `duration`; got "
            f"horizon={horizon}, dt={dt}, duration={duration}"
        )
    if not (0 < k_range[0] < k_range[1]):
        raise ValueError(f"`k_range` must be (low, high) with 0 < low < high; got {k_range!r}")
    if not (0 < lead_range[0] < lead_range[1]):
        raise ValueError(
            f"`lead_range` must be (low, high) with 0 < low < high; got {lead_range!r}"
        )
    ts = jnp.linspace(0.0, horizon, int(round(n)) + 1)
    scenario = Scenario(
        reference=StrokeReference(start=0.0, end=stroke, duration=duration, t_start=0.0),
        disturbances=(ForearmLoad(duration=duration, profile="min_jerk"),),
    )
    lower = jnp.array(
        [math.log(k_range[0]), math.log(lead_range[0]), 0.0, -4.0, 0.0, -4.0, 2.0, -9.0]
    )
    upper = jnp.array(
        [math.log(k_range[1]), math.log(lead_range[1]), 8.0, 4.0, 8.0, 4.0, 10.0, -3.0]
    )
    return CoDesignTask(
        params=params, scenario=scenario, ts=ts,
        limits=SafetyLimits() if limits is None else limits,
        lower=lower, upper=upper, penalty_weight=penalty_weight,
    )  # fmt: skip


class CoDesignEval(eqx.Module):
    """One evaluated design: `cost` (the module's $J$), `ise` (m^2 s), `peak_force` (N,
    interaction), `report` (`SafetyReport`), `design_ok` (Riccati solve ok), `ok` (safe and
    designed)."""

    cost: Float[Array, ""]
    ise: Float[Array, ""]
    peak_force: Float[Array, ""]
    report: SafetyReport
    design_ok: Bool[Array, ""]

    @property
    def ok(self) -> Bool[Array, "..."]:
        return self.report.ok & self.design_ok


def _loop(task: CoDesignTask, z, *, model="linear", rtol=1e-7, atol=1e-10):
    p, Q, R = task.design(z)
    ctrl = sea_lqr(p, Q, R, include_rotor=True, throw=False)
    if model == "linear":
        res = closed_loop(p, ctrl, task.scenario, task.ts, include_rotor=True, method="exact")
    else:
        res = closed_loop(p, ctrl, task.scenario, task.ts, model="stepper", rtol=rtol, atol=atol)
    lm = linear_model(p, include_rotor=True)
    Acl, Bw = closed_loop_matrices(lm.A, lm.B_control, lm.B_disturbance, ctrl)
    c = jnp.zeros(Acl.shape[0], Acl.dtype).at[2].set(1.0)
    return p, ctrl, res, (Acl, Bw[:, 0], c)


def _eval(task, z, cap, res: ClosedLoopResult, p, ctrl, cl, u_command=None):
    limits = eqx.tree_at(lambda s: s.max_interaction_force, task.limits, _f(cap))
    rep = safety_report(res, p, limits=limits, closed_loop=cl, u_command=u_command)
    J_ise = ise(task.ts, res.error)
    design_ok = ctrl.design.ok
    pen = safety_penalty(rep, weight=task.penalty_weight)
    cost = jnp.log(jnp.maximum(J_ise, 1e-30)) + pen
    cost = jnp.where(design_ok & jnp.isfinite(cost), cost, jnp.inf)
    return CoDesignEval(cost=cost, ise=J_ise, peak_force=rep.peak_interaction_force,
                        report=rep, design_ok=design_ok)  # fmt: skip


def evaluate_design(
    task: CoDesignTask, z: Float[Array, " 8"], *, cap: float | None = None
) -> CoDesignEval:
    """Evaluate design `z` on the fast exact linear closed loop (jit/vmap/grad-able).

    `cap`: the interaction-force limit, N (default `task.limits.max_interaction_force`).
    """
    cap = task.limits.max_interaction_force if cap is None else cap
    p, ctrl, res, cl = _loop(task, z)
    return _eval(task, z, cap, res, p, ctrl, cl)


def check_on_stepper(
    task: CoDesignTask,
    z: Float[Array, " 8"],
    *,
    cap: float | None = None,
    rtol: float = 1e-7,
    atol: float = 1e-10,
) -> CoDesignEval:
    """Evaluate design `z` on the nonlinear stepper plant in torque mode (diffrax; force
    limited at the stall force; the unsaturated command is reported, so saturation shows
    as a `force` violation)."""
    cap = task.limits.max_interaction_force if cap is None else cap
    p, ctrl, res, cl = _loop(task, z, model="stepper", rtol=rtol, atol=atol)
    return _eval(task, z, cap, res, p, ctrl, cl, u_command=res.u_command)


class CoDesignResult(eqx.Module):
    """Result of `optimise_codesign`/`pso_codesign`: the best *safe* design found.

    **Fields:** `z` `(8,)`, `stiffness` (N/m per spring), `lead` (m), `Q` `(5, 5)`, `R`
    `(1, 1)`, `evaluation` (`CoDesignEval` at `z`), `history` (cost per iteration),
    `ok` (`True` iff `z` is inside the envelope: when no iterate was safe, `z` is the
    last iterate and `ok` is `False`; it is never reported as a safe optimum).
    """

    z: Float[Array, " 8"]  # the design vector (module doc)
    stiffness: Float[Array, ""]  # N/m, per spring
    lead: Float[Array, ""]  # m
    Q: Float[Array, "5 5"]  # LQI state weight
    R: Float[Array, "1 1"]  # N^-2
    evaluation: CoDesignEval
    history: Float[Array, " iters"]  # cost per iteration
    ok: Bool[Array, ""]


def _result(task, z, ev, history, ok):
    p, Q, R = task.design(z)
    return CoDesignResult(z=z, stiffness=p.k, lead=p.lead, Q=Q, R=R, evaluation=ev,
                          history=history, ok=ok)  # fmt: skip


def optimise_codesign(
    task: CoDesignTask,
    z0: Float[Array, " 8"],
    *,
    cap: float | None = None,
    fix_stiffness: bool = False,
    n_steps: int = 200,
    learning_rate: float = 0.05,
) -> CoDesignResult:
    r"""Gradient co-design: Adam (optax) on $J(z)$ through the exact linear closed loop.

    The box is mapped smoothly, $z = l + (u - l)\,\sigma(\theta)$. The best *safe* iterate
    (lowest cost with every margin `>= 0`) is kept. `fix_stiffness=True` optimises lead
    and weights at the stiffness of `z0` (the Pareto sweep). `cap`: interaction-force
    limit, N (traced: vmap over it). Pure and `vmap`-able over `z0` and `cap`.
    """
    if not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"`n_steps` must be a positive int; got {n_steps!r}")
    cap = task.limits.max_interaction_force if cap is None else _f(cap)
    lo, hi = task.lower, task.upper
    z0 = jnp.clip(_f(z0), lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
    s = (z0 - lo) / (hi - lo)
    theta0 = jnp.log(s) - jnp.log1p(-s)
    mask = jnp.ones(8).at[0].set(0.0 if fix_stiffness else 1.0)
    opt = optax.adam(learning_rate)

    def to_z(th):
        return lo + (hi - lo) * jax.nn.sigmoid(th)

    def loss(th):
        ev = evaluate_design(task, to_z(th), cap=cap)
        return ev.cost, ev

    def step(carry, _):
        th, st, best_c, best_th, any_ok = carry
        (c, ev), g = jax.value_and_grad(loss, has_aux=True)(th)
        g = jnp.where(jnp.isfinite(g), g, 0.0) * mask
        better = ev.ok & (c < best_c)
        best_c = jnp.where(better, c, best_c)
        best_th = jnp.where(better, th, best_th)
        upd, st_n = opt.update(g, st, th)
        th_n = optax.apply_updates(th, upd)
        # a failed design (Riccati failure, unstable, non-finite): step back halfway to
        # the best safe iterate and restart Adam's moments
        failed = ~jnp.isfinite(c)
        th_n = jnp.where(failed, best_th + 0.5 * (th - best_th), th_n)
        st_n = jax.tree_util.tree_map(lambda a, b: jnp.where(failed, a, b), opt.init(th), st_n)
        return (th_n, st_n, best_c, best_th, any_ok | ev.ok), c

    init = (theta0, opt.init(theta0), jnp.asarray(jnp.inf), theta0, jnp.asarray(False))
    (th, _, best_c, best_th, any_ok), hist = jax.lax.scan(step, init, None, length=n_steps)
    ev_last = evaluate_design(task, to_z(th), cap=cap)
    take_last = ev_last.ok & (ev_last.cost < best_c)
    best_th = jnp.where(take_last | ~any_ok, th, best_th)
    z = to_z(best_th)
    ev = evaluate_design(task, z, cap=cap)
    return _result(task, z, ev, hist, ev.ok)


def pso_codesign(
    task: CoDesignTask,
    *,
    key: PRNGKeyArray,
    cap: float | None = None,
    n_particles: int = 16,
    n_iters: int = 40,
) -> CoDesignResult:
    """Co-design by particle swarm (`seajax._tune.pso.pso`, the issue-4 PSO) over the box.

    The swarm minimises $J$ (penalised: unsafe designs score high but finite, failed
    designs `+inf`). The returned design carries its `ok` flag.
    """
    from .._tune.pso import pso

    cap = task.limits.max_interaction_force if cap is None else _f(cap)
    res = pso(lambda z, c: evaluate_design(task, z, cap=c).cost, task.lower, task.upper,
              key=key, n_particles=n_particles, n_iters=n_iters, args=cap,
              bounds="reflect")  # fmt: skip
    z = res.best_position
    ev = evaluate_design(task, z, cap=cap)
    return _result(task, z, ev, res.history, ev.ok)


class TrialPoints(eqx.Module):
    """The paper's Table 2 trials in the co-design task: `stiffness` (N/m), `speed_rpm`,
    `ise` (m^2 s), `peak_force` (N), `ok`, `violations` (list per trial, eager)."""

    stiffness: Float[Array, " 4"]  # N/m, per spring
    speed_rpm: Float[Array, " 4"]  # motor speed limit, rpm
    ise: Float[Array, " 4"]  # m^2 s
    peak_force: Float[Array, " 4"]  # N, interaction
    ok: Bool[Array, " 4"]
    margins: Float[Array, "4 8"]  # in the order of `CONSTRAINTS`


def paper_trials(
    task: CoDesignTask,
    *,
    log_weights: Float[Array, " 6"] | None = None,
    model: str = "linear",
    trials=PAPER_TRIALS,
) -> TrialPoints:
    r"""Place the paper's four design trials (Table 2) in the co-design task.

    Each trial fixes the spring (50 or 100 N/mm per spring) and the motor speed (150 or
    350 rpm). The paper drives the motor open loop at that speed; here the speed is the
    motor speed limit (`SEAParams.speed_limit`, the safety envelope's `speed` limit, and
    on the stepper the drive's speed limiter), the lead the base parameters' (8 mm), and
    the controller the LQI with `log_weights` (default `BASELINE_LOG_WEIGHTS`): the
    paper's hand-picked designs with a fixed controller. `model="linear"` (exact) or
    `"stepper"` (diffrax, torque mode).
    """
    if model not in ("linear", "stepper"):
        raise ValueError(f"`model` must be 'linear' or 'stepper'; got {model!r}")
    tr = _f(trials)
    w = _f(BASELINE_LOG_WEIGHTS if log_weights is None else log_weights)

    def one(k, rpm):
        t = eqx.tree_at(lambda s: s.params, task, task.params.replace(speed_limit=rpm * RPM))
        z = jnp.concatenate([jnp.log(jnp.stack([k, t.params.lead])), w])
        return evaluate_design(t, z) if model == "linear" else check_on_stepper(t, z)

    ev = jax.jit(jax.vmap(one))(tr[:, 0], tr[:, 1])
    return TrialPoints(stiffness=tr[:, 0], speed_rpm=tr[:, 1], ise=ev.ise,
                       peak_force=ev.peak_force, ok=ev.ok, margins=ev.report.margins)  # fmt: skip
