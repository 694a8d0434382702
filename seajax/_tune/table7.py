r"""Table 7 and Fig. 11 reproduced: default LQR against PSO-tuned LQRs, under disturbances.

Controllers tuned on the paper's linear model (all LQI on the end-effector position;
paper_notes.md items 3, 14, 16):

- `"LQR (Bryson)"`: the default, Bryson's rule (`bryson_log_weights`).
- `"LQR (identity)"`: $Q = I$, $R = 10^{-6}$, the default inside the paper's own
  parametrisation (the particle (1, 1) of the benchmark task). A tuned controller is
  compared with the default *of its own search space*: the paper's $Q = qI$ family cannot
  represent Bryson's weights, so PSO-LQR (paper) can be worse than Bryson while being
  better than the identity default (paper_notes.md item 15).
- `"PSO-LQR (paper)"`: the paper's configuration, Table 5: 10 particles, 1000
  iterations, $(q, r_w) \in [1, 100]^2$, $Q = qI$, $R = r_w 10^{-6}$, the benchmark cost.
- `"PSO-LQR (log-diag)"`: the improved parametrisation, $\log_{10}$ of the diagonal of
  `Q` and `R`, same budget.
- `"PSO + gradient"`: the log-diag PSO best refined by gradients through the Riccati
  solution and the exact closed-loop cost (optax).

Tuned on the drive (`drive=True`; `seajax._tune.safe`), the gain acting on the stepper
plant as the drive runs it, under the safety envelope in every scenario:

- `"LQR (Bryson, safe on the drive)"`: Bryson's rule scaled until safe (`safe_default`);
- `"PSO-LQR on the drive (safe)"`: log-diagonal PSO with Deb's feasibility rules;
- `"PSO + gradient on the drive (safe)"`: the same, refined by gradients through the
  sampled stepper loop with a log barrier on the margins.

Each is evaluated under the scenarios of `default_scenarios` on the linear plant (exact
path, continuous state feedback) and on the stepper plant in torque mode, run as the drive
runs a controller: sampled every 1 ms with the force held (`SampledStateFeedback`),
fixed Runge-Kutta sub-steps, the motor force limited at the drive's stall force. The
linear-tuned weights are designed there on the torque-mode linearisation
(`include_rotor=True`). Measures: ISE, the weighted sum (normalised by the default LQR in
the same scenario and plant, so the default scores 1), overshoot, settling time, effort,
peak interaction force, peak motor speed, and the safety envelope (`safety_report` with
the bandwidth and stability of the loop's linearisation).
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import PRNGKeyArray

from .._control.closed_loop import closed_loop, simulate_closed_loop
from .._control.controller import TRACKED_OUTPUT, SampledStateFeedback, StateFeedback, sea_lqr
from .._control.measures import cost_measures, weighted_sum
from .._control.scenario import (
    ForearmLoad,
    Scenario,
    SensorNoise,
    StepLoad,
    StepReference,
    StrokeReference,
)
from .._design.safety import SafetyLimits, safety_report
from .._params import SEAParams
from .pso import pso
from .safe import SafetyWarning, refine_on_drive, safe_default, tune_on_drive, violation_names
from .stepper_task import SUBSTEPS, lqi_loop
from .task import bryson_log_weights, pso_lqr_task

__all__ = ["default_scenarios", "Table7", "table7", "plot_fig11", "PAPER_TABLE7"]

# The paper's Table 7 (its units are not stated).
PAPER_TABLE7 = {"LQR": {"ISE": 1539.6, "weighted sum": 352.79},
                "LQR-PSO": {"ISE": 1695.3, "weighted sum": 355.07}}


def default_scenarios(*, key: PRNGKeyArray | None = None) -> dict[str, Scenario]:
    """The disturbance scenarios of the control issue, each with a 20 mm set point.

    - `"forearm"`: the benchmark: forearm load while the elbow sweeps 30 -> 150 deg in 1 s
      (the forearm mass of the simulated `SEAParams`).
    - `"step load"`: a 10 N step load on the output at 0.5 s.
    - `"sensor noise"`: the forearm scenario with white noise on the measured state
      (0.05 mm on positions, 5 mm/s on velocities).
    - `"elbow stroke"`: a 20 mm minimum-jerk stroke over 0.5 s (an elbow movement) under
      the forearm load of a minimum-jerk flexion.
    """
    key = jr.PRNGKey(0) if key is None else key
    ref = StepReference(amplitude=0.02)
    forearm = ForearmLoad()
    return {
        "forearm": Scenario(reference=ref, disturbances=(forearm,)),
        "step load": Scenario(reference=ref, disturbances=(StepLoad(magnitude=10.0, t_step=0.5),)),
        "sensor noise": Scenario(
            reference=ref, disturbances=(forearm,),
            noise=SensorNoise(std=jnp.array([5e-5, 5e-3, 5e-5, 5e-3]), key=key),
        ),
        "elbow stroke": Scenario(
            reference=StrokeReference(end=0.02, duration=0.5),
            disturbances=(ForearmLoad(profile="min_jerk"),),
        ),
    }  # fmt: skip


class Table7(eqx.Module):
    """Result of `table7`: the controllers, how they were tuned, and every measure.

    `rows`: a list of dicts, one per (plant, scenario, controller), with the measures;
    `tuning`: per controller the task fitness it reached and its fitness evaluations;
    `weights`: per controller `(Q diagonal, R)`; `traces`: per plant, the forearm-scenario
    responses (for Fig. 11).
    """

    rows: list
    tuning: dict
    weights: dict
    traces: dict


@eqx.filter_jit
def _evaluate(params, gains, scenario, ts, plant, loops):
    """Closed loops, measures and safety margins of a stack of gains, vmapped, one compile.

    On the linear plant the gains run as continuous state feedback (the exact path); on
    the stepper as the drive runs them, sampled every `ts` step with the force held
    (`SampledStateFeedback`, fixed Runge-Kutta sub-steps, the stall-force limit)."""
    limits = SafetyLimits().resolve(params)

    def one(K, loop):
        c_int = jnp.asarray(TRACKED_OUTPUT, K.dtype)
        if plant == "linear":
            ctrl = StateFeedback(K=K, k_r=jnp.zeros(1, K.dtype), C_int=c_int)
            cl = closed_loop(params, ctrl, scenario, ts, model="linear")
        else:
            ctrl = SampledStateFeedback(K=K, k_r=jnp.zeros(1, K.dtype), C_int=c_int,
                                        dt=ts[1] - ts[0])  # fmt: skip
            cl = simulate_closed_loop(params, ctrl, scenario, ts, model="stepper",
                                      method="rk4", force_limit="stall", substeps=SUBSTEPS)
        rep = safety_report(cl, params, limits=limits, u_command=cl.u_command, closed_loop=loop)
        return cl, cost_measures(cl), rep.margins

    return jax.vmap(one)(gains, loops)


def _controller_weights(task, p):
    Q, R = task.weights(jnp.asarray(p))
    return Q, R


LINEAR_TUNED = ("LQR (Bryson)", "LQR (identity)", "PSO-LQR (paper)", "PSO-LQR (log-diag)",
                "PSO + gradient")
DRIVE_TUNED = ("LQR (Bryson, safe on the drive)", "PSO-LQR on the drive (safe)",
               "PSO + gradient on the drive (safe)")


def table7(
    params: SEAParams | None = None,
    *,
    key: PRNGKeyArray,
    n_particles: int = 10,
    n_iters: int = 1000,
    refine_steps: int = 200,
    plants: tuple[str, ...] = ("linear", "stepper"),
    scenarios: dict[str, Scenario] | None = None,
    stepper_scenarios: tuple[str, ...] | None = None,
    horizon: float = 1.0,
    dt: float = 1e-3,
    drive: bool = True,
    drive_particles: int = 20,
    drive_iters: int = 60,
    drive_refine_steps: int = 20,
) -> Table7:
    """Tune the controllers and evaluate them (see the module docstring).

    `stepper_scenarios` limits the stepper evaluations to some scenarios (default: all);
    the stepper runs on the controller's 1 ms grid (`dt`). With `drive=True` three more
    controllers are tuned on the stepper plant under the safety envelope in every scenario
    of `scenarios` (`tune_on_drive`, `drive_particles` x `drive_iters`, then
    `drive_refine_steps` gradient steps; and Bryson's rule scaled until safe).
    """
    from .refine import refine_lqr

    params = SEAParams() if params is None else params
    scenarios = default_scenarios() if scenarios is None else scenarios
    k1, k2, k3 = jr.split(key, 3)
    paper = pso_lqr_task(params, horizon=horizon, dt=dt)
    logd = paper.with_parametrisation("log_diag")

    res_paper = pso(paper.fitness_batch, *paper.bounds, key=k1, n_particles=n_particles,
                    n_iters=n_iters, vectorized=True)
    res_log = pso(logd.fitness_batch, *logd.bounds, key=k2, n_particles=n_particles,
                  n_iters=n_iters, vectorized=True)
    p_bryson = bryson_log_weights(logd)
    p_ref, ref = refine_lqr(logd, res_log.best_position, max_steps=refine_steps)
    designs = {
        "LQR (Bryson)": (logd, p_bryson, 0),
        "LQR (identity)": (paper, jnp.array([1.0, 1.0]), 0),
        "PSO-LQR (paper)": (paper, res_paper.best_position, int(res_paper.n_evaluations)),
        "PSO-LQR (log-diag)": (logd, res_log.best_position, int(res_log.n_evaluations)),
        "PSO + gradient": (logd, p_ref,
                           int(res_log.n_evaluations) + int(ref.n_evaluations)),
    }
    tuning, weights = {}, {}
    for name, (task, p, n_eval) in designs.items():
        tuning[name] = {"fitness": float(task.fitness(jnp.asarray(p))), "evaluations": n_eval,
                        "particle": np.asarray(p).tolist(), "tuned on": "linear model"}
        Q, R = _controller_weights(task, p)
        weights[name] = (np.diag(np.asarray(Q)).tolist(), float(np.asarray(R)[0, 0]))
    tuning["PSO + gradient"]["refine_evaluations"] = int(ref.n_evaluations)
    hist = np.asarray(ref.history)
    tuning["PSO + gradient"]["refine_history"] = hist[np.isfinite(hist)].tolist()
    # Bryson's rule refined by gradients alone (no swarm): the evaluation count to compare
    p_bg, ref_b = refine_lqr(logd, p_bryson, max_steps=refine_steps)
    tuning["Bryson + gradient"] = {"fitness": float(logd.fitness(p_bg)),
                                   "evaluations": int(ref_b.n_evaluations),
                                   "particle": np.asarray(p_bg).tolist(),
                                   "tuned on": "linear model"}
    # each plant's gains: the linear-tuned weights designed on that plant's model (the
    # torque-mode linearisation for the stepper); the drive-tuned gains as tuned
    gains = {pl: {name: sea_lqr(params, *_controller_weights(t, p),
                                include_rotor=pl == "stepper", throw=False).K
                  for name, (t, p, _) in designs.items()} for pl in plants}  # fmt: skip
    if drive:
        drive_task = pso_lqr_task(
            params, plant="stepper", parametrisation="log_diag", horizon=horizon, dt=dt,
            constraint_scenarios=tuple(v for k, v in scenarios.items() if k != "forearm"),
        )  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SafetyWarning)  # flagged in the rows instead
            tuned = {
                DRIVE_TUNED[0]: safe_default(drive_task, warn=False),
                DRIVE_TUNED[1]: tune_on_drive(drive_task, key=k3, n_particles=drive_particles,
                                              n_iters=drive_iters, warn=False),
            }
            tuned[DRIVE_TUNED[2]] = refine_on_drive(drive_task, tuned[DRIVE_TUNED[1]],
                                                    steps=drive_refine_steps, warn=False)
        for name, res in tuned.items():
            tuning[name] = {"fitness": res.cost, "evaluations": res.evaluations,
                            "particle": np.asarray(res.position).tolist(),
                            "tuned on": "stepper drive (sampled, envelope in every scenario)",
                            "safe": res.safe, "violations": list(res.violations),
                            "stage": res.stage,
                            "linear-model fitness": float(logd.fitness(res.position))}
            weights[name] = (np.diag(np.asarray(res.Q)).tolist(), float(np.asarray(res.R)[0, 0]))
            for pl in plants:
                gains[pl][name] = res.K

    rows, traces = [], {}
    for plant in plants:
        ts = jnp.arange(0.0, horizon + 0.5 * dt, dt)
        include_rotor = plant == "stepper"
        names = list(scenarios) if plant == "linear" or stepper_scenarios is None else [
            s for s in scenarios if s in stepper_scenarios]
        cnames = list(gains[plant])
        stacked = jnp.stack([gains[plant][c] for c in cnames])
        loops = jax.vmap(lambda K, ir=include_rotor: lqi_loop(params, K, include_rotor=ir))(stacked)
        for sname in names:
            cls, ms, margins = _evaluate(params, stacked, scenarios[sname], ts, plant, loops)
            results = {c: jax.tree_util.tree_map(lambda x, i=i: x[i], (cls, ms, margins))
                       for i, c in enumerate(cnames)}  # fmt: skip
            horizon_s = float(ts[-1])
            # a response that never settles within the horizon counts as settling at the
            # horizon in the weighted sum (reported as NaN = "not settled" in the table)
            censor = {c: eqx.tree_at(lambda mm: mm.settling_time, m, jnp.where(
                jnp.isfinite(m.settling_time), m.settling_time, horizon_s))
                for c, (_, m, _) in results.items()}
            base = censor["LQR (Bryson)"]
            for cname, (cl, m, mg) in results.items():
                viol = violation_names(mg)
                rows.append({
                    "plant": plant, "scenario": sname, "controller": cname,
                    "tuned on": "drive" if cname in DRIVE_TUNED else "linear model",
                    "ISE": float(m.ise), "weighted sum": float(weighted_sum(censor[cname], base)),
                    "overshoot %": float(m.overshoot), "settling s": float(m.settling_time),
                    "effort N^2 s": float(m.effort), "peak force N": float(m.peak_force),
                    "peak deflection mm": float(m.peak_deflection) * 1e3,
                    "peak speed rpm": float(jnp.max(jnp.abs(cl.x[:, 1])) / params.screw_ratio
                                            * 60 / (2 * np.pi)),
                    "safe": not viol, "violations": viol,
                })  # fmt: skip
            if sname == "forearm":
                traces[plant] = {c: {"t": np.asarray(cl.ts), "x": np.asarray(cl.x),
                                     "r": np.asarray(cl.r), "u": np.asarray(cl.u)}
                                 for c, (cl, _, _) in results.items()}
    return Table7(rows=rows, tuning=tuning, weights=weights, traces=traces)


def plot_fig11(traces: dict, plant: str = "linear"):
    """Fig. 11: the four states under each controller in the forearm scenario (a Figure)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    labels = [("x1 carriage position (mm)", 0, 1e3), ("x2 end-effector position (mm)", 2, 1e3),
              ("v1 carriage velocity (m/s)", 1, 1.0), ("v2 end-effector velocity (m/s)", 3, 1.0)]
    for ax, (lab, i, sc) in zip(axes.T.ravel(), labels):
        for cname, tr in traces[plant].items():
            ax.plot(tr["t"], tr["x"][:, i] * sc, label=cname, lw=1.2)
        if i == 2:
            first = next(iter(traces[plant].values()))
            ax.plot(first["t"], first["r"] * 1e3, "k--", lw=0.8, label="reference")
        ax.set_ylabel(lab, fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Fig. 11 reproduced ({plant} plant, forearm-load scenario)")
    fig.tight_layout()
    return fig



