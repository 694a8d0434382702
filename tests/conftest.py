"""Test set-up: float64 everywhere and the XLA scheduler flag before the backend starts.

seajax sets the flag itself on import (see `seajax/_xla.py`); it is set here too so that
tests that import JAX before seajax are covered.

One JAX compilation cache for the whole run, empty at its start: the pytest-xdist workers
and the notebooks and command lines the tests start in subprocesses share compiled
programs (the same PSO task, pipeline and solvers are compiled in many of them) instead
of compiling each again. A user's own `JAX_COMPILATION_CACHE_DIR` is left alone.
"""

import atexit
import os
import shutil
import tempfile

if "JAX_COMPILATION_CACHE_DIR" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="seajax-tests-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)

_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if "xla_cpu_enable_concurrency_optimized_scheduler" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import seajax  # noqa: E402, F401
