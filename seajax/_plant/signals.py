"""Inputs as functions of time: sampled signals with a stated hold, and constants."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["SampledInput", "ConstantInput"]


def decreasing(name: str, ts, *, strict: bool) -> str | None:
    """The message for concrete times `ts` that are not finite or decrease (`strict`:
    that do not increase), else None."""
    t = np.asarray(ts)
    if not np.all(np.isfinite(t)):
        return f"`{name}` must be finite; got {t!r}"
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0 if strict else step < 0)
    if bad.size == 0:
        return None
    i = int(bad[0])
    rule, op = ("increasing", ">=") if strict else ("non-decreasing", ">")
    return (
        f"`{name}` must be {rule}; got {name}[{i}]={t[i].item()!r} {op} "
        f"{name}[{i + 1}]={t[i + 1].item()!r}"
    )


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
        # concrete sample times must not decrease (searchsorted/interp assume it); equal
        # times are allowed (a jump). Traced times cannot be read and pass through.
        if not isinstance(self.ts, jax.core.Tracer):
            problem = decreasing("ts", self.ts, strict=False)
            if problem:
                raise ValueError(problem)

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
