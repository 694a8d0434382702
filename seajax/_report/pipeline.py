"""`reproduce`: the whole paper end to end, as a library function of its configuration.

The CLI (`seajax reproduce`) is a thin wrapper. Each stage reads the configuration and the
results of earlier stages, adds numbers to `results` (all of them go to `results.json`),
figures (to `figures/*.png`) and a Markdown section of the report.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._io import check_output_dir, write_output_dir
from .._xla import release_compiled_code
from .config import default_config, merge_config, to_toml
from .deviations import DEVIATIONS

__all__ = ["Context", "reproduce", "STAGES", "params_from_config", "write_outputs"]


@dataclasses.dataclass
class Context:
    """What the stages share: configuration, results, figures and report sections."""

    config: dict
    quick: bool
    results: dict = dataclasses.field(default_factory=dict)
    figures: dict = dataclasses.field(default_factory=dict)  # name -> matplotlib Figure
    sections: list = dataclasses.field(default_factory=list)  # (title, markdown)
    timings: dict = dataclasses.field(default_factory=dict)


def params_from_config(config: dict):
    """`SEAParams` from the `[plant]` section."""
    from .._params import SEAParams
    from .config import ConfigError

    plant = dict(config["plant"])
    plant["n_r"] = int(plant["n_r"])
    try:
        return SEAParams(**plant)
    except ValueError as e:
        raise ConfigError(f"config section [plant]: {e}") from None


def _fmt(x, digits=4) -> str:
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if x == 0 or not math.isfinite(x):
        return str(x)
    return f"{x:.{digits}g}"


def md_table(header, rows) -> str:
    """A Markdown table from a header and rows of cells."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(c if isinstance(c, str) else _fmt(c) for c in r) + " |")
    return "\n".join(out)


def _matrix_md(name, M) -> str:
    M = np.asarray(M)
    rows = ["    " + "  ".join(f"{v: .4g}" for v in row) for row in M]
    return f"`{name}` =\n\n" + "\n".join(rows)


# --- stages -------------------------------------------------------------------------------


def stage_plant(ctx: Context) -> None:
    """The linear model (Eqs. 12-20, paper_notes.md items 1-2) and the parameters in force."""
    from .._plant.linear import linear_model
    from .._plant.stepper import stall_force

    p = params_from_config(ctx.config)
    A, B = linear_model(p)
    ev = np.linalg.eigvals(np.asarray(A))
    ctx.results["plant"] = {
        "A": np.asarray(A).tolist(),
        "B": np.asarray(B).tolist(),
        "eigenvalues_real": ev.real.tolist(),
        "eigenvalues_imag": ev.imag.tolist(),
        "natural_frequency_hz": float(np.max(np.abs(ev.imag)) / (2 * np.pi)),
        "stall_force_N": float(stall_force(p)),
    }
    text = (
        "State `[x1, v1, x2, v2]` (carriage and output plate), inputs `[F_m, F_load]`. "
        "Eq. 12's passive damping sign is used (paper_notes.md item 1) and `B` keeps the load "
        "column "
        "(paper_notes.md item 2).\n\n"
        + _matrix_md("A", A) + "\n\n" + _matrix_md("B", B)
        + f"\n\nSpring-mode natural frequency: "
        f"{ctx.results['plant']['natural_frequency_hz']:.1f} Hz; the drive's stall force "
        f"(rated current through the screw): {ctx.results['plant']['stall_force_N']:.1f} N."
    )
    ctx.sections.append(("Plant: the linear model (Eqs. 12-20)", text))


def stage_trials(ctx: Context) -> None:
    """Table 2 / Fig. 6: stroke over time for the four (stiffness, speed) trials."""
    import matplotlib.pyplot as plt

    from .._plant.trials import motion_trials

    p = params_from_config(ctx.config)
    cfg = ctx.config["trials"]
    n = 101 if ctx.quick else int(cfg["n_samples"])
    r = motion_trials(p, duration=cfg["duration"], n_samples=n, duty=cfg["duty"], ramp=cfg["ramp"])
    ts = np.asarray(r.ts)
    stroke = np.asarray(r.stroke)
    defl = np.asarray(r.deflection)
    rows = []
    for i in range(stroke.shape[0]):
        rows.append([f"Trial {i + 1}", float(r.stiffness[i]) / 1e3, float(r.speed_rpm[i]),
                     stroke[i, -1] * 1e3, np.abs(defl[i]).max() * 1e3])
    ctx.results["trials"] = {
        "stiffness_N_per_mm": [float(k) / 1e3 for k in r.stiffness],
        "speed_rpm": [float(s) for s in r.speed_rpm],
        "final_stroke_mm": (stroke[:, -1] * 1e3).tolist(),
        "peak_deflection_mm": (np.abs(defl).max(axis=1) * 1e3).tolist(),
    }
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i in range(stroke.shape[0]):
        ax.plot(ts, stroke[i] * 1e3, label=f"Trial {i + 1}: {rows[i][1]:.0f} N/mm, "
                f"{rows[i][2]:.0f} rpm")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("stroke x2 (mm)")
    ax.set_title("Fig. 6 reproduced: actuator stroke (stepper model)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    ctx.figures["fig6_stroke"] = fig
    text = (
        "Stepper model, open-loop microstepping at the rated current with a 50 ms speed ramp, "
        "against the forearm load of a minimum-jerk elbow flexion 30-150 deg "
        f"over {cfg['duration']} s (one `jax.vmap` call over the four trials). The paper's "
        "Fig. 6 gives no numbers to compare with; the stroke follows `lead * speed * t` "
        "while the drive keeps step, and the stiffer springs deflect less.\n\n"
        + md_table(["trial", "k (N/mm)", "speed (rpm)", "stroke at end (mm)",
                    "peak spring deflection (mm)"], rows)
        + "\n\n![Fig. 6](figures/fig6_stroke.png)"
    )
    ctx.sections.append(("Motion trials (Table 2, Fig. 6)", text))


def stage_ident(ctx: Context) -> None:
    """Table 6, Figs. 7, 8 and 10: subspace, ARMAX and network models of the SEA."""
    import jax.random as jr

    from ..ident._paper import paper_figures, paper_table6

    p = params_from_config(ctx.config)
    c = ctx.config["ident"]
    n = 1500 if ctx.quick else int(c["n_samples"])
    epochs = 100 if ctx.quick else int(c["nn_epochs"])
    res = paper_table6(
        key=jr.PRNGKey(ctx.config["run"]["seed"]), params=p, n_samples=n, dt=c["dt"],
        ss_order=int(c["order"]), armax_orders=(int(c["na"]), int(c["nb"]), int(c["nc"]),
                                                 int(c["nk"])),
        nn_epochs=epochs,
    )  # fmt: skip
    ctx.results["identification"] = {"rows": res.rows(), "settings": dict(res.settings)}
    for name, fig in paper_figures(res).items():
        ctx.figures[name] = fig
    text = (
        "Simulated identification experiment on the stepper model (paper_notes.md item 10: "
        "inputs the "
        "commanded motor speed and the PWM duty of the microstepping drive, outputs the "
        "carriage and output-plate velocities, measurement noise, stated sample time), split "
        "70/15/15 in time order. Paper column: Table 6 (RMSE, NRMSE, Pearson, Spearman) and "
        "the state-space fits of Sec. 3.1. The paper's experiment is not specified, so the "
        "numbers are comparable in kind, not digit for digit.\n\n"
        + res.to_markdown()
        + "\n\n![Fig. 7](figures/fig7.png)\n\n![Fig. 8](figures/fig8.png)\n\n"
        "![Fig. 10](figures/fig10.png)"
    )
    ctx.sections.append(("Identification: Table 6, Figs. 7, 8 and 10", text))


def stage_controllability(ctx: Context) -> None:
    """Eq. 26: rank of [B AB A^2B A^3B] for the SEA."""
    from .._control.structure import sea_controllability

    p = params_from_config(ctx.config)
    rows = []
    out = {}
    for inputs in ("F_m", "both"):
        rep = sea_controllability(p, inputs=inputs)
        out[inputs] = {"rank": int(rep.rank), "condition": float(rep.condition),
                       "scaled_rank": int(rep.scaled_rank),
                       "singular_values": np.asarray(rep.singular_values).tolist()}
        rows.append([inputs, int(rep.rank), float(rep.condition), int(rep.scaled_rank),
                     "yes" if bool(rep.controllable) else "no"])
    ctx.results["controllability"] = out
    text = (
        "Paper: full rank, all four states controllable. seajax agrees, with the motor force "
        "alone (the physical controller, paper_notes.md item 3) and with both columns of "
        "Eq. 18. The "
        "condition number of the raw matrix shows how far from marginal the rank is; the "
        "scaled rank uses states in cm and cm/s and a unit time scale.\n\n"
        + md_table(["inputs", "rank", "condition number", "scaled rank", "controllable"], rows)
    )
    ctx.sections.append(("Controllability (Eq. 26)", text))


def stage_table7(ctx: Context) -> None:
    """Table 7 and Fig. 11: default LQR against PSO-tuned LQRs under the disturbances."""
    import jax.random as jr

    from .._tune.table7 import PAPER_TABLE7, default_scenarios, plot_fig11, table7

    p = params_from_config(ctx.config)
    ps = ctx.config["pso"]
    n_iters = 100 if ctx.quick else int(ps["n_iters"])
    steps = 30 if ctx.quick else int(ctx.config["refine"]["steps"])
    scen = default_scenarios()
    if ctx.quick:
        scen = {k: scen[k] for k in ("forearm", "step load")}
    dv = ctx.config["drive"]
    res = table7(p, key=jr.PRNGKey(ctx.config["run"]["seed"]), n_particles=int(ps["n_particles"]),
                 n_iters=n_iters, refine_steps=steps, scenarios=scen,
                 drive_particles=8 if ctx.quick else int(dv["n_particles"]),
                 drive_iters=10 if ctx.quick else int(dv["n_iters"]),
                 drive_refine_steps=3 if ctx.quick else int(dv["refine_steps"]))
    ctx.results["table7"] = {"rows": res.rows, "tuning": res.tuning, "weights": res.weights,
                             "paper": PAPER_TABLE7}
    for plant in res.traces:
        ctx.figures[f"fig11_{plant}"] = plot_fig11(res.traces, plant)
    tun = [[name, v["tuned on"], v["fitness"], v.get("linear-model fitness", v["fitness"])
            if "safe" in v else v["fitness"], v["evaluations"],
            ("yes" if v["safe"] else "**NO**: " + ", ".join(v["violations"])) if "safe" in v
            else "-"] for name, v in res.tuning.items()]
    rows = []
    for r in res.rows:
        st = r["settling s"]
        rows.append([r["plant"], r["scenario"], r["controller"], r["ISE"], r["weighted sum"],
                     r["overshoot %"], "not settled" if not math.isfinite(st) else st,
                     r["effort N^2 s"], r["peak force N"], r["peak speed rpm"],
                     "yes" if r["safe"] else "**NO**: " + ", ".join(r["violations"])])
    best = {k: v["fitness"] for k, v in res.tuning.items()}
    checks = [
        ("PSO-LQR (paper) vs LQR (identity), same parametrisation",
         best["PSO-LQR (paper)"] <= best["LQR (identity)"]),
        ("PSO-LQR (log-diag) vs LQR (Bryson), same parametrisation",
         best["PSO-LQR (log-diag)"] <= best["LQR (Bryson)"]),
        ("PSO + gradient vs PSO-LQR (log-diag)",
         best["PSO + gradient"] <= best["PSO-LQR (log-diag)"]),
    ]
    drive_rows = [r for r in res.rows if r["plant"] == "stepper" and r["tuned on"] == "drive"]
    if drive_rows:
        default = "LQR (Bryson, safe on the drive)"
        ise = {(r["controller"], r["scenario"]): r["ISE"] for r in drive_rows}
        tuned = sorted({r["controller"] for r in drive_rows} - {default})
        checks += [
            (f"{c}: inside the envelope in every scenario on the stepper plant",
             all(r["safe"] for r in drive_rows if r["controller"] == c)) for c in tuned
        ] + [
            (f"{c}: lower stepper-plant ISE than {default} (forearm scenario)",
             ise[(c, "forearm")] < ise[(default, "forearm")]) for c in tuned
        ] + [(f"{default}: inside the envelope in every scenario",
              all(r["safe"] for r in drive_rows if r["controller"] == default))]
    text = (
        "Paper (Table 7, units not stated): LQR ISE 1539.6, weighted sum 352.79; LQR-PSO ISE "
        "1695.3, weighted sum 355.07 - the tuned controller is *worse* on both, yet called "
        "better (paper_notes.md item 15). seajax cannot reproduce those numbers (the paper "
        "states no cost, units or scenario); it reproduces the comparison on the benchmark "
        "task of `docs/pso_lqr_task.md` (20 mm set point, forearm load, LQI, paper_notes.md "
        "items 14 and 16).\n\n"
        "Two families of controllers: tuned on the paper's linear model (the paper's "
        "pipeline), and tuned on the stepper drive itself (`pso_lqr_task(plant=\"stepper\")`:"
        " the gain run as the drive runs it, sampled at 1 kHz, the current loop, back-emf, "
        "voltage and force limits in the loop) under the safety envelope in every scenario "
        "below (Deb's feasibility rules in the swarm, a log barrier in the gradient steps)."
        " The gap between the two families is the finding: gains tuned on the model leave "
        "the envelope on the drive.\n\n"
        "**Tuning** (task cost: sampled ISE + 1e-9 effort, m^2 s, on the plant each was "
        "tuned on; the linear-model cost of the drive-tuned gains beside it; fitness "
        "evaluations; the drive-tuned ones' envelope verdict over every scenario):\n\n"
        + md_table(["controller", "tuned on", "task cost", "linear-model cost", "evaluations",
                    "safe on the drive"], tun)
        + "\n\n**Checks:**\n\n"
        + md_table(["check", "holds"], [[c, "yes" if ok else "**NO**"] for c, ok in checks])
        + "\n\n**Evaluation** under each disturbance scenario. Weighted sum: 0.4 ISE + 0.2 "
        "overshoot + 0.2 settling time + 0.2 effort, each normalised by LQR (Bryson) in the "
        "same plant and scenario (which scores 1; a response that never settles counts as "
        "settling at the horizon). On the stepper plant every gain runs sampled at 1 kHz "
        "with its force held, the motor force limited at the drive's stall force; the "
        "linear-tuned weights design their gain on the torque-mode linearisation. Every "
        "response is checked against the safety envelope (`seajax.safety_report`: "
        "interaction force, spring deflection, stroke, motor speed, force and voltage "
        "saturation, bandwidth and stability of the loop's linearisation); violations are "
        "named.\n\n"
        + md_table(["plant", "scenario", "controller", "ISE (m^2 s)", "weighted sum",
                    "overshoot %", "settling (s)", "effort (N^2 s)", "peak force (N)",
                    "peak motor speed (rpm)", "safety envelope"], rows)
        + "".join(f"\n\n![Fig. 11 {pl}](figures/fig11_{pl}.png)" for pl in res.traces)
    )
    ctx.results["table7"]["checks"] = {c: bool(ok) for c, ok in checks}
    ctx.sections.append(("LQR vs PSO-LQR (Table 7, Fig. 11)", text))


def stage_robust(ctx: Context) -> None:
    """Robust tuning over patients against nominal tuning, on the drive, held-out patients."""
    import jax.random as jr

    from .._tune.robust import holdout_summary, tune_robust

    p = params_from_config(ctx.config)
    rb = ctx.config["robust"]
    quick = ctx.quick
    out = {}
    rows = []
    # the nominal controller: the one tuned safe on the drive for the paper's patient by
    # the Table 7 stage (its envelope held in every scenario), when that stage ran
    drive = ctx.results.get("table7", {}).get("tuning", {}).get("PSO-LQR on the drive (safe)")
    nominal = None if drive is None else np.asarray(drive["particle"])
    population = {"body_mass": (rb["body_mass_min"], rb["body_mass_max"]),
                  "mass_fraction": rb["forearm_fraction"]}
    for mode in ("worst",):
        res = tune_robust(
            p, key=jr.PRNGKey(ctx.config["run"]["seed"] + 1), mode=mode,
            alpha=float(rb["cvar_alpha"]), n_train=3 if quick else int(rb["n_patients"]),
            n_holdout=3 if quick else int(rb["n_holdout"]),
            n_particles=6 if quick else int(rb["n_particles"]),
            n_iters=4 if quick else int(rb["n_iters"]), nominal=nominal,
            population=population,
        )  # fmt: skip
        nominal = res.nominal_position  # one nominal run serves every objective
        h = holdout_summary(res)
        out[mode] = {"holdout_nominal": np.asarray(res.holdout_nominal).tolist(),
                     "holdout_robust": np.asarray(res.holdout_robust).tolist(),
                     "holdout_safe_nominal": np.asarray(res.holdout_safe_nominal).tolist(),
                     "holdout_safe_robust": np.asarray(res.holdout_safe_robust).tolist(),
                     "train_nominal": float(res.train_nominal),
                     "train_robust": float(res.train_robust),
                     "robust_safe_for_every_training_patient": bool(res.robust_feasible),
                     **h}  # fmt: skip
        rows.append([mode, float(res.train_nominal), float(res.train_robust),
                     h["mean_nominal"], h["mean_robust"], h["worst_nominal"], h["worst_robust"],
                     f"{h['safe_nominal']}/{h['n_holdout']}",
                     f"{h['safe_robust']}/{h['n_holdout']}",
                     f"{100 * h['worst_case_improvement']:.1f} %"])
    ctx.results["robust"] = out
    text = (
        f"Patients (`seajax.Patient`, `docs/patients.md`): body mass uniform in "
        f"{rb['body_mass_min']:.0f}-{rb['body_mass_max']:.0f} kg, stature 1.50-1.90 m, "
        "forearm and hand inertia from Winter's segment table reflected onto the output "
        "plate (about 1.5-4 kg), passive stiffness and damping indexed by the Modified "
        "Ashworth grade (0-3), a spastic catch above 5-60 deg/s. They change the dynamics the "
        "gain acts on. Nominal: tuned on the drive, safe, for the paper's patient (the "
        "forearm's weight only; the Table 7 stage's safe drive tuning). Robust: tuned on the "
        "drive for the worst case over a training batch (vmapped; `seajax.tune_robust` also "
        "offers the mean and the CVaR), the envelope a constraint for every training "
        "patient. Scored on "
        "held-out patients (task cost on the drive, m^2 s; how many held-out patients each "
        "keeps inside the envelope in the task scenario).\n\n"
        + md_table(["objective", "train: nominal", "train: robust", "held-out mean: nominal",
                    "held-out mean: robust", "held-out worst: nominal", "held-out worst: robust",
                    "held-out safe: nominal", "held-out safe: robust",
                    "worst-case improvement"], rows)
        + "\n\nA negative improvement means the robust controller costs more: where the "
        "nominal one is cheaper it is outside the envelope (the motor overspeeds under the "
        "heavier limbs), and a controller outside the envelope is not a candidate."
    )
    ctx.sections.append(("Robust tuning over patients (beyond the paper)", text))


STAGES: list[tuple[str, Callable[[Context], None]]] = [
    ("plant", stage_plant),
    ("motion trials", stage_trials),
    ("identification", stage_ident),
    ("controllability", stage_controllability),
    ("LQR vs PSO-LQR", stage_table7),
    ("robust tuning", stage_robust),
]


def _deviations_md() -> str:
    rows = [[str(i), t, d, w] for i, t, d, w in DEVIATIONS]
    return (
        "Each item of the paper's reading notes (docs/paper_notes.md) where the paper contradicts "
        "itself or is silent, and what seajax does.\n\n"
        + md_table(["item (docs/paper_notes.md)", "topic", "seajax's choice", "where"], rows)
    )


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else str(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def report_markdown(ctx: Context) -> str:
    """The report text: a header, every stage's section, the deviations and timings."""
    lines = [
        "# seajax: the reference paper reproduced",
        "",
        "*Modeling and Control of a Novel Design of Series Elastic Actuator for Upper Limb "
        "Rehabilitation*, reproduced end to end by `seajax reproduce`"
        + (" (quick mode: reduced sizes, numbers not for citation)" if ctx.quick else "")
        + ". Every number here is in `results.json`; `config.toml` repeats the run.",
        "",
    ]
    for title, body in ctx.sections:
        lines += [f"## {title}", "", body, ""]
    lines += ["## Deviations from the paper", "", _deviations_md(), ""]
    lines += ["## Run time", "", md_table(["stage", "seconds"],
              [[k, v] for k, v in ctx.timings.items()]), ""]
    return "\n".join(lines)


def write_outputs(ctx: Context, out_dir) -> Path:
    """Write report.md, results.json, config.toml and figures/ atomically into `out_dir`.

    Everything is written into a temporary directory beside `out_dir` and swapped into
    place at the end (`seajax._io.write_output_dir`), so an interrupted run never leaves a
    partial `out_dir`. An existing `out_dir` is replaced only if it is empty or seajax
    wrote it (its `.seajax-output` marker); anything else raises `OutputPathError`.
    """
    import matplotlib.pyplot as plt

    def fill(tmp: Path) -> None:
        (tmp / "figures").mkdir()
        for name, fig in ctx.figures.items():
            fig.savefig(tmp / "figures" / f"{name}.png", dpi=110)
            plt.close(fig)
        (tmp / "report.md").write_text(report_markdown(ctx))
        results = {"results": ctx.results, "timings_s": ctx.timings, "quick": ctx.quick}
        text = json.dumps(_jsonable(results), indent=2, allow_nan=False)
        (tmp / "results.json").write_text(text)
        (tmp / "config.toml").write_text(to_toml(ctx.config))

    return write_output_dir(out_dir, fill, marker={"command": "reproduce"})


def reproduce(
    config: dict | None = None,
    out_dir=None,
    *,
    quick: bool | None = None,
    progress: Callable[[str], None] | None = None,
    stages: list[str] | None = None,
) -> Context:
    """Run the pipeline: plant -> trials -> identification -> control -> tuning -> report.

    **Arguments:** `config` (a dict like `default_config()`; missing keys take the
    defaults, unknown keys raise), `out_dir` (write the outputs there; `None` writes
    nothing), `quick` (reduced sizes, for tests; default from `config["run"]["quick"]`),
    `progress` (called with a line of text per stage), `stages` (names to run; default all).

    **Returns:** the `Context` with `results`, `figures`, `sections` and `timings`.
    """
    cfg = merge_config(default_config(), config or {})
    if quick is not None:
        cfg["run"]["quick"] = bool(quick)
    params_from_config(cfg)  # validate the plant before any work
    if out_dir is not None:
        check_output_dir(out_dir)  # refuse a path it must not replace, before any work
    ctx = Context(config=cfg, quick=cfg["run"]["quick"])
    names = [n for n, _ in STAGES]
    if stages is not None:
        bad = [s for s in stages if s not in names]
        if bad:
            raise ValueError(f"`stages` has unknown stage(s) {bad}; stages are {names}")
    todo = [(n, f) for n, f in STAGES if stages is None or n in stages]
    for i, (name, fn) in enumerate(todo):
        if progress:
            progress(f"[{i + 1}/{len(todo)}] {name} ...")
        t0 = time.perf_counter()
        fn(ctx)
        ctx.timings[name] = round(time.perf_counter() - t0, 3)
        release_compiled_code()  # a long session of reproduce calls stays under the map cap
        if progress:
            progress(f"[{i + 1}/{len(todo)}] {name} done in {ctx.timings[name]:.1f} s")
    if out_dir is not None:
        write_outputs(ctx, out_dir)
    return ctx
