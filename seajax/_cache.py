"""The persistent compilation cache: on by default, in a per-user folder.

Most of a first `seajax` run is XLA compilation; JAX's persistent cache keeps compiled
programs on disk, so that a repeated run loads them (the measurements: DESIGN.md,
"Compilation" and "Start-up"). On import, seajax points JAX's cache at

- `$SEAJAX_CACHE_DIR` if set (an empty value, `0`, `off` or `none` turns the cache
  off), else
- `$XDG_CACHE_HOME/seajax/jax` or `~/.cache/seajax/jax`,

unless the program has chosen a cache of its own (`JAX_COMPILATION_CACHE_DIR`, or
`jax_compilation_cache_dir` set before seajax is imported), which is left alone. The
command line's `--no-cache` and `--cache-dir DIR` do the same per command. A folder that
cannot be created or written turns the cache off (with no error: it is an
optimisation).

In a folder of seajax's (the default, or one given to `configure_compilation_cache`),
every program is cached, however fast it compiled: JAX's own rule caches only programs
that took a second or more, and a repeated `seajax tune --preset paper` then still
compiled some twenty small programs (DESIGN.md, "Start-up").
`JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS` in the environment is left
alone. The folder is not size-capped (JAX's cap needs the `filelock` package); it can be
deleted at any time. Programs that call back to Python (run-time checks of
traced values) are never cached.

JAX's cache is keyed by the lowered program, so a repeated run still traces and lowers
it. `stored_program` keeps, in
the subfolder `seajax-programs/` of the cache in use, the exported program
(`jax.export`, StableHLO in its stable serialised form, no pickle) of a command's
computation, keyed by what the command computes (its options and configuration) and by
what could change the program (seajax's own source files, the JAX and jaxlib versions,
`XLA_FLAGS`, float64, the backend and its device count). A repeated run deserialises it
instead of tracing and JAX's cache supplies the compiled code (JAX keys that by the
compiler's options too, so `jax_disable_most_optimizations` needs no key here). A
stored file that cannot be read or used is replaced, never an error; a program that
calls back to Python is compiled and not stored (JAX cannot serialise it).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

__all__ = ["default_cache_dir", "configure_compilation_cache", "compilation_cache_dir",
           "stored_program"]

PROGRAMS = "seajax-programs"
"""Subfolder of the compilation cache that holds the exported programs (module doc)."""

MIN_COMPILE_TIME_S = 0.0  # cache every program (module doc)

_OFF = {"", "0", "off", "none", "false", "no"}


def default_cache_dir() -> Path | None:
    """The folder seajax uses when the program has not chosen one (`None`: off)."""
    env = os.environ.get("SEAJAX_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "seajax" / "jax"


def _usable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def compilation_cache_dir() -> str | None:
    """The folder JAX's persistent cache uses now (`None`: off)."""
    import jax

    return jax.config.jax_compilation_cache_dir


def configure_compilation_cache(path: str | os.PathLike | None | bool = True) -> str | None:
    """Turn JAX's persistent cache on in `path`, or off (`path=None` or `False`).

    `path=True`: the default (module doc), unless the program chose a cache of its own.
    Returns the folder in use (`None`: off).
    """
    import jax

    if path is True:
        if "JAX_COMPILATION_CACHE_DIR" in os.environ or jax.config.jax_compilation_cache_dir:
            return jax.config.jax_compilation_cache_dir  # the program's own choice
        path = default_cache_dir()
    if path is None or path is False:
        jax.config.update("jax_compilation_cache_dir", None)
        return None
    path = Path(path).expanduser()
    if not _usable(path):
        jax.config.update("jax_compilation_cache_dir", None)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    return str(path)


@functools.cache
def _source_digest() -> str:
    """SHA-256 of seajax's own Python files: any change of the code is a new program."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()


def _program_file(name: str, key: dict) -> Path | None:
    import jax
    import jaxlib

    folder = compilation_cache_dir()
    if folder is None:
        return None
    ident = {"program": name, "key": key, "seajax": _source_digest(),
             "jax": jax.__version__, "jaxlib": jaxlib.__version__,
             "xla_flags": os.environ.get("XLA_FLAGS", ""),
             "x64": bool(jax.config.jax_enable_x64),
             "matmul_precision": str(jax.config.jax_default_matmul_precision),
             "backend": jax.default_backend(), "devices": jax.device_count()}
    text = json.dumps(ident, sort_keys=True, default=repr)
    return Path(folder) / PROGRAMS / f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:40]}"


def stored_program(name: str, make: Callable[[], Callable], *, key: dict):
    """The compiled form of `make()`, a function of no arguments, kept between runs.

    **Arguments:**

    - `name`: the program's name, for its file (letters, digits, `-`).
    - `make`: returns the function to compile (called only when nothing usable is stored,
      so that a repeated run skips building it). The function returns a tuple or list of
      arrays.
    - `key`: everything the function's result depends on besides seajax's code and the
      JAX installation (module doc): options, configuration values, seeds. JSON-able.

    **Returns** a compiled callable of no arguments (`jax.stages.Compiled`): JAX's
    persistent cache, when on, holds its code. With the cache off the function is
    compiled as `jax.jit(make()).lower().compile()` and nothing is stored.
    """
    import jax

    from ._io import atomic_write_bytes

    path = _program_file(name, key)
    if path is None:
        return jax.jit(make()).lower().compile()
    if path.is_file():
        try:
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
            return jax.jit(exported.call).lower().compile()
        except Exception:  # noqa: BLE001  (a stale or damaged file: made again below)
            pass
    fn = make()
    try:
        exported = jax.export.export(jax.jit(fn))()
    except NotImplementedError:  # JAX cannot serialise programs that call back to Python
        return jax.jit(fn).lower().compile()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, bytes(exported.serialize()))
    except OSError:
        pass  # an optimisation: a folder that cannot be written stores nothing
    return jax.jit(exported.call).lower().compile()
