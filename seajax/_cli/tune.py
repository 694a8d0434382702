"""`seajax tune`: the PSO-LQR task on the linear model or on the stepper drive."""

from __future__ import annotations

import sys

from .._io import atomic_write_text, check_output_file
from .common import UsageError, load_cfg


def add_parser(sub) -> None:
    """`seajax tune`: its options."""
    t = sub.add_parser("tune", help="tune the LQR weights with the PSO (the benchmark task)")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--preset", choices=["paper"], default=None,
                   help="paper: the task of docs/pso_lqr_task.md (10 particles, 1000 iterations)")
    g.add_argument("--config", default=None, help="TOML configuration: [plant], [pso], [control]")
    t.add_argument("--parametrisation", choices=["paper", "log_diag"], default=None,
                   help="the weights searched: paper (Q = qI, R = r 1e-6; the default on the "
                        "linear model) or log_diag (log10 of diag Q and R; the default on the "
                        "stepper, where no design of the paper's family is inside the envelope, "
                        "and with --model)")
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
    t.add_argument("--model", default=None, metavar="FILE",
                   help="design and tune the LQR on an identified linear model (a model file of "
                        "`seajax identify --save`); with --plant stepper, verify the tuned "
                        "controller on the drive (outputs named among x1, v1, x2, v2)")
    t.add_argument("--family", default=None,
                   help="with --model: the family of the file to use (default its chosen one)")
    t.add_argument("--control", default=None,
                   help="with --model: the input that is the motor force (default F_m if "
                        "present, else the first)")
    t.add_argument("--track", default=None,
                   help="with --model: the output the reference step is for (default x2 if "
                        "present, else the first)")
    t.add_argument("--export", default=None, metavar="CONTROLLER.json",
                   help="with --model: write the tuned controller (seajax.discrete_lqg/1 JSON)")
    t.set_defaults(func=cmd_tune)


def cmd_tune(args) -> int:
    import json
    import time
    from functools import partial

    import jax
    import jax.random as jr
    import numpy as np

    from .._cache import stored_program
    from .._report.pipeline import params_from_config
    from .._tune.pso import pso
    from .._tune.task import pso_lqr_task

    if args.json:
        check_output_file(args.json, what="--json")
    if args.safe and args.plant != "stepper":
        raise UsageError("--safe needs --plant stepper (the envelope is measured on the drive)")
    if args.iters is not None and args.iters < 1:
        raise UsageError(f"--iters must be >= 1; got {args.iters}")
    if args.model is None:
        for flag in ("family", "control", "track", "export"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} needs --model FILE")
    elif args.safe:
        raise UsageError("--safe is not available with --model (the identified model knows no "
                         "envelope); the envelope is measured on the drive with --plant stepper")
    if args.export:
        check_output_file(args.export, what="--export")
    t_start = time.perf_counter()
    cfg = load_cfg(args.config)
    params = params_from_config(cfg)
    c, ps = cfg["control"], cfg["pso"]
    if args.iters is not None:
        ps = dict(ps, n_iters=args.iters)
    if args.model is not None:
        from .tune_model import tune_model

        return tune_model(args, cfg, params, ps, t_start)
    if args.parametrisation is None:
        args.parametrisation = "log_diag" if args.plant == "stepper" else "paper"
    if args.plant == "stepper":
        return _tune_stepper(args, cfg, params, ps, t_start)
    seed = cfg["run"]["seed"] if args.seed is None else args.seed
    if seed < 0:
        raise UsageError(f"--seed must be >= 0; got {seed}")

    def build(linsolve):
        task = pso_lqr_task(params, reference=c["reference"], horizon=c["horizon"], dt=c["dt"],
                            effort_weight=c["effort_weight"], r_scale=c["r_scale"],
                            parametrisation=args.parametrisation, linsolve=linsolve)
        lo, hi = task.bounds
        if args.parametrisation == "paper":
            lo, hi = jax.numpy.asarray(ps["lower"]), jax.numpy.asarray(ps["upper"])

        def run():
            r = pso(task.fitness_batch, lo, hi, key=jr.PRNGKey(seed),
                    n_particles=ps["n_particles"], n_iters=ps["n_iters"], w=ps["w"],
                    c1=ps["c1"], c2=ps["c2"], vectorized=True)
            return r.best_position, r.best_fitness, r.n_evaluations, r.n_failed

        return run

    # Compiled once ahead of time, run once: compile time and run time apart. A repeated
    # run loads the stored program instead of tracing it (seajax/_cache.py). First the
    # swarm without the CARE repair (`linsolve="sweep"`), a program that compiles in
    # about half the time: the repair re-solves only designs whose batched solution is
    # not `ok`, each of which scores +inf there, so with no failed evaluation it is the
    # full task's run; otherwise the full program runs too (DESIGN.md, "Start-up").
    key = {"config": cfg, "pso": ps, "parametrisation": args.parametrisation, "seed": seed}
    compile_s = run_s = 0.0
    evaluated = 0  # by both runs when the full one follows
    for linsolve in ("sweep", "auto"):
        t0 = time.perf_counter()
        compiled = stored_program(f"tune-linear-{linsolve}", partial(build, linsolve), key=key)
        compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        best_position, best_fitness, n_evaluations, n_failed = jax.block_until_ready(
            compiled())
        run_s += time.perf_counter() - t0
        evaluated += int(n_evaluations)
        if int(n_failed) == 0:
            break
    repaired = linsolve == "auto"
    best = float(best_fitness)
    out = {
        "task": ("docs/pso_lqr_task.md" if args.preset == "paper" or not args.config
                 else args.config),
        "parametrisation": args.parametrisation,
        "best_position": np.asarray(best_position).tolist(),
        "best_fitness": best if np.isfinite(best) else None,
        "ok": bool(np.isfinite(best)),
        "n_evaluations": int(n_evaluations),
        "n_failed": int(n_failed),
        "with_repair": repaired,
        "compile_s": round(compile_s, 3),
        "run_s": round(run_s, 4),
        "evaluations_per_s": evaluated / run_s,
        "total_s_from_start": round(time.perf_counter() - t_start, 3),
        "seed": seed,
        "device": jax.devices()[0].platform,
        "dtype": str(best_position.dtype),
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

    from .._tune.options import PSOOptions
    from .._tune.safe import SafetyWarning, safe_default, tune_on_drive
    from .._tune.task import pso_lqr_task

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

    from .._tune.pso import pso
    from .._tune.safe import finish_tuning

    t0 = _time.perf_counter()
    res = pso(task.fitness_batch, *task.bounds, key=jr.PRNGKey(seed), options=opts)
    return finish_tuning(task, res.best_position, int(res.n_evaluations), t0, "pso", warn=False)


def _bryson_on_drive(task) -> dict:
    """LQR (Bryson) on the drive: its task ISE and envelope."""
    import jax.numpy as jnp

    from .._tune.task import bryson_log_weights

    logd = task.with_parametrisation("log_diag")
    K = logd.design.gain(bryson_log_weights(logd.design)).K
    run = logd.simulate(K)
    rep = logd.report(K, run)
    return {"ise": float(logd.design.dt * jnp.sum(run.error**2)), "safe": bool(rep.ok),
            "violations": rep.violations}
