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
import os
import sys
from pathlib import Path


class UsageError(ValueError):
    """Bad command-line input; exit status 2."""


def _setup_jax():
    os.environ.setdefault("MPLBACKEND", "Agg")
    import seajax  # noqa: F401  (sets the XLA flag before the backend starts)
    import jax

    jax.config.update("jax_enable_x64", True)  # seajax's entry points run in float64


def _load_cfg(path):
    from ._report.config import default_config, load_config

    return load_config(path) if path else default_config()


def _atomic_write_text(path: Path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def cmd_reproduce(args) -> int:
    from ._report.pipeline import reproduce

    cfg = _load_cfg(args.config)
    out = Path(args.out)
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

    p = params_from_config(_load_cfg(args.config))
    if args.duration <= 0:
        raise UsageError(f"--duration must be > 0 s; got {args.duration}")
    if args.samples < 2:
        raise UsageError(f"--samples must be >= 2; got {args.samples}")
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
    table = np.column_stack([np.asarray(ts), xs])
    header = ",".join(["t"] + names)
    if args.out:
        import io

        buf = io.StringIO()
        np.savetxt(buf, table, delimiter=",", header=header, comments="")
        _atomic_write_text(Path(args.out), buf.getvalue())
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
    """Commands contributed by the tuning and identification parts (see below)."""


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    _setup_jax()
    from ._report.config import ConfigError

    try:
        return args.func(args)
    except (ConfigError, UsageError) as e:
        print(f"seajax: error: {e}", file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"seajax: error: file not found: {e.filename or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("seajax: interrupted; no partial output was left", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
