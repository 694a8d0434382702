"""Test set-up: float64 everywhere and the XLA scheduler flag before the backend starts.

seajax sets the flag itself on import (see `seajax/_xla.py`); it is set here too so that
tests that import JAX before seajax are covered.

One JAX compilation cache for the whole run, empty at its start, for the test processes
(pytest and its xdist workers) and the notebooks and command lines they start in
subprocesses, keeping every program however fast it compiled (the rule of seajax's own
folder, `seajax/_cache.py`): the same PSO task, pipeline and solvers are compiled in
tests of both workers and in many subprocesses, and a worker compiles again what it
freed to stay under the kernel's cap on memory mappings (the fixture at the end of this
file); a program compiled once is loaded after that. A user's own
`JAX_COMPILATION_CACHE_DIR` is left alone.
"""

import atexit
import gc
import os
import shutil
import tempfile

from tests._cpus import pin_this_worker  # no JAX: before the flags below

pin_this_worker()  # each xdist worker on its own CPUs (tests/_cpus.py)

if "JAX_COMPILATION_CACHE_DIR" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="seajax-tests-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)

# The test suite is compile-bound (most of its time is XLA compiling): XLA's older CPU
# fusion emitters compile about a third faster and agree with the default to rounding
# (`seajax/_xla.py`, tested both ways in test_xla_hazard.py). SEAJAX_FAST_COMPILE=0 runs
# the suite with XLA's default. Subprocesses (notebooks, commands) inherit the choice.
os.environ.setdefault("SEAJAX_FAST_COMPILE", "1")
# For the same reason the suite compiles with JAX's `jax_disable_most_optimizations`
# (LLVM without its optimisation passes): backend compilation about halves, the full run
# from about 20 to about 13 minutes on 2 cores (DESIGN.md, "Compilation"). The programs
# give the default's results to rounding (test_xla_hazard.py); a test that compares two
# compiled programs bit for bit is marked `xla_default` and runs with XLA's default
# optimisation, as users run it. JAX_DISABLE_MOST_OPTIMIZATIONS=0 runs the whole suite so.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if "xla_cpu_enable_concurrency_optimized_scheduler" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

import seajax  # noqa: E402, F401
from seajax._xla import ON_VALUES, release_compiled_code  # noqa: E402
from tests.helpers import most_optimizations_disabled  # noqa: E402

# Python's cyclic garbage collector: a test process traces and compiles thousands of
# programs, and with the default thresholds a worker of a full run made about 55 full
# collections of its ever larger heap (JAX's caches of traced and compiled programs),
# 14-17 s of each worker's time (DESIGN.md, "The test suite's time"). The objects of the
# imports are frozen (never scanned again) and the collections made rarer;
# `release_compiled_code` (the fixture at the end of this file) still collects everything
# when it frees compiled programs. SEAJAX_TESTS_GC=0 keeps Python's defaults.
if os.environ.get("SEAJAX_TESTS_GC", "1").strip().lower() in ON_VALUES:
    gc.freeze()
    gc.set_threshold(50_000, 50, 50)

REDUCED_OPTIMISATION = os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"].strip().lower() in ON_VALUES
jax.config.update("jax_disable_most_optimizations", REDUCED_OPTIMISATION)


@pytest.fixture(autouse=True)
def _xla_default_where_marked(request, monkeypatch):
    """A test marked `xla_default` compiles with XLA's default optimisation (module doc),
    and so do the subprocesses it starts; programs compiled before are dropped first."""
    if not REDUCED_OPTIMISATION or request.node.get_closest_marker("xla_default") is None:
        yield
        return
    monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "0")
    with most_optimizations_disabled(False):
        yield


@pytest.fixture(autouse=True)
def _stay_under_the_map_cap():
    """Free compiled programs when a test process nears `vm.max_map_count` (`seajax._xla`).

    A worker of a full run compiles about 20,000 programs; without this it reaches the
    kernel's cap of memory mappings after some 15 minutes and dies of a segmentation
    fault inside XLA's compiler, in whatever test is running then.
    """
    yield
    release_compiled_code()


# The full suite runs on two xdist workers, a file each at a time (`--dist loadfile`),
# in collection order (`--no-loadscope-reorder`: xdist would otherwise start the files
# with the most tests first, which put the notebooks, 7 tests and a fifth of the run,
# near the end, and one worker ran alone for the last 83 s). These files took longest in
# a timed run (seconds of a worker, 2026-12-17, of about 1,420): started first, longest
# first, they do not leave one worker running alone at the end while the other is idle
# (with `test_tune_task.py`, 56 s, left in alphabetical order, the last file to start,
# one worker ran alone for the last 46 s).
LONGEST_FIRST = ("test_notebooks.py", "test_cli.py", "test_ident_identify.py", "test_sweep.py",
                 "test_stepper_task.py", "test_xla_hazard.py", "test_tune_task.py",
                 "test_riccati.py", "test_lqr_batched.py", "test_ident_neural_ss.py",
                 "test_linalg.py")
# 249, 134, 94, 81, 74, 57, 56, 45, 44, 41 and 37 s


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files in order
