"""Precision: seajax's numerics need float64; say so once, clearly, when JAX runs float32.

JAX computes in float32 unless `jax.config.update("jax_enable_x64", True)` was called.
The Riccati solvers, the exact closed-loop costs and the subspace identification lose
their accuracy there (an LQR cost of ~1e-5 s m^2 sits below float32's resolution of the
sums it comes from), and their failures then look like ill-conditioning. The entry points
that need float64 call `warn_if_float32`; the first call in a process warns, naming it.
"""

from __future__ import annotations

import warnings

import jax

__all__ = ["PrecisionWarning", "warn_if_float32"]


class PrecisionWarning(UserWarning):
    """seajax is running in float32, where its solvers are not accurate."""


_warned = False


def warn_if_float32(where: str) -> bool:
    """Warn once per process if JAX is in float32 mode; returns True if it is."""
    global _warned
    if jax.config.jax_enable_x64:
        return False
    if not _warned:
        _warned = True
        warnings.warn(
            f"seajax: `{where}` is running in float32 (JAX's default). seajax's solvers "
            "need float64: Riccati solutions, closed-loop costs and identified models lose "
            "their accuracy, and failures then look like ill-conditioning (an infinite PSO "
            "fitness, `lqr` reporting a badly conditioned problem). Call "
            '`jax.config.update("jax_enable_x64", True)` at the start of the program.',
            PrecisionWarning,
            stacklevel=3,
        )
    return True
