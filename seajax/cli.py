"""The `seajax` command line: thin, it parses, calls the library and prints.

    seajax reproduce [--out DIR] [--config FILE] [--quick]
    seajax simulate  [--config FILE] [--model linear|stepper] [--drive torque|microstep] ...
    seajax config --defaults
    seajax tune      [--preset paper | --config FILE] [--plant linear|stepper] [--safe] ...
    seajax identify  DATA [--validate DATA2] --inputs COLS --outputs COLS ...
    seajax sweep     [--preset paper | --config FILE] --swarms S [--processes N] ...

Global options (before the command): `--no-cache`, `--cache-dir DIR` (the persistent
compilation cache, on by default in a per-user folder; see `seajax/_cache.py`).

Exit status: 0 on success, 2 for a bad argument, configuration key, file or column (the
message names it), 1 for any other failure. Outputs are written atomically: nothing
partial is left behind.
"""

from __future__ import annotations

import argparse
import math
import sys

from ._cli import identify as _cmd_identify
from ._cli import sweep as _cmd_sweep
from ._cli import tune as _cmd_tune
from ._cli.common import SimulationError, UsageError, load_cfg, setup_jax
from ._io import OutputPathError, atomic_write_text, check_output_dir, check_output_file
from ._xla import ensure_fast_compile_flags

__all__ = ["main", "run", "build_parser", "UsageError", "SimulationError"]

MAX_SIMULATE_S = 3600.0
"""Longest `seajax simulate --duration` (s): an hour of a rehabilitation session; longer
runs belong in the library, where the solver's `max_steps` can be set."""


def cmd_reproduce(args) -> int:
    from ._report.pipeline import reproduce

    out = check_output_dir(args.out, what="--out")
    cfg = load_cfg(args.config)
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
    p = params_from_config(load_cfg(args.config))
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
    cache = ap.add_mutually_exclusive_group()
    cache.add_argument("--no-cache", action="store_true",
                       help="do not use the persistent compilation cache")
    cache.add_argument("--cache-dir", default=None, metavar="DIR",
                       help="the persistent compilation cache's folder (default: "
                            "$SEAJAX_CACHE_DIR, else ~/.cache/seajax/jax)")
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
    _cmd_tune.add_parser(sub)
    _cmd_identify.add_parser(sub)
    _cmd_sweep.add_parser(sub)
    return ap


def _compile_bound(args) -> bool:
    """The commands whose time is mostly XLA compiling programs that run as fast with its
    older CPU emitters: tuning and sweeps on the linear model (`seajax/_xla.py`)."""
    if args.command == "sweep":
        return True
    return args.command == "tune" and args.plant == "linear" and args.model is None


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    # before JAX's backend starts; SEAJAX_FAST_COMPILE decides if set (seajax/_xla.py)
    ensure_fast_compile_flags(default=_compile_bound(args))
    setup_jax()
    if args.no_cache or args.cache_dir:
        from ._cache import configure_compilation_cache

        configure_compilation_cache(None if args.no_cache else args.cache_dir)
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


def run(argv=None) -> None:
    """The `seajax` program: `main`, then the process ends without the interpreter's teardown.

    After a JAX run, Python's teardown (freeing every module, XLA's client and its
    threads) is a noticeable part of a short command (DESIGN.md, "Start-up"), with nothing
    left to do: every output is written atomically before `main` returns. The exit
    handlers (`atexit`: JAX's, temporary folders', logging's) still run and the standard
    streams are flushed. With other non-daemon threads alive, or `SEAJAX_FULL_EXIT` on
    (`1`, `true`, `yes`, `on`), the process ends the ordinary way. `main` itself, for calls
    from Python, never exits.
    """
    import atexit
    import os
    import threading

    from ._xla import ON_VALUES

    rc = main(argv)
    full = os.environ.get("SEAJAX_FULL_EXIT", "").strip().lower() in ON_VALUES
    others = any(t is not threading.main_thread() and not t.daemon for t in threading.enumerate())
    if full or others:
        raise SystemExit(rc)
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    run()
