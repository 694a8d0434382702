"""`seajax tune --model FILE`: the LQR designed and tuned on an identified model."""

from __future__ import annotations

import json
import sys
import time

from .._io import atomic_write_text
from .common import UsageError
from .tune import _bryson_on_drive


def tune_model(args, cfg, params, ps, t_start) -> int:
    """Tune on the model of `args.model`; with `--plant stepper`, verify on the drive."""
    import jax.random as jr
    import numpy as np

    from .._design.deploy import export_json
    from .._tune.identified import identified_task, tune_on_model, verify_on_drive
    from .._tune.options import PSOOptions
    from .._tune.task import pso_lqr_task
    from ..ident._saved import ModelFileError, load_models

    try:
        saved = load_models(args.model)
    except ModelFileError as e:
        raise UsageError(str(e)) from None
    family = args.family or saved.chosen
    if family not in saved.models:
        raise UsageError(f"--family {family!r}: {args.model} holds {list(saved.models)}")
    model = saved.models[family]
    if not hasattr(model, "to_ss"):
        linear = [f for f, m in saved.models.items() if hasattr(m, "to_ss")]
        raise UsageError(
            f"{args.model}: the {family!r} model is not linear and cannot carry an LQR design; "
            f"choose a linear family with --family (the file's linear ones: {linear})"
        )
    control = args.control or ("F_m" if "F_m" in saved.input_names else 0)
    seed = cfg["run"]["seed"] if args.seed is None else args.seed
    if seed < 0:
        raise UsageError(f"--seed must be >= 0; got {seed}")
    c = cfg["control"]
    drive = None
    if args.plant == "stepper":
        drive = pso_lqr_task(params, plant="stepper", reference=c["reference"],
                             horizon=c["horizon"], dt=c["dt"], effort_weight=c["effort_weight"],
                             r_scale=c["r_scale"], parametrisation="log_diag")  # fmt: skip
    force_limit = float(drive.force_limit) if drive is not None else float("inf")
    try:
        task = identified_task(
            model, control=control, track=args.track, input_names=saved.input_names,
            output_names=saved.output_names, reference=c["reference"], horizon=c["horizon"],
            effort_weight=c["effort_weight"], r_scale=c["r_scale"], force_limit=force_limit,
            parametrisation=args.parametrisation or "log_diag", params=params,
        )  # fmt: skip
    except ValueError as e:
        raise UsageError(f"{args.model}: {e}") from None
    opts = PSOOptions(n_particles=ps["n_particles"], n_iters=ps["n_iters"], w=ps["w"],
                      c1=ps["c1"], c2=ps["c2"], vectorized=True)  # fmt: skip
    res = tune_on_model(task, key=jr.PRNGKey(seed), options=opts)
    ok = bool(np.isfinite(res.cost))
    out = {
        "model_file": str(args.model), "family": family,
        "verified_on": "stepper" if drive is not None else None,
        "parametrisation": task.parametrisation,
        "control": control if isinstance(control, str) or not saved.input_names
        else saved.input_names[control],
        "track": (saved.output_names or [None] * (task.track + 1))[task.track],
        "n_x": task.n_x, "dt": float(task.dt),
        "best_position": np.asarray(res.position).tolist(),
        "K": np.asarray(res.K).tolist(), "Q": np.asarray(res.Q).tolist(),
        "R": np.asarray(res.R).tolist(), "ok": ok,
        "model_cost": res.cost if ok else None,
        "force_limit_N": force_limit if np.isfinite(force_limit) else None,
        "evaluations": res.evaluations, "run_s": round(res.run_s, 3), "seed": seed,
    }  # fmt: skip
    if not ok:
        print(f"seajax: error: tuning on the model failed: no particle of {res.evaluations} "
              "evaluations gave a stabilising design with a finite cost", file=sys.stderr)
        _write(args, out)
        return 1
    if drive is not None:
        try:
            chk = verify_on_drive(task, res.K, drive)
        except ValueError as e:
            raise UsageError(f"{args.model}: {e}") from None
        bryson = _bryson_on_drive(drive)
        rep = chk.report
        out.update({
            "stepper_cost": chk.cost if np.isfinite(chk.cost) else None,
            "stepper_ise": chk.ise if np.isfinite(chk.ise) else None,
            "safe": chk.safe, "violations": list(chk.violations),
            "bryson_stepper_ise": bryson["ise"],
            "peak_interaction_force_N": float(rep.peak_interaction_force),
            "max_motor_speed_rpm": float(rep.peak_speed) * 60 / (2 * np.pi),
            "peak_force_command_N": float(rep.peak_command),
            "bandwidth_Hz": float(rep.bandwidth), "stable_on_linearisation": bool(rep.stable),
        })  # fmt: skip
    if args.export:
        export_json(res.controller, args.export, sensor_names=saved.output_names,
                    metadata={"model_file": str(args.model), "family": family,
                              "best_position": out["best_position"]})  # fmt: skip
    out["total_s_from_start"] = round(time.perf_counter() - t_start, 3)
    _write(args, out)
    w = ", ".join(f"{v:.6g}" for v in out["best_position"])
    print(f"best weights: [{w}]  ({task.parametrisation} parametrisation, on the identified "
          f"{family!r} model, n_x = {task.n_x}, tracking {out['track']!r})")
    print(f"cost on the model: {res.cost:.6e} m^2 s   ({res.evaluations} evaluations in "
          f"{res.run_s:.2f} s)")
    if drive is not None:
        print(f"on the stepper drive: ISE {out['stepper_ise']:.6e} m^2 s   (LQR Bryson on "
              f"the true model: {out['bryson_stepper_ise']:.6e})")
        print(f"peak interaction force {out['peak_interaction_force_N']:.1f} N, motor speed "
              f"{out['max_motor_speed_rpm']:.0f} rpm, force command "
              f"{out['peak_force_command_N']:.1f} N (limit {force_limit:.1f} N)")
        if not chk.safe:
            print("seajax: WARNING: on the drive the controller is OUTSIDE the safety envelope "
                  f"(violated: {', '.join(chk.violations)}); do not use it on a patient",
                  file=sys.stderr)
        else:
            print("safety envelope: inside in the task scenario")
    for path in (args.json, args.export):
        if path:
            print(f"wrote {path}")
    return 0


def _write(args, out):
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=2, allow_nan=False))
