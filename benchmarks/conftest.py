"""Benchmark set-up: float64, the XLA scheduler flag, no persistent compilation cache, and
the device/dtype in every record."""

import os

_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if "xla_cpu_enable_concurrency_optimized_scheduler" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
os.environ.setdefault("MPLBACKEND", "Agg")
# compile times are part of what is measured: no persistent compilation cache, for this
# process and the subprocesses it starts (the cold-start benchmark sets its own)
os.environ.setdefault("SEAJAX_CACHE_DIR", "off")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import seajax  # noqa: E402, F401
