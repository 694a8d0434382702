"""XLA settings that seajax needs before JAX starts its CPU backend.

jaxlib 0.10.x can deadlock on small (2-core) CPUs when one jitted computation holds two
independent batched LAPACK calls that XLA's concurrency-optimised scheduler runs side by
side (for instance `vmap(jnp.linalg.solve)` next to `vmap(jnp.linalg.inv)`): the first
call returns and the second never does. Turning that scheduler off,
`--xla_cpu_enable_concurrency_optimized_scheduler=false`, prevents it.
(`--xla_cpu_multi_thread_eigen=false` does not.)

XLA reads `XLA_FLAGS` once, when the backend starts (on the first computation, not on
`import jax`). `seajax/__init__.py` calls `ensure_safe_xla_flags()` before it imports
JAX, so `import seajax` first is enough. If the backend already started without the
flag, a `RuntimeWarning` says so; set the flag in the environment yourself in that case.

A setting for compile speed, off by default: XLA's CPU backend compiles each fused kernel
through its newer MLIR fusion emitters. Its older emitters,
`--xla_cpu_use_fusion_emitters=false`, compile seajax's programs about a third faster
(measured with jaxlib 0.10.2 on 2 cores: the paper's PSO task 6.1 s -> 3.7 s of backend
compilation, one 2x2 `lqr` 1.11 s -> 0.73 s) and run most of them as fast, but not all:
the stepper drive's lock-step fitness ran 2.2x slower (DESIGN.md, "Compilation").
Results agree to rounding (about 1e-11 relative on the PSO fitness, tested).
`SEAJAX_FAST_COMPILE=1` asks for them; `import seajax` then adds the flag, unless

- JAX's backend already started (the flag would not count), or
- `XLA_FLAGS` already names it (the user decided), or
- the installed jaxlib is not one it was measured on (`FAST_COMPILE_JAXLIB`): XLA aborts
  the process on a flag it does not know, so a flag that a later jaxlib may drop is only
  passed to the versions known to have it.

The command line asks for them for its compile-bound commands on the linear model
(`seajax tune` without `--plant stepper` or `--model`, `seajax sweep`), and the test
suite for itself (`tests/conftest.py`); `SEAJAX_FAST_COMPILE=0` keeps XLA's default there.

A setting for run speed, on by default: XLA's CPU backend hands every matrix product
(`dot`) to Eigen's thread pool. seajax's products are small (a swarm's batch of 5x5 to
10x10 matrices), and handing each to the pool and back costs more than the product:
`--xla_cpu_multi_thread_eigen=false` runs them on the thread that runs the program. The
paper's PSO task (10 particles, a batch below the size from which
`seajax._linalg.batched.bmm` fences its products instead of calling `dot`) ran about a
fifth faster, the other workloads measured within noise (DESIGN.md, "Speed on a CPU":
matrix products on one thread). Results agree to rounding (tested). `import seajax`
adds the flag (`SERIAL_DOTS_FLAG`) under the same three conditions as the one above
(known jaxlib: `SERIAL_DOTS_JAXLIB`); `SEAJAX_SERIAL_DOTS=0` keeps XLA's default. The
flag holds for the whole process: a program that also multiplies large matrices of its
own may want XLA's default.

A second hazard, of long processes: every program XLA's CPU backend compiles keeps its
machine code in memory mappings of its own (a few hundred for a program with a dozen
matrix products), for as long as JAX's caches hold the program. Linux caps the mappings
of one process (`vm.max_map_count`, 65,530 by default); a process that compiles some
thousands of distinct programs reaches the cap and crashes with a segmentation fault
inside XLA's compiler (seen here in a test process after about 15 minutes of tests, and
a full `seajax reproduce` peaks at about a third of the cap). `release_compiled_code`
frees the compiled programs, by clearing JAX's caches, when a process nears the cap;
long-running drivers (the report pipeline between stages, the test suite between tests)
call it.
"""

import os
import sys
import warnings

SAFE_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
_FLAG_NAME = SAFE_SCHEDULER_FLAG.split("=")[0]


def _backend_started() -> bool:
    """Whether JAX's backend is running in this process (then `XLA_FLAGS` no longer counts)."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # pragma: no cover - private API moved
        return False


def ensure_safe_xla_flags() -> bool:
    """Add the scheduler flag to `XLA_FLAGS` unless the user already chose a value.

    **Returns:** `True` if the flag is in force for the backend that JAX will start,
    `False` if JAX's backend was already running without it (a warning is issued).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG_NAME in flags:
        return True  # the user decided, either way
    os.environ["XLA_FLAGS"] = (flags + " " + SAFE_SCHEDULER_FLAG).strip()
    if _backend_started():
        warnings.warn(
            "seajax: JAX's backend started before `import seajax`, without "
            f"`{SAFE_SCHEDULER_FLAG}`. Batched LAPACK calls side by side in one jitted "
            "function can deadlock on small CPUs with jaxlib 0.10. Set "
            f"XLA_FLAGS='{SAFE_SCHEDULER_FLAG}' before starting Python, or import seajax "
            "before running any JAX computation.",
            RuntimeWarning,
            stacklevel=3,
        )
        return False
    return True


FAST_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
FAST_COMPILE_JAXLIB = ("0.10.",)  # jaxlib releases known to have the flag (prefixes)
ON_VALUES = {"1", "true", "yes", "on"}
"""What turns an environment switch of seajax on."""


def _jaxlib_version() -> str | None:
    from importlib import metadata

    try:
        return metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        return None


def _optional_flag_wanted(flag, switch, known, environ, jaxlib_version, default) -> bool:
    """Whether an optional flag of seajax goes into `XLA_FLAGS` (module doc): the variable
    `switch` if set, else `default`; not if `XLA_FLAGS` names the flag; only on a jaxlib
    whose version starts with one of `known`."""
    environ = os.environ if environ is None else environ
    asked = environ.get(switch)
    if not (default if asked is None else asked.strip().lower() in ON_VALUES):
        return False
    if flag.split("=")[0] in environ.get("XLA_FLAGS", ""):
        return False  # the user decided, either way
    version = _jaxlib_version() if jaxlib_version is None else jaxlib_version
    return version is not None and version.startswith(known)


def _add_flag(flag: str, wanted: bool) -> bool:
    """Add `flag` to `XLA_FLAGS` if `wanted` and JAX's backend has not started (after the
    start it would not count); `True` if it was added."""
    if _backend_started() or not wanted:
        return False
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
    return True


def fast_compile_wanted(environ=None, jaxlib_version: str | None = None, *,
                        default: bool = False) -> bool:  # fmt: skip
    """Whether `ensure_fast_compile_flags` would add `FAST_COMPILE_FLAG` (module doc):
    `SEAJAX_FAST_COMPILE` if set, else `default`, on a jaxlib known to have the flag."""
    return _optional_flag_wanted(FAST_COMPILE_FLAG, "SEAJAX_FAST_COMPILE", FAST_COMPILE_JAXLIB,
                                 environ, jaxlib_version, default)  # fmt: skip


def ensure_fast_compile_flags(*, default: bool = False) -> bool:
    """Add `FAST_COMPILE_FLAG` to `XLA_FLAGS` where `fast_compile_wanted(default=default)`
    and JAX's backend has not started yet (module doc; after the start it would not count).

    **Returns:** `True` if it was added.
    """
    return _add_flag(FAST_COMPILE_FLAG, fast_compile_wanted(default=default))


SERIAL_DOTS_FLAG = "--xla_cpu_multi_thread_eigen=false"
SERIAL_DOTS_JAXLIB = ("0.10.",)  # jaxlib releases it was measured on (prefixes)


def serial_dots_wanted(environ=None, jaxlib_version: str | None = None) -> bool:
    """Whether `ensure_serial_dots_flag` would add `SERIAL_DOTS_FLAG` (module doc):
    unless `SEAJAX_SERIAL_DOTS` turns it off or `XLA_FLAGS` names it, on a known jaxlib."""
    return _optional_flag_wanted(SERIAL_DOTS_FLAG, "SEAJAX_SERIAL_DOTS", SERIAL_DOTS_JAXLIB,
                                 environ, jaxlib_version, True)  # fmt: skip


def ensure_serial_dots_flag() -> bool:
    """Add `SERIAL_DOTS_FLAG` to `XLA_FLAGS` where `serial_dots_wanted()` and JAX's backend
    has not started yet (module doc). **Returns:** `True` if it was added."""
    return _add_flag(SERIAL_DOTS_FLAG, serial_dots_wanted())


MAP_COUNT_FRACTION = 0.5  # release compiled code above this share of `vm.max_map_count`
# Linux's interfaces (procfs), not files of any machine: the cap and this process's mappings
_PROC_MAP_CAP = os.path.join(os.sep, "proc", "sys", "vm", "max_map_count")
_PROC_SELF_MAPS = os.path.join(os.sep, "proc", "self", "maps")


def _map_counts() -> tuple[int, int] | None:
    """(mappings of this process, the kernel's cap), or `None` where /proc does not tell."""
    try:
        with open(_PROC_MAP_CAP) as f:
            cap = int(f.read())
        with open(_PROC_SELF_MAPS, "rb") as f:
            used = sum(1 for _ in f)
    except (OSError, ValueError):
        return None
    return used, cap


def release_compiled_code(fraction: float = MAP_COUNT_FRACTION) -> bool:
    """Clear JAX's caches of compiled programs if this process nears the mapping cap.

    **Arguments:**

    - `fraction`: release when the process holds more than this share of
        `vm.max_map_count` memory mappings (module doc).

    **Returns:** `True` if the caches were cleared. Nothing happens where `/proc` does not
    tell (not Linux) or below the threshold. Programs compile again on their next call.
    """
    counts = _map_counts()
    if counts is None or counts[0] <= fraction * counts[1]:
        return False
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
    return True
