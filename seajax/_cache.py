"""The persistent compilation cache: on by default, in a per-user folder.

Most of a first `seajax` run is XLA compilation (the paper's PSO task: about 8 s of an
11 s `seajax tune --preset paper` on 2 cores); JAX's persistent cache keeps compiled
programs on disk, so that a repeated run loads them (measured: 11.1 s -> 4.6 s for the
whole process). On import, seajax points JAX's cache at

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
compiled some twenty small programs, 0.5 s of its 3.5 s (measured: 3.5 s -> 3.0 s,
2-core Xeon). `JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS` in the environment is left
alone. The folder is not size-capped (JAX's cap needs the `filelock` package); it can be
deleted at any time. Programs that call back to Python (run-time checks of
traced values) are never cached.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["default_cache_dir", "configure_compilation_cache", "compilation_cache_dir"]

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
