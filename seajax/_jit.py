"""One compiled program for a call outside `jit`; the function itself inside a trace.

An operation run outside `jit` compiles a small program of its own the first time a
process meets its shapes (a few milliseconds each), so an entry point written as a
sequence of `jnp` operations costs its first caller hundreds of them (DESIGN.md,
"Compilation"). `compiled_outside_jit(fun)` runs `fun` as one compiled program when no
argument is traced, and traces `fun` inline into the caller's program otherwise: inside
the user's own `jit`, `vmap` or `grad`, a nested `jit` of the closed-loop engine made the
vmapped stepper loop of the benchmarks (64 designs) run at 57 designs/s instead of 69-72
and compile in 4.9 s instead of 3.7 s (XLA-CPU, jaxlib 0.10.2).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import equinox as eqx
import jax

__all__ = ["compiled_outside_jit"]


def _traced(args, kwargs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs)))


def compiled_outside_jit(
    fun: Callable | None = None, *, static_argnames: Sequence[str] = (), filter: bool = False
):
    """Decorator: `jax.jit(fun, static_argnames=...)` (or `eqx.filter_jit(fun)` with
    `filter=True`: every non-array leaf static) for calls whose arguments hold no tracer,
    `fun` itself for calls made while tracing."""
    if fun is None:
        return functools.partial(
            compiled_outside_jit, static_argnames=static_argnames, filter=filter
        )
    jitted = eqx.filter_jit(fun) if filter else jax.jit(fun, static_argnames=static_argnames)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        return (fun if _traced(args, kwargs) else jitted)(*args, **kwargs)

    return call
