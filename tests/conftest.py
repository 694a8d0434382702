"""Test set-up: float64 everywhere and the XLA scheduler flag before the backend starts.

seajax sets the flag itself on import (see `seajax/_xla.py`); it is set here too so that
tests that import JAX before seajax are covered.
"""

import os

_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if "xla_cpu_enable_concurrency_optimized_scheduler" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import seajax  # noqa: E402, F401
