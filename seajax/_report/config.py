"""The pipeline's configuration: embedded defaults, TOML in and out, strict validation."""

from __future__ import annotations

import copy
import difflib
import math

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    tomllib = None

__all__ = [
    "default_config",
    "load_config",
    "merge_config",
    "check_config",
    "to_toml",
    "ConfigError",
]


class ConfigError(ValueError):
    """A bad configuration file, key or value (the CLI exits with status 2)."""


def default_config() -> dict:
    """The embedded defaults of `seajax reproduce`, a nested dict of sections.

    `plant` holds `SEAParams` fields (SI units); the other sections configure one stage
    of the pipeline each. `seajax config --defaults` prints this as TOML.
    """
    import dataclasses

    from .._params import SEAParams

    plant = {}
    for f in dataclasses.fields(SEAParams):
        plant[f.name] = int(f.default) if f.name == "n_r" else float(f.default)
    return {
        "run": {"seed": 0, "quick": False},
        "plant": plant,
        "trials": {"duration": 1.0, "n_samples": 501, "duty": 1.0, "ramp": 0.05},
        "ident": {
            "dt": 0.001,
            "n_samples": 4000,
            "order": 4,
            "na": 2,
            "nb": 2,
            "nc": 2,
            "nk": 1,
            "nn_epochs": 3000,
        },
        "control": {
            "reference": 0.02,
            "horizon": 1.0,
            "dt": 0.001,
            "q": 1.0,
            "r": 1.0,
            "r_scale": 1e-6,
            "effort_weight": 1e-9,
        },
        "pso": {
            "n_particles": 10,
            "n_iters": 1000,
            "lower": [1.0, 1.0],
            "upper": [100.0, 100.0],
            "w": 0.7,
            "c1": 1.5,
            "c2": 1.5,
        },
        "refine": {"steps": 200, "learning_rate": 0.05, "tol": 1e-10},
        "drive": {"n_particles": 20, "n_iters": 60, "refine_steps": 20},
        "robust": {
            "n_patients": 12,
            "n_holdout": 12,
            "n_particles": 16,
            "n_iters": 60,
            "cvar_alpha": 0.25,
            "body_mass_min": 45.0,
            "body_mass_max": 120.0,
            "forearm_fraction": 0.022,
        },
    }


def _check_value(path: str, default, value):
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config key `{path}` must be true or false; got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key `{path}` must be an integer; got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key `{path}` must be a number; got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"config key `{path}` must be finite; got {value!r}")
        return float(value)
    if isinstance(default, list):
        if not isinstance(value, list) or len(value) != len(default):
            raise ConfigError(
                f"config key `{path}` must be a list of {len(default)} numbers; got {value!r}"
            )
        return [_check_value(f"{path}[{i}]", d, v) for i, (d, v) in enumerate(zip(default, value))]
    return value


def merge_config(base: dict, override: dict, *, source: str = "config") -> dict:
    """`base` updated by `override`; an unknown section or key raises `ConfigError`
    naming it and suggesting the nearest valid one."""
    out = copy.deepcopy(base)
    for section, values in override.items():
        if section not in base:
            raise ConfigError(_unknown(source, section, list(base)))
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: `[{section}]` must be a table; got {values!r}")
        for key, value in values.items():
            if key not in base[section]:
                raise ConfigError(_unknown(source, f"{section}.{key}", list(base[section]), key))
            out[section][key] = _check_value(f"{section}.{key}", base[section][key], value)
    return check_config(out, source=source)


def _positive(v):
    return v > 0


def _non_negative(v):
    return v >= 0


def _fraction(v):
    return 0 < v <= 1


# Range rules of single keys: (predicate, what it must be). Lists are checked per entry.
_RULES = {
    "run.seed": (_non_negative, ">= 0"),
    "trials.duration": (_positive, "> 0 s"),
    "trials.n_samples": (lambda v: v >= 2, ">= 2"),
    "trials.duty": (_fraction, "in (0, 1]"),
    "trials.ramp": (_non_negative, ">= 0 s"),
    "ident.dt": (_positive, "> 0 s"),
    "ident.n_samples": (lambda v: v >= 100, ">= 100"),
    "ident.order": (_positive, ">= 1"),
    "ident.na": (_positive, ">= 1"),
    "ident.nb": (_positive, ">= 1"),
    "ident.nc": (_non_negative, ">= 0"),
    "ident.nk": (_non_negative, ">= 0"),
    "ident.nn_epochs": (_positive, ">= 1"),
    "control.horizon": (_positive, "> 0 s"),
    "control.dt": (_positive, "> 0 s"),
    "control.q": (_positive, "> 0"),
    "control.r": (_positive, "> 0"),
    "control.r_scale": (_positive, "> 0 (R = r_scale * weight must be positive definite)"),
    "control.effort_weight": (_non_negative, ">= 0"),
    "pso.n_particles": (_positive, ">= 1"),
    "pso.n_iters": (_positive, ">= 1"),
    "pso.lower": (_positive, "> 0 (LQR weights)"),
    "pso.upper": (_positive, "> 0 (LQR weights)"),
    "pso.w": (_non_negative, ">= 0"),
    "pso.c1": (_non_negative, ">= 0"),
    "pso.c2": (_non_negative, ">= 0"),
    "refine.steps": (_non_negative, ">= 0"),
    "refine.learning_rate": (_positive, "> 0"),
    "refine.tol": (_non_negative, ">= 0"),
    "drive.n_particles": (_positive, ">= 1"),
    "drive.n_iters": (_positive, ">= 1"),
    "drive.refine_steps": (_non_negative, ">= 0"),
    "robust.n_particles": (_positive, ">= 1"),
    "robust.n_iters": (_positive, ">= 1"),
    "robust.cvar_alpha": (_fraction, "in (0, 1]"),
    "robust.n_patients": (_positive, ">= 1"),
    "robust.n_holdout": (_positive, ">= 1"),
    "robust.body_mass_min": (_positive, "> 0 kg"),
    "robust.body_mass_max": (_positive, "> 0 kg"),
    "robust.forearm_fraction": (_fraction, "in (0, 1]"),
}


def _multiple(horizon: float, dt: float) -> bool:
    n = horizon / dt
    return abs(n - round(n)) < 1e-9 * max(1.0, n)


def check_config(config: dict, *, source: str = "config") -> dict:
    """Check the values of a full configuration against their ranges and against each
    other; raises `ConfigError` naming the key and the value received. Returns `config`."""
    for name, (ok, must) in _RULES.items():
        section, key = name.split(".")
        value = config.get(section, {}).get(key)
        if value is None:
            continue
        for i, v in enumerate(value if isinstance(value, list) else [value]):
            if not ok(v):
                where = f"{name}[{i}]" if isinstance(value, list) else name
                raise ConfigError(f"{source}: config key `{where}` must be {must}; got {v!r}")
    pso, c = config.get("pso", {}), config.get("control", {})
    for i, (lo, hi) in enumerate(zip(pso.get("lower", []), pso.get("upper", []))):
        if not lo < hi:
            raise ConfigError(
                f"{source}: config keys `pso.lower[{i}]` = {lo!r} and `pso.upper[{i}]` = "
                f"{hi!r}: lower must be < upper"
            )
    if "horizon" in c and "dt" in c and not _multiple(c["horizon"], c["dt"]):
        raise ConfigError(
            f"{source}: config key `control.dt` = {c['dt']!r} must divide "
            f"`control.horizon` = {c['horizon']!r} into a whole number of steps"
        )
    r = config.get("robust", {})
    if r.get("body_mass_min", 0) > r.get("body_mass_max", math.inf):
        raise ConfigError(
            f"{source}: config key `robust.body_mass_min` = {r['body_mass_min']!r} must be <= "
            f"`robust.body_mass_max` = {r['body_mass_max']!r}"
        )
    return config


def _unknown(source, name, valid, short=None):
    close = difflib.get_close_matches(short or name, valid, n=1, cutoff=0.5)
    hint = f"; did you mean `{close[0]}`?" if close else f"; valid: {', '.join(valid)}"
    return f"{source}: unknown config key `{name}`{hint}"


def load_config(path) -> dict:
    """Read a TOML configuration file over the defaults (`ConfigError` on any problem)."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    if tomllib is None:  # pragma: no cover
        raise ConfigError("reading TOML needs Python >= 3.11 (tomllib)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte {e.start}: {e.reason}); TOML files are UTF-8"
        ) from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the config file ({e.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return merge_config(default_config(), data, source=str(path))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(config: dict) -> str:
    """The configuration as TOML text (round-trips through `load_config` exactly)."""
    lines = ["# seajax configuration (seajax config --defaults)"]
    for section, values in config.items():
        lines.append("")
        lines.append(f"[{section}]")
        for k, v in values.items():
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"
