"""What every `seajax` command shares: its two error types and the JAX set-up."""

from __future__ import annotations

import os


class UsageError(ValueError):
    """Bad command-line input; exit status 2."""


class SimulationError(RuntimeError):
    """A simulation that did not complete; exit status 1."""


def setup_jax() -> None:
    """Float64 and the XLA flag (set by importing seajax) before the backend starts."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    import jax

    from .. import _xla  # noqa: F401  (sets the XLA flag before the backend starts)

    jax.config.update("jax_enable_x64", True)  # seajax's entry points run in float64


def load_cfg(path):
    """The configuration of `--config FILE`, or the defaults."""
    from .._report.config import default_config, load_config

    return load_config(path) if path else default_config()
