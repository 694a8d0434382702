"""The `seajax` command line: thin, it parses, calls the library and prints.

    seajax reproduce [--out DIR] [--config FILE] [--quick]
    seajax simulate  [--config FILE] [--model linear|stepper] [--drive torque|microstep] ...
    seajax config --defaults

Exit status: 0 on success, 2 for a bad argument, configuration key, file or column (the
message names it), 1 for any other failure. Outputs are written atomically: nothing
partial is left behind.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from ._io import OutputPathError, atomic_write_text, check_output_dir, check_output_file

MAX_SIMULATE_S = 3600.0
"""Longest `seajax simulate --duration` (s): an hour of a rehabilitation session; longer
runs belong in the library, where the solver's `max_steps` can be set."""


class UsageError(ValueError):
    """Bad command-line input; exit status 2."""


class SimulationError(RuntimeError):
    """A simulation that did not complete; exit status 1."""


def _setup_jax():
    os.environ.setdefault("MPLBACKEND", "Agg")
    import jax

    import seajax  # noqa: F401  (sets the XLA flag before the backend starts)

    jax.config.update("jax_enable_x64", True)  # seajax's entry points run in float64


def _load_cfg(path):
    from ._report.config import default_config, load_config

    return load_config(path) if path else default_config()


def cmd_reproduce(args) -> int:
    from ._report.pipeline import reproduce

    out = check_output_dir(args.out, what="--out")
    cfg = _load_cfg(args.config)
    ctx = reproduce(cfg, out, quick=args.quick or None, progress=lambda s: print(s, flush=True))
    print(f"wrote {out / 'report.md'} ({len(ctx.sections)} sections, "
          f"{len(ctx.figures)} figures) in {sum(ctx.timings.values()):.1f} s")
    return 0


def cmd_config(args) -> int:
    from ._report.config import default_config, to_toml

    if not args.defaults:
        raise UsageError("`seajax config` needs --defaults (print the default configuration)")
    sys.stdout.write(to_toml(default_config()))
    return 0


def cmd_simulate(args) -> int:
    import jax.numpy as jnp
    import numpy as np

    import seajax

    from ._report.pipeline import params_from_config

    if args.out:
        check_output_file(args.out, what="--out")
    p = params_from_config(_load_cfg(args.config))
    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_SIMULATE_S):
        raise UsageError(
            f"--duration must be a finite number of seconds in (0, {MAX_SIMULATE_S:g}]; "
            f"got {args.duration}"
        )
    if args.samples < 2:
        raise UsageError(f"--samples must be >= 2; got {args.samples}")
    for flag, value in (("--force", args.force), ("--load", args.load),
                        ("--speed-rpm", args.speed_rpm), ("--duty", args.duty)):
        if not math.isfinite(value):
            raise UsageError(f"{flag} must be a finite number; got {value}")
    if not 0 <= args.duty <= 1:
        raise UsageError(f"--duty must be in [0, 1]; got {args.duty}")
    ts = jnp.linspace(0.0, args.duration, args.samples)
    if args.model == "linear":
        u = jnp.array([args.force, args.load])
        names = list(("x1", "v1", "x2", "v2"))
        xs = seajax.simulate(p, u, ts)
    elif args.drive == "torque":
        u = jnp.array([args.force, args.load])
        xs = seajax.simulate(p, u, ts, model="stepper", drive="torque")
        names = ["i_a", "i_b", "theta", "omega", "x2", "v2", "phi"]
    else:
        w = args.speed_rpm * 2 * np.pi / 60
        inp = seajax.ConstantInput(jnp.array([w, args.duty, args.load]))
        xs = seajax.simulate(p, inp, ts, model="stepper", drive="microstep")
        names = ["i_a", "i_b", "theta", "omega", "x2", "v2", "phi"]
    xs = np.asarray(xs)
    if not np.all(np.isfinite(xs)):
        raise SimulationError(
            "the simulation did not complete (non-finite states): the solver failed over "
            f"--duration {args.duration:g} s; try a shorter duration or smaller inputs"
        )
    table = np.column_stack([np.asarray(ts), xs])
    header = ",".join(["t"] + names)
    if args.out:
        import io

        buf = io.StringIO()
        np.savetxt(buf, table, delimiter=",", header=header, comments="")
        atomic_write_text(args.out, buf.getvalue())
        print(f"wrote {args.out} ({len(ts)} samples)")
    else:
        print(header)
        for row in table[:: max(1, len(table) // 10)]:
            print(",".join(f"{v:.6g}" for v in row))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seajax",
        description="Differentiable simulation, identification and LQR tuning of a series "
        "elastic actuator (reproduces the reference paper).",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("reproduce", help="run the whole paper and write a report")
    r.add_argument("--out", default="seajax-out", help="output directory (default seajax-out)")
    r.add_argument("--config", default=None, help="TOML configuration over the defaults")
    r.add_argument("--quick", action="store_true", help="reduced sizes (for tests)")
    r.set_defaults(func=cmd_reproduce)
    c = sub.add_parser("config", help="print the configuration")
    c.add_argument("--defaults", action="store_true", help="print the default configuration")
    c.set_defaults(func=cmd_config)
    s = sub.add_parser("simulate", help="simulate the actuator and print or save its states")
    s.add_argument("--config", default=None)
    s.add_argument("--model", choices=["linear", "stepper"], default="linear")
    s.add_argument("--drive", choices=["torque", "microstep"], default="torque")
    s.add_argument("--duration", type=float, default=0.5, help="s")
    s.add_argument("--samples", type=int, default=501)
    s.add_argument("--force", type=float, default=5.0, help="motor force command, N")
    s.add_argument("--load", type=float, default=0.0, help="load on the output, N")
    s.add_argument("--speed-rpm", type=float, default=150.0, help="microstep speed, rpm")
    s.add_argument("--duty", type=float, default=1.0, help="microstep current fraction")
    s.add_argument("--out", default=None, help="CSV file for the states")
    s.set_defaults(func=cmd_simulate)
    _add_more_commands(sub)
    return ap


def _add_more_commands(sub) -> None:
    """The tuning and identification commands."""
    t = sub.add_parser("tune", help="tune the LQR weights with the PSO (the benchmark task)")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--preset", choices=["paper"], default=None,
                   help="paper: the task of docs/pso_lqr_task.md (10 particles, 1000 iterations)")
    g.add_argument("--config", default=None, help="TOML configuration: [plant], [pso], [control]")
    t.add_argument("--parametrisation", choices=["paper", "log_diag"], default=None,
                   help="the weights searched: paper (Q = qI, R = r 1e-6; the default on the "
                        "linear model) or log_diag (log10 of diag Q and R; the default on the "
                        "stepper, where no design of the paper's family is inside the envelope)")
    t.add_argument("--plant", choices=["linear", "stepper"], default="linear",
                   help="tune on the paper's linear model (default) or on the stepper drive "
                        "(sampled controller, the paper's patient, safety envelope measured)")
    t.add_argument("--safe", action="store_true",
                   help="with --plant stepper: keep the tuning inside the safety envelope "
                        "(Deb's feasibility rules in the swarm)")
    t.add_argument("--iters", type=int, default=None,
                   help="PSO iterations (default [pso] n_iters; the paper's 1000)")
    t.add_argument("--seed", type=int, default=None, help="PRNG seed (default [run] seed)")
    t.add_argument("--json", default=None, help="write the result as JSON to this file")
    t.set_defaults(func=cmd_tune)
    i = sub.add_parser("identify", help="identify a model from a CSV, NPZ or MAT record")
    i.add_argument("data", help="the estimation record: .csv (header row), .npz or .mat")
    i.add_argument("--validate", metavar="DATA2", default=None,
                   help="a second record (same columns) on which every score is computed; "
                        "DATA is then split 85/15 for fitting and early stopping")
    i.add_argument("--inputs", "--input", "-u", dest="inputs", action="append", required=True,
                   metavar="COLS", help="input columns, comma-separated (or repeat the flag)")
    i.add_argument("--outputs", "--output", "-y", dest="outputs", action="append",
                   required=True, metavar="COLS",
                   help="output columns, comma-separated (or repeat the flag)")
    i.add_argument("--time", default=None, help="time column (s), checked for uniform sampling")
    i.add_argument("--ts", "--dt", dest="dt", type=float, default=None, metavar="SECONDS",
                   help="sample time (s), without --time")
    i.add_argument("--model", "--models", dest="models", default="all", metavar="FAMILIES",
                   help="comma-separated families among ss, arx, armax, nn, or all (default)")
    i.add_argument("--epochs", type=int, default=3000, help="network training epochs")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--json", default=None, help="write the scores as JSON to this file")
    i.set_defaults(func=cmd_identify)


def cmd_identify(args) -> int:
    import json

    import jax.random as jr

    from .ident import MODEL_FAMILIES, identify

    if args.json:
        check_output_file(args.json, what="--json")
    path = _record_path(args.data, "")
    if args.time is None and args.dt is None:
        raise UsageError("give the sampling: --time COLUMN or --ts SECONDS")
    if args.time is not None and args.dt is not None:
        raise UsageError("give the sampling once: --time COLUMN or --ts SECONDS, not both")
    inputs = _columns(args.inputs, "--inputs")
    outputs = _columns(args.outputs, "--outputs")
    models = _columns([args.models], "--model")
    if "all" in models:
        if len(models) > 1:
            raise UsageError(f"--model: 'all' stands alone; got {args.models!r}")
        models = list(MODEL_FAMILIES)
    unknown = [m for m in models if m not in MODEL_FAMILIES]
    if unknown:
        raise UsageError(f"--model: unknown famil{'y' if len(unknown) == 1 else 'ies'} "
                         f"{', '.join(unknown)}; choose among {', '.join(MODEL_FAMILIES)} "
                         "or all")  # fmt: skip
    second = None
    if args.validate is not None:
        second = _record_path(args.validate, "--validate: ")
        if second.resolve() == path.resolve():
            raise UsageError(f"--validate: {second} is the estimation record itself; give a "
                             "separate record (or leave --validate out to score on a "
                             "held-back block)")  # fmt: skip
    try:
        data = _load_record(path, inputs, outputs, args)
        validation = None if second is None else _load_record(second, inputs, outputs, args)
        res = identify(data, validation, key=jr.PRNGKey(args.seed), models=models,
                       nn_epochs=args.epochs)  # fmt: skip
    except ValueError as e:
        raise UsageError(str(e)) from None
    where = (f"on {second.name}" if second is not None
             else "on the held-back last 15 % of the record")  # fmt: skip
    print(f"scores {where}")
    print(res.table())
    if args.json:
        atomic_write_text(args.json, json.dumps(res.scores(), indent=2, allow_nan=False))
        print(f"wrote {args.json}")
    return 0


def _columns(values, flag) -> list[str]:
    """Comma-separated (and repeated) column or family names, in order, each once."""
    names = [c.strip() for v in values for c in v.split(",")]
    if any(not c for c in names):
        raise UsageError(f"{flag}: an empty name in {','.join(values)!r}")
    twice = sorted({c for c in names if names.count(c) > 1})
    if twice:
        raise UsageError(f"{flag}: {', '.join(twice)} given twice")
    return names


RECORD_TYPES = (".csv", ".npz", ".mat")


def _record_path(name: str, flag: str) -> Path:
    """The path of a record named on the command line (`flag` prefixes the messages)."""
    path = Path(name)
    if not path.is_file():
        raise UsageError(f"{flag}data file not found: {path}")
    if path.suffix.lower() not in RECORD_TYPES:
        raise UsageError(f"{flag}{path}: unknown file type {path.suffix!r}; use .csv, .npz "
                         "or .mat")  # fmt: skip
    return path


def _load_record(path: Path, inputs, outputs, args):
    from .ident import load_csv, load_mat, load_npz

    loader = dict(zip(RECORD_TYPES, (load_csv, load_npz, load_mat)))[path.suffix.lower()]
    return loader(path, inputs=inputs, outputs=outputs, time=args.time, dt=args.dt)


def cmd_tune(args) -> int:
    import json
    import time

    import jax
    import jax.random as jr
    import numpy as np

    from ._report.pipeline import params_from_config
    from ._tune.pso import pso
    from ._tune.task import pso_lqr_task

    if args.json:
        check_output_file(args.json, what="--json")
    if args.safe and args.plant != "stepper":
        raise UsageError("--safe needs --plant stepper (the envelope is measured on the drive)")
    if args.iters is not None and args.iters < 1:
        raise UsageError(f"--iters must be >= 1; got {args.iters}")
    t_start = time.perf_counter()
    cfg = _load_cfg(args.config)
    params = params_from_config(cfg)
    c, ps = cfg["control"], cfg["pso"]
    if args.iters is not None:
        ps = dict(ps, n_iters=args.iters)
    if args.parametrisation is None:
        args.parametrisation = "log_diag" if args.plant == "stepper" else "paper"
    if args.plant == "stepper":
        return _tune_stepper(args, cfg, params, ps, t_start)
    task = pso_lqr_task(params, reference=c["reference"], horizon=c["horizon"], dt=c["dt"],
                        effort_weight=c["effort_weight"], r_scale=c["r_scale"],
                        parametrisation=args.parametrisation)
    lo, hi = task.bounds
    if args.parametrisation == "paper":
        lo, hi = jax.numpy.asarray(ps["lower"]), jax.numpy.asarray(ps["upper"])
    seed = cfg["run"]["seed"] if args.seed is None else args.seed
    if seed < 0:
        raise UsageError(f"--seed must be >= 0; got {seed}")

    def run():
        return pso(task.fitness_batch, lo, hi, key=jr.PRNGKey(seed), n_particles=ps["n_particles"],
                   n_iters=ps["n_iters"], w=ps["w"], c1=ps["c1"], c2=ps["c2"], vectorized=True)

    # compiled once ahead of time, run once: compile time and run time apart
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower().compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jax.block_until_ready(compiled())
    run_s = time.perf_counter() - t0
    best = float(res.best_fitness)
    out = {
        "task": ("docs/pso_lqr_task.md" if args.preset == "paper" or not args.config
                 else args.config),
        "parametrisation": args.parametrisation,
        "best_position": np.asarray(res.best_position).tolist(),
        "best_fitness": best if np.isfinite(best) else None,
        "ok": bool(np.isfinite(best)),
        "n_evaluations": int(res.n_evaluations),
        "compile_s": round(compile_s, 3),
        "run_s": round(run_s, 4),
        "evaluations_per_s": float(res.n_evaluations) / run_s,
        "total_s_from_start": round(time.perf_counter() - t_start, 3),
        "seed": seed,
        "device": jax.devices()[0].platform,
        "dtype": str(res.best_position.dtype),
    }
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=2, allow_nan=False))
    if not out["ok"]:
        print(f"seajax: error: tuning failed: no particle of {out['n_evaluations']} evaluations "
              "gave a stabilising design with a finite cost (best fitness inf); check the "
              "weights' box `pso.lower`/`pso.upper` and `control.r_scale`"
              + (f" (result with \"ok\": false in {args.json})" if args.json else ""),
              file=sys.stderr)
        return 1
    w = ", ".join(f"{v:.6g}" for v in out["best_position"])
    print(f"best weights: [{w}]  ({args.parametrisation} parametrisation)")
    print(f"best fitness: {out['best_fitness']:.6e}")
    print(f"compile: {out['compile_s']:.2f} s   run: {out['run_s']:.3f} s   "
          f"({out['evaluations_per_s']:.0f} fitness evaluations/s, {out['device']}, "
          f"{out['dtype']})")
    if args.json:
        print(f"wrote {args.json}")
    return 0


def _tune_stepper(args, cfg, params, ps, t_start) -> int:
    """`seajax tune --plant stepper [--safe]`: tune on the drive, report the envelope."""
    import json
    import time
    import warnings

    import jax.numpy as jnp
    import jax.random as jr
    import numpy as np

    from ._tune.options import PSOOptions
    from ._tune.safe import SafetyWarning, safe_default, tune_on_drive
    from ._tune.task import pso_lqr_task

    c = cfg["control"]
    task = pso_lqr_task(params, plant="stepper", reference=c["reference"], horizon=c["horizon"],
                        dt=c["dt"], effort_weight=c["effort_weight"], r_scale=c["r_scale"],
                        parametrisation=args.parametrisation, safe=args.safe)
    seed = cfg["run"]["seed"] if args.seed is None else args.seed
    if seed < 0:
        raise UsageError(f"--seed must be >= 0; got {seed}")
    opts = PSOOptions(n_particles=ps["n_particles"], n_iters=ps["n_iters"], w=ps["w"],
                      c1=ps["c1"], c2=ps["c2"], vectorized=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SafetyWarning)
        if args.safe:
            res = tune_on_drive(task, key=jr.PRNGKey(seed), options=opts)
        else:
            res = _plain_drive_tuning(task, seed, opts)
        default = safe_default(task)
        bryson = _bryson_on_drive(task)
    for w in caught:
        if not issubclass(w.category, SafetyWarning):
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    rep = res.report
    dt = float(task.design.dt)
    ise = float(dt * jnp.sum(task.simulate(res.K).error ** 2))
    out = {
        "plant": "stepper", "safe_tuning": bool(args.safe),
        "parametrisation": args.parametrisation,
        "best_position": np.asarray(res.position).tolist(),
        "K": np.asarray(res.K).tolist(), "Q": np.asarray(res.Q).tolist(),
        "R": np.asarray(res.R).tolist(),
        "safe": bool(res.safe), "violations": list(res.violations),
        "stepper_ise": ise, "stepper_cost": float(res.cost),
        "bryson_stepper_ise": bryson["ise"], "bryson_safe": bryson["safe"],
        "bryson_violations": bryson["violations"],
        "safe_default_stepper_ise": float(dt * jnp.sum(task.simulate(default.K).error ** 2)),
        "safe_default_safe": bool(default.safe),
        "peak_interaction_force_N": float(rep.peak_interaction_force),
        "max_motor_speed_rpm": float(rep.peak_speed) * 60 / (2 * np.pi),
        "force_limit_N": float(task.force_limit),
        "peak_force_command_N": float(rep.peak_command),
        "bandwidth_Hz": float(rep.bandwidth),
        "evaluations": int(res.evaluations), "run_s": round(float(res.run_s), 3),
        "total_s_from_start": round(time.perf_counter() - t_start, 3), "seed": seed,
    }  # fmt: skip
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=2, allow_nan=False))
    w = ", ".join(f"{v:.6g}" for v in out["best_position"])
    print(f"best weights: [{w}]  ({args.parametrisation} parametrisation, stepper plant"
          f"{', safe tuning' if args.safe else ''})")
    print(f"stepper ISE: {ise:.6e} m^2 s   (LQR Bryson: {bryson['ise']:.6e}; Bryson scaled "
          f"until safe: {out['safe_default_stepper_ise']:.6e})")
    print(f"peak interaction force {out['peak_interaction_force_N']:.1f} N, motor speed "
          f"{out['max_motor_speed_rpm']:.0f} rpm, force command {out['peak_force_command_N']:.1f}"
          f" N (limit {out['force_limit_N']:.1f} N), bandwidth {out['bandwidth_Hz']:.2f} Hz")
    if res.safe:
        print("safety envelope: inside in the task scenario")
    else:
        print(f"seajax: WARNING: the tuned controller is OUTSIDE the safety envelope "
              f"(violated: {', '.join(res.violations)}); do not use it on a patient"
              + ("" if args.safe else "; tune with --safe"), file=sys.stderr)
    print(f"{out['evaluations']} evaluations in {out['run_s']:.2f} s")
    if args.json:
        print(f"wrote {args.json}")
    return 0 if (res.safe or not args.safe) else 1


def _plain_drive_tuning(task, seed, opts):
    """The PSO on the drive without the envelope (the report still measures it)."""
    import time as _time

    import jax.random as jr

    from ._tune.pso import pso
    from ._tune.safe import finish_tuning

    t0 = _time.perf_counter()
    res = pso(task.fitness_batch, *task.bounds, key=jr.PRNGKey(seed), options=opts)
    return finish_tuning(task, res.best_position, int(res.n_evaluations), t0, "pso", warn=False)


def _bryson_on_drive(task) -> dict:
    """LQR (Bryson) on the drive: its task ISE and envelope."""
    import jax.numpy as jnp

    from ._tune.task import bryson_log_weights

    logd = task.with_parametrisation("log_diag")
    K = logd.design.gain(bryson_log_weights(logd.design)).K
    run = logd.simulate(K)
    rep = logd.report(K, run)
    return {"ise": float(logd.design.dt * jnp.sum(run.error**2)), "safe": bool(rep.ok),
            "violations": rep.violations}


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    _setup_jax()
    from ._report.config import ConfigError

    try:
        return args.func(args)
    except (ConfigError, UsageError, OutputPathError) as e:
        print(f"seajax: error: {e}", file=sys.stderr)
        return 2
    except SimulationError as e:
        print(f"seajax: error: {e}", file=sys.stderr)
        return 1
    except FileNotFoundError as e:
        print(f"seajax: error: file not found: {e.filename or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("seajax: interrupted; no partial output was left", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
