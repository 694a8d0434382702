"""`seajax identify`: every model family on a measured record, scored on validation data."""

from __future__ import annotations

import sys
from pathlib import Path

from .._io import atomic_write_text, check_output_file
from .common import UsageError


def add_parser(sub) -> None:
    """`seajax identify`: its options."""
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
                   help="comma-separated families among ss, arx, armax, nn, nss, or all (the "
                        "default: ss, arx, armax, nn; the neural state space nss on request)")
    i.add_argument("--nss-structure", choices=["general", "full", "cascade"], default="general",
                   help="with --model nss: general (a linear state space with a network of "
                        "its output fed back, any inputs and outputs), full (the network on "
                        "the state and the input) or cascade (two tanks in series, SISO)")
    i.add_argument("--epochs", type=int, default=3000, help="network training epochs")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--json", default=None, help="write the scores as JSON to this file")
    i.add_argument("--save", default=None, metavar="FILE",
                   help="write the fitted models, their scores and the data's names, units "
                        "and sample time to this .npz file (seajax.ident.load_model reads it; "
                        "no pickle); the best free run is the file's chosen model")
    i.set_defaults(func=cmd_identify)


def cmd_identify(args) -> int:
    import json

    import jax.random as jr

    from ..ident import FAMILIES, MODEL_FAMILIES, identify, save_models

    if args.json:
        check_output_file(args.json, what="--json")
    if args.save:
        if Path(args.save).suffix.lower() != ".npz":
            raise UsageError(f"--save: the model file must end in .npz; got {args.save}")
        check_output_file(args.save, what="--save")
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
    unknown = [m for m in models if m not in FAMILIES]
    if unknown:
        raise UsageError(f"--model: unknown famil{'y' if len(unknown) == 1 else 'ies'} "
                         f"{', '.join(unknown)}; choose among {', '.join(FAMILIES)} "
                         "or all")  # fmt: skip
    if args.nss_structure != "general" and "nss" not in models:
        raise UsageError("--nss-structure needs --model with nss")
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
                       nn_epochs=args.epochs, progress=_progress,
                       nss_structure=args.nss_structure)  # fmt: skip
    except ValueError as e:
        raise UsageError(str(e)) from None
    where = (f"on {second.name}" if second is not None
             else "on the held-back last 15 % of the record")  # fmt: skip
    print(f"scores {where}")
    print(res.table())
    if args.json:
        atomic_write_text(args.json, json.dumps(res.scores(), indent=2, allow_nan=False))
        print(f"wrote {args.json}")
    if args.save:
        best = res.best()
        chosen = best if best is not None else next(iter(res.models))
        save_models(
            args.save, res.models, chosen=chosen, dt=data.dt, input_names=data.input_names,
            output_names=data.output_names, input_units=data.input_units,
            output_units=data.output_units, scores=res.scores(), orders=res.orders,
            source=path.name, validation_source=res.validation_source,
        )  # fmt: skip
        why = "best free run" if best is not None else "no free run scored; the first family"
        print(f"wrote {args.save} ({', '.join(res.models)}; chosen: {chosen}, {why})")
    return 0


def _progress(line: str) -> None:
    print(f"[identify] {line}", file=sys.stderr, flush=True)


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
    from ..ident import load_csv, load_mat, load_npz

    loader = dict(zip(RECORD_TYPES, (load_csv, load_npz, load_mat)))[path.suffix.lower()]
    return loader(path, inputs=inputs, outputs=outputs, time=args.time, dt=args.dt)
