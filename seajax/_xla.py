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
"""

import os
import sys
import warnings

SAFE_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
_FLAG_NAME = SAFE_SCHEDULER_FLAG.split("=")[0]


def ensure_safe_xla_flags() -> bool:
    """Add the scheduler flag to `XLA_FLAGS` unless the user already chose a value.

    **Returns:** `True` if the flag is in force for the backend that JAX will start,
    `False` if JAX's backend was already running without it (a warning is issued).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG_NAME in flags:
        return True  # the user decided, either way
    backend_started = False
    if "jax" in sys.modules:
        try:
            from jax._src import xla_bridge

            backend_started = bool(getattr(xla_bridge, "_backends", {}))
        except Exception:  # pragma: no cover - private API moved
            backend_started = False
    os.environ["XLA_FLAGS"] = (flags + " " + SAFE_SCHEDULER_FLAG).strip()
    if backend_started:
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
