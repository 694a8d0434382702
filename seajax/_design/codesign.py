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
sigmoid) and `pso_codesign` (`seajax._tune.pso.pso`, the issue-4 swarm). `pareto_sweep`
runs the gradient optimiser for every (stiffness, force cap) pair of a grid in one `vmap`
(stiffness fixed per run) and `ParetoFront.nondominated` marks the designs that no other
safe design beats in all of stiffness, ISE and peak interaction force.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from .._control.closed_loop import (
    ClosedLoopResult,
    ForearmLoad,
    Scenario,
    StrokeReference,
    closed_loop,
    closed_loop_matrices,
    sea_lqr,
)
from .._control.measures import ise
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
    "ParetoFront",
    "pareto_sweep",
    "paper_trials",
    "TrialPoints",
    "check_on_stepper",
    "pareto_figure",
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
    `forearm_mass` (kg) defaults to `params.forearm_mass`. Horizon `horizon` s, grid `dt`.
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
        disturbances=(
            ForearmLoad(
                mass=params.forearm_mass, g=params.g, duration=duration, profile="min_jerk"
            ),
        ),  # fmt: skip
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
    ucmd = jax.vmap(ctrl)(res.x, res.xi, res.r)[:, 0]
    return _eval(task, z, cap, res, p, ctrl, cl, u_command=ucmd)


class CoDesignResult(eqx.Module):
    """Result of `optimise_codesign`/`pso_codesign`: the best *safe* design found.

    **Fields:** `z` `(8,)`, `stiffness` (N/m per spring), `lead` (m), `Q` `(5, 5)`, `R`
    `(1, 1)`, `evaluation` (`CoDesignEval` at `z`), `history` (cost per iteration),
    `ok` (`True` iff `z` is inside the envelope: when no iterate was safe, `z` is the
    last iterate and `ok` is `False`; it is never reported as a safe optimum).
    """

    z: Float[Array, " 8"]
    stiffness: Float[Array, ""]
    lead: Float[Array, ""]
    Q: Float[Array, "5 5"]
    R: Float[Array, "1 1"]
    evaluation: CoDesignEval
    history: Float[Array, " iters"]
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


class ParetoFront(eqx.Module):
    """`pareto_sweep` output, one entry per (stiffness, cap) run, flattened.

    **Fields:** `stiffness` (N/m per spring), `cap` (N), `lead` (m), `z` `(n, 8)`, `ise`
    (m^2 s), `peak_force` (N), `ok` (safe), `margins` `(n, 8)`. **Property:**
    `nondominated` (eager): safe designs that no other safe design beats in stiffness,
    ISE and peak force at once (all three minimised); `rows()` a list of dicts.
    """

    stiffness: Float[Array, " n"]
    cap: Float[Array, " n"]
    lead: Float[Array, " n"]
    z: Float[Array, "n 8"]
    ise: Float[Array, " n"]
    peak_force: Float[Array, " n"]
    ok: Bool[Array, " n"]
    margins: Float[Array, "n 8"]

    @property
    def nondominated(self) -> np.ndarray:
        F = np.stack([np.asarray(self.stiffness), np.asarray(self.ise),
                      np.asarray(self.peak_force)], axis=1)  # fmt: skip
        ok = np.asarray(self.ok)
        nd = ok.copy()
        for i in np.flatnonzero(ok):
            others = F[ok]
            dom = np.all(others <= F[i], axis=1) & np.any(others < F[i], axis=1)
            nd[i] = not dom.any()
        return nd

    def rows(self) -> list[dict]:
        nd = self.nondominated
        return [
            {
                "k_N_per_mm": float(self.stiffness[i]) / 1e3,
                "cap_N": float(self.cap[i]),
                "lead_mm": float(self.lead[i]) * 1e3,
                "ise_m2s": float(self.ise[i]),
                "peak_force_N": float(self.peak_force[i]),
                "ok": bool(self.ok[i]),
                "pareto": bool(nd[i]),
            }  # fmt: skip
            for i in range(self.ise.shape[0])
        ]


def pareto_sweep(
    task: CoDesignTask,
    stiffness: Float[Array, " n_k"],
    caps: Float[Array, " n_c"],
    *,
    n_steps: int = 150,
    learning_rate: float = 0.05,
    z0: Float[Array, " 8"] | None = None,
) -> ParetoFront:
    """Gradient co-design for every (stiffness, force cap) pair, in one `vmap`.

    Each run fixes the stiffness (N/m per spring) and optimises lead and weights under
    the cap (N) from the baseline `task.z0(k)` (or `z0` with its stiffness replaced).
    """
    ks = _f(stiffness).ravel()
    cs = _f(caps).ravel()
    K, Cc = jnp.meshgrid(ks, cs, indexing="ij")
    K, Cc = K.ravel(), Cc.ravel()
    base = task.z0() if z0 is None else _f(z0)
    Z0 = jax.vmap(lambda k: base.at[0].set(jnp.log(k)))(K)
    run = jax.jit(
        jax.vmap(
            lambda z, c: optimise_codesign(
                task, z, cap=c, fix_stiffness=True, n_steps=n_steps, learning_rate=learning_rate
            )
        )
    )
    res = run(Z0, Cc)
    ev = res.evaluation
    return ParetoFront(stiffness=res.stiffness, cap=Cc, lead=res.lead, z=res.z, ise=ev.ise,
                       peak_force=ev.peak_force, ok=res.ok, margins=ev.report.margins)  # fmt: skip


class TrialPoints(eqx.Module):
    """The paper's Table 2 trials in the co-design task: `stiffness` (N/m), `speed_rpm`,
    `ise` (m^2 s), `peak_force` (N), `ok`, `violations` (list per trial, eager)."""

    stiffness: Float[Array, " 4"]
    speed_rpm: Float[Array, " 4"]
    ise: Float[Array, " 4"]
    peak_force: Float[Array, " 4"]
    ok: Bool[Array, " 4"]
    margins: Float[Array, "4 8"]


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


def pareto_figure(front: ParetoFront, trials: TrialPoints | None = None, *, chosen=None):
    """Figure of the front: ISE vs stiffness and peak force vs ISE (matplotlib `Figure`).

    Safe designs are filled circles coloured by peak interaction force, unsafe ones grey
    crosses, non-dominated ones ringed; the paper's trials are blue diamonds (safe) or red
    squares (outside the envelope); `chosen` `(k N/m, ise, peak N)` a star.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    k = np.asarray(front.stiffness) / 1e3
    J = np.asarray(front.ise)
    F = np.asarray(front.peak_force)
    ok = np.asarray(front.ok)
    nd = front.nondominated
    fig = Figure(figsize=(11, 4.2), constrained_layout=True)
    ax1, ax2 = fig.subplots(1, 2)
    sc = None
    for ax, (x, y) in ((ax1, (k, J)), (ax2, (J, F))):
        ax.scatter(x[~ok], y[~ok], marker="x", c="0.6", label="unsafe")
        sc = ax.scatter(x[ok], y[ok], c=F[ok], cmap="viridis", s=28, label="safe")
        ax.scatter(x[nd], y[nd], facecolors="none", edgecolors="k", s=90, label="Pareto")
    if trials is not None:
        tk = np.asarray(trials.stiffness) / 1e3
        tJ, tF, tok = np.asarray(trials.ise), np.asarray(trials.peak_force), np.asarray(trials.ok)
        notes = []
        for i in range(tk.shape[0]):
            lab = f"T{i + 1}: {tk[i]:.0f} N/mm, {float(trials.speed_rpm[i]):.0f} rpm"
            lab += "" if tok[i] else " (unsafe)"
            kw = dict(
                marker="s" if not tok[i] else "D",
                s=60 if not tok[i] else 40,
                facecolors="w",
                edgecolors="tab:red" if not tok[i] else "tab:blue",
            )
            ax1.scatter([tk[i]], [tJ[i]], **kw)
            ax2.scatter([tJ[i]], [tF[i]], **kw)
            ax1.annotate(
                f"T{i + 1}", (tk[i], tJ[i]), fontsize=7, textcoords="offset points",
                xytext=(6 if i % 2 else -16, -10),
            )  # fmt: skip
            notes.append(lab)
        ax1.text(0.98, 0.7, "\n".join(notes), transform=ax1.transAxes, fontsize=7,
                 ha="right", va="top")  # fmt: skip
    if chosen is not None:
        ck, cJ, cF = chosen
        ax1.scatter([ck / 1e3], [cJ], marker="*", s=200, c="tab:orange", label="chosen")
        ax2.scatter([cJ], [cF], marker="*", s=200, c="tab:orange")
    ax1.set(xlabel="spring stiffness k per spring (N/mm)", ylabel="tracking ISE (m$^2$ s)",
            yscale="log", title="tracking vs stiffness")  # fmt: skip
    ax2.set(xlabel="tracking ISE (m$^2$ s)", ylabel="peak interaction force (N)", xscale="log",
            title="safety vs tracking")  # fmt: skip
    ax1.legend(fontsize=7)
    if sc is not None:
        fig.colorbar(sc, ax=ax2, label="peak interaction force (N)")
    return fig
