r"""A committee of identified models: the median of their free runs.

A simulation-error fit of a network has local minima, and its free run *outside* the
range of the estimation data varies with the start far more than inside it: the
validation block, which lies inside, cannot tell the starts that extrapolate well from
those that do not. On the cascaded tanks (DESIGN.md, "Identification") the one start
best on validation simulated the test block to 0.56-2.3 V over ten seeds; the median of
the seven best of nine on validation stayed within 0.63-0.84 V over fourteen. The
median, not the mean: one member that wanders off moves the mean but not the median.

`MedianEnsemble.predict` follows the protocol of the other models (`compare` scores it
with the same rule): each member estimates its own initial state from the record's first
`init_samples` samples, and the prediction is the sample-by-sample median of the
members' free runs (per output), leaving out a member whose run is undefined (NaN) at
that sample; where every member's is, so is the prediction.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from ._data import IOData
from ._statespace import horizon_label, initial_label

__all__ = ["MedianEnsemble"]


class MedianEnsemble(eqx.Module):
    """The median of the free runs of `members` (module doc).

    **Fields:** `members`, a tuple of models of the same data (same `dt`, inputs and
    outputs), each with the `predict` protocol of `StateSpaceModel`.
    """

    members: tuple

    def __check_init__(self):
        if not isinstance(self.members, tuple) or not self.members:
            raise ValueError(f"`members` must be a non-empty tuple of models; got {self.members!r}")
        dts = {float(m.dt) for m in self.members}
        if len(dts) != 1:
            raise ValueError(f"`members` must share one sample time; got {sorted(dts)}")

    @property
    def dt(self) -> float:
        return float(self.members[0].dt)

    def predict(self, data: IOData, *, horizon: int | None = None, x0="estimate",
                init_samples: int | None = None) -> Array:  # fmt: skip
        """The median over the members of `member.predict(data, horizon=..., x0=...,
        init_samples=...)` (times, n_y); `x0` is a rule (`"estimate"` or `"zero"`), applied
        to each member, since the members' states differ."""
        horizon_label(horizon)
        initial_label(x0)
        if not isinstance(x0, str):
            raise ValueError(
                "`x0` for a MedianEnsemble must be 'estimate' or 'zero' (each member has its "
                f"own state); got an array of shape {jnp.shape(x0)}"
            )
        runs = [m.predict(data, horizon=horizon, x0=x0, init_samples=init_samples)
                for m in self.members]  # fmt: skip
        return jnp.nanmedian(jnp.stack(runs), axis=0)  # a member undefined there is left out
