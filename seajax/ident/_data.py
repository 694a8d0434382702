"""`IOData`: sampled input/output records, multi-experiment sets and time-ordered splits.

The loaders that build an `IOData` from a file are in `_loaders.py`.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["IOData", "split", "split_sizes", "min_record", "experiments", "merge", "float_array"]


def float_array(x) -> Array:
    """`x` as a JAX array of the default float dtype: the converter of the float array
    fields of every `seajax.ident` Module."""
    return jnp.asarray(x, dtype=jnp.result_type(float))


class IOData(eqx.Module):
    r"""One experiment: input samples `u[t]`, output samples `y[t]` at times `t * dt`.

    Several experiments (different lengths allowed) are a tuple of `IOData` with the same
    `dt`, inputs and outputs (see `merge`); every identifier in `seajax.ident` accepts one
    `IOData` or such a sequence, as MATLAB's multi-experiment `iddata` does.

    **Fields:**

    - `u`: inputs, shape `(times, n_u)`, in `input_units`.
    - `y`: outputs, shape `(times, n_y)`, in `output_units`.
    - `dt`: sample time, s (a Python float: it is metadata, not a tunable number).
    - `input_names`, `output_names`, `input_units`, `output_units`: tuples of str.
    - `source`: where the record came from (file name or generator), used in messages.
    """

    u: Float[Array, "times n_u"] = eqx.field(converter=float_array)
    y: Float[Array, "times n_y"] = eqx.field(converter=float_array)
    dt: float = eqx.field(static=True)
    input_names: tuple[str, ...] = eqx.field(static=True, default=())
    output_names: tuple[str, ...] = eqx.field(static=True, default=())
    input_units: tuple[str, ...] = eqx.field(static=True, default=())
    output_units: tuple[str, ...] = eqx.field(static=True, default=())
    source: str = eqx.field(static=True, default="")

    def __init__(
        self,
        u,
        y,
        dt: float,
        *,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        input_units: Sequence[str] | None = None,
        output_units: Sequence[str] | None = None,
        source: str = "",
    ):
        where = f"{source}: " if source else ""
        u = np.asarray(u, dtype=float)
        y = np.asarray(y, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        if y.ndim == 1:
            y = y[:, None]
        if u.ndim != 2 or y.ndim != 2:
            raise ValueError(f"{where}`u` and `y` must be 1-D or 2-D; got {u.shape} and {y.shape}")
        if u.shape[0] != y.shape[0]:
            raise ValueError(
                f"{where}`u` and `y` must have the same number of samples; got {u.shape[0]} "
                f"and {y.shape[0]}"
            )
        for arr, kind, names in ((u, "u", input_names), (y, "y", output_names)):
            bad = ~np.isfinite(arr)
            if bad.any():
                row, col = np.argwhere(bad)[0]
                label = (
                    names[col] if names is not None and len(names) > col else f"{kind}[:, {col}]"
                )
                raise ValueError(
                    f"{where}column {label!r} has a non-finite value ({arr[row, col]}) at row {row}"
                )
        if not (isinstance(dt, (int, float, np.floating)) and np.isfinite(dt) and dt > 0):
            raise ValueError(f"{where}`dt` must be a positive finite number of seconds; got {dt!r}")

        def _names(given, n, prefix, arg):
            if given is None:
                return tuple(f"{prefix}{i + 1}" for i in range(n))
            given = tuple(str(g) for g in given)
            if len(given) != n:
                raise ValueError(f"{where}`{arg}` must have {n} entries; got {len(given)}: {given}")
            return given

        self.u = u
        self.y = y
        self.dt = float(dt)
        self.input_names = _names(input_names, u.shape[1], "u", "input_names")
        self.output_names = _names(output_names, y.shape[1], "y", "output_names")
        self.input_units = _names(input_units or [""] * u.shape[1], u.shape[1], "", "input_units")
        self.output_units = _names(
            output_units or [""] * y.shape[1], y.shape[1], "", "output_units"
        )
        self.source = str(source)

    @property
    def n_samples(self) -> int:
        return int(self.u.shape[0])

    @property
    def n_u(self) -> int:
        return int(self.u.shape[1])

    @property
    def n_y(self) -> int:
        return int(self.y.shape[1])

    @property
    def t(self) -> Array:
        """Sample times `k * dt`, s, starting at 0."""
        return jnp.arange(self.n_samples) * self.dt

    def slice(self, start: int, stop: int) -> IOData:
        """Samples `start:stop` as a new `IOData` (same names, units, `dt`)."""
        return IOData(
            self.u[start:stop],
            self.y[start:stop],
            self.dt,
            input_names=self.input_names,
            output_names=self.output_names,
            input_units=self.input_units,
            output_units=self.output_units,
            source=f"{self.source}[{start}:{stop}]",
        )

    def decimate(self, factor: int) -> IOData:
        """Every `factor`-th sample, after a block average of `factor` samples (anti-alias)."""
        if not isinstance(factor, int) or factor < 1:
            raise ValueError(f"`factor` must be a positive int; got {factor!r}")
        n = (self.n_samples // factor) * factor
        u = np.asarray(self.u[:n]).reshape(-1, factor, self.n_u).mean(axis=1)
        y = np.asarray(self.y[:n]).reshape(-1, factor, self.n_y).mean(axis=1)
        return IOData(
            u,
            y,
            self.dt * factor,
            input_names=self.input_names,
            output_names=self.output_names,
            input_units=self.input_units,
            output_units=self.output_units,
            source=f"{self.source} decimated x{factor}",
        )


def experiments(data: IOData | Sequence[IOData]) -> tuple[IOData, ...]:
    """One `IOData` or a sequence of them -> a tuple, checked for equal `dt`, `n_u`, `n_y`."""
    if isinstance(data, IOData):
        return (data,)
    data = tuple(data)
    if not data or not all(isinstance(d, IOData) for d in data):
        raise ValueError(
            f"`data` must be an IOData or a non-empty sequence of IOData; got {type(data).__name__}"
        )
    first = data[0]
    for d in data[1:]:
        if d.n_u != first.n_u or d.n_y != first.n_y:
            raise ValueError(
                f"all experiments need the same (n_u, n_y); got {(first.n_u, first.n_y)} and "
                f"{(d.n_u, d.n_y)} ({d.source})"
            )
        if not np.isclose(d.dt, first.dt, rtol=1e-9):
            raise ValueError(f"all experiments need the same `dt`; got {first.dt} and {d.dt}")
    return data


def merge(*data: IOData) -> tuple[IOData, ...]:
    """Several experiments as one multi-experiment data set (a checked tuple)."""
    return experiments(data)


def split_sizes(n_samples: int, fractions: Sequence[float]) -> tuple[int, ...] | None:
    """Block lengths `split` gives a record of `n_samples` (None if a block has < 2)."""
    fr = np.asarray(fractions, dtype=float)
    edges = np.round(np.concatenate([[0.0], np.cumsum(fr)]) * n_samples).astype(int)
    edges[-1] = n_samples
    sizes = np.diff(edges)
    return None if np.any(sizes < 2) else tuple(int(v) for v in sizes)


def split(data: IOData, fractions: Sequence[float] = (0.7, 0.15, 0.15)) -> tuple[IOData, ...]:
    """Consecutive blocks in time order (default 70/15/15: estimation, validation, test).

    A random split of a time series leaks (neighbouring samples are nearly equal), so the
    blocks are contiguous; the paper's 70/15/15 (Table 4) is the default.
    """
    fr = np.asarray(fractions, dtype=float)
    if fr.ndim != 1 or fr.size < 2 or np.any(fr <= 0) or not np.isclose(fr.sum(), 1.0):
        raise ValueError(f"`fractions` must be >= 2 positive numbers summing to 1; got {fractions}")
    sizes = split_sizes(data.n_samples, fr)
    if sizes is None:
        raise ValueError(
            f"`fractions` {tuple(fractions)} leave a block of < 2 samples of {data.n_samples}"
        )
    edges = np.concatenate([[0], np.cumsum(sizes)])
    return tuple(data.slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]))


def min_record(fractions, tr_need: int, va_need: int, te_need: int | None) -> int | None:
    """The shortest record whose `split_sizes(n, fractions)` blocks hold at least
    `tr_need`, `va_need` and (unless `None`) `te_need` samples; `None` if none does."""
    for n in range(2, 10**7):
        sizes = split_sizes(n, fractions)
        if sizes is None:
            continue
        if sizes[0] < tr_need or sizes[1] < va_need:
            continue
        if te_need is not None and sizes[2] < te_need:
            continue
        return n
    return None
