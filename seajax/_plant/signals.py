"""Inputs as functions of time: sampled signals with a stated hold, and constants."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["SampledInput", "ConstantInput"]


class SampledInput(eqx.Module):
    """Input samples `values[k]` at times `ts[k]` (s), held between samples.

    `hold="zoh"` keeps `values[k]` on `[ts[k], ts[k+1])`; `hold="foh"` interpolates
    linearly. Before `ts[0]` and after `ts[-1]` the end values are held. Callable as
    `u(t) -> (n_u,)`; a pytree, so it travels in diffrax's `args` and gradients reach
    `values`.
    """

    ts: Float[Array, " times"]
    values: Float[Array, "times n_u"]
    hold: str = eqx.field(static=True, default="zoh")

    def __check_init__(self):
        if self.hold not in ("zoh", "foh"):
            raise ValueError(f"`hold` must be 'zoh' or 'foh'; got {self.hold!r}")
        if self.values.ndim != 2 or self.ts.ndim != 1 or self.values.shape[0] != self.ts.shape[0]:
            raise ValueError(
                "`values` must have shape (len(ts), n_u); got values "
                f"{self.values.shape} for ts {self.ts.shape}"
            )

    def __call__(self, t) -> Float[Array, " n_u"]:
        ts, vs = self.ts, self.values
        if self.hold == "foh":
            return jnp.stack([jnp.interp(t, ts, vs[:, j]) for j in range(vs.shape[1])])
        i = jnp.clip(jnp.searchsorted(ts, t, side="right") - 1, 0, ts.shape[0] - 1)
        return vs[i]


class ConstantInput(eqx.Module):
    """A constant input vector `value` (units of the plant's inputs)."""

    value: Float[Array, " n_u"]

    def __call__(self, t) -> Float[Array, " n_u"]:
        return self.value
