"""`IOData`: sampled input/output records, the loaders (CSV, NPZ, MAT) and time-ordered splits."""

from __future__ import annotations

import csv
import difflib
import io
import os
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "IOData",
    "load_csv",
    "load_npz",
    "load_mat",
    "split",
    "split_sizes",
    "experiments",
    "merge",
]


def _f(x) -> Array:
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

    u: Float[Array, "times n_u"] = eqx.field(converter=_f)
    y: Float[Array, "times n_y"] = eqx.field(converter=_f)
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


# ----------------------------------------------------------------------------- loaders


def _check_names(
    available: Sequence[str],
    source: str,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | None,
    delimiter: str | None = None,
) -> None:
    """The requested column names: sequences, no repeats or overlaps, all present."""
    if isinstance(inputs, str) or isinstance(outputs, str):
        raise ValueError(
            f"`inputs` and `outputs` must be sequences of column names; got {inputs!r}, {outputs!r}"
        )
    if not inputs or not outputs:
        raise ValueError(
            f"`inputs` and `outputs` must name at least one column each; got {inputs}, {outputs}"
        )
    for arg, names in (("inputs", inputs), ("outputs", outputs)):
        for name in names:
            if not isinstance(name, str):
                raise ValueError(f"`{arg}` must hold column names (str); got {name!r}")
        dup = [n for i, n in enumerate(names) if n in list(names)[:i]]
        if dup:
            raise ValueError(f"{source}: column {dup[0]!r} is listed twice in `{arg}`")
    both = [n for n in inputs if n in outputs]
    if both:
        raise ValueError(
            f"{source}: column {both[0]!r} is both an input and an output (a model would "
            "just copy it)"
        )
    if time is not None:
        for arg, names in (("an input", inputs), ("an output", outputs)):
            if time in names:
                raise ValueError(f"{source}: column {time!r} is the time column and {arg}")
    avail = list(available)
    for name in list(inputs) + list(outputs) + ([time] if time is not None else []):
        if name in avail:
            continue
        msg = f"{source}: column {name!r} not found"
        folded = [a for a in avail if a.casefold() == name.casefold()]
        close = folded or difflib.get_close_matches(name, avail, n=1, cutoff=0.6)
        if close:
            msg += f"; did you mean {close[0]!r}? (available columns: {sorted(avail)})"
        else:
            msg += f"; available columns: {sorted(avail)}"
        if delimiter is not None and len(avail) == 1:
            for d in (";", "\t", ",", "|"):
                if d != delimiter and d in avail[0]:
                    msg += (
                        f" (the header is one column: the fields seem separated by {d!r}, "
                        f"pass delimiter={d!r})"
                    )
                    break
        raise ValueError(msg)


def _from_columns(
    columns: dict[str, np.ndarray],
    source: str,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | None,
    dt: float | None,
    input_units: Sequence[str] | None,
    output_units: Sequence[str] | None,
    lines: Sequence[int] | None = None,
) -> IOData:
    """Checked `IOData` from named columns; `lines`: file line of each row (CSV)."""
    _check_names(list(columns), source, inputs, outputs, time)

    def at(row: int) -> str:
        return f"row {row}" + (f" (line {lines[row]})" if lines is not None else "")

    wanted = list(inputs) + list(outputs) + ([time] if time is not None else [])
    vecs = {}
    n = None
    first = None
    for name in wanted:
        v = np.asarray(columns[name])
        if v.ndim == 2 and 1 in v.shape:
            v = v.reshape(-1)
        if v.ndim != 1:
            raise ValueError(f"{source}: column {name!r} must be a vector; got shape {v.shape}")
        if np.iscomplexobj(v):
            raise ValueError(
                f"{source}: column {name!r} is complex (dtype {v.dtype}); give real-valued "
                "columns (e.g. the real part or the magnitude)"
            )
        try:
            v = v.astype(float)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"{source}: column {name!r} is not numeric (dtype {v.dtype}: {err})"
            ) from None
        if n is None:
            n, first = v.size, name
        elif v.size != n:
            raise ValueError(
                f"{source}: column {name!r} has {v.size} samples but column {first!r} has {n}"
            )
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(
                f"{source}: column {name!r} has a non-finite value ({v[bad[0]]}) at {at(bad[0])}"
            )
        vecs[name] = v
    if n < 2:
        raise ValueError(f"{source}: need at least 2 samples; got {n}")
    if time is not None:
        d = np.diff(vecs[time])
        step = float(np.median(d))
        if not step > 0:
            raise ValueError(
                f"{source}: column {time!r} is not increasing (median step {step:.6g} s)"
            )
        off = np.flatnonzero(np.abs(d - step) > 1e-3 * step)
        if off.size:
            i = off[0]
            raise ValueError(
                f"{source}: column {time!r} is not uniformly sampled: step {d[i]:.6g} s at "
                f"{at(i + 1)}, median step {step:.6g} s"
            )
        if dt is not None and not np.isclose(dt, step, rtol=1e-3):
            raise ValueError(
                f"{source}: `dt`={dt} disagrees with column {time!r} (step {step:.6g} s)"
            )
        dt = step
    if dt is None:
        raise ValueError(f"{source}: give `dt` (s) or a `time` column; got neither")
    return IOData(
        np.stack([vecs[c] for c in inputs], axis=1),
        np.stack([vecs[c] for c in outputs], axis=1),
        dt,
        input_names=inputs,
        output_names=outputs,
        input_units=input_units,
        output_units=output_units,
        source=source,
    )


_HDF5 = b"\x89HDF\r\n\x1a\n"


def _binary_kind(head: bytes) -> str | None:
    """What a file that is not text looks like, from its first bytes (None: text)."""
    if head.startswith(b"PK\x03\x04"):
        return "it is a ZIP archive (an .npz file? use load_npz)"
    if head.startswith(b"\x93NUMPY"):
        return "it is a NumPy .npy file"
    if head.startswith(b"MATLAB"):
        return "it looks like a MATLAB .mat file (use load_mat)"
    if head.startswith(_HDF5) or head[512:520] == _HDF5:
        return "it is an HDF5 file"
    if head.startswith(b"\xd0\xcf\x11\xe0"):
        return "it is an OLE file (an old Excel .xls? export it as CSV)"
    nul = head.find(b"\x00")
    if nul >= 0:
        return f"it holds binary data (a NUL byte at offset {nul})"
    return None


def load_csv(
    path,
    *,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | None = None,
    dt: float | None = None,
    delimiter: str = ",",
    input_units: Sequence[str] | None = None,
    output_units: Sequence[str] | None = None,
    encoding: str = "utf-8",
) -> IOData:
    """Read a CSV file with a header row of column names.

    **Arguments:** `inputs`, `outputs`: column names; `time`: a time column (s), checked for
    uniform sampling, or `dt`: the sample time (s); one of the two is needed. `encoding`:
    the text encoding (UTF-8 by default; a UTF-8 byte-order mark, as Excel writes, is
    skipped, and a file with a UTF-16 byte-order mark is read as UTF-16).

    **Raises:** `ValueError` naming the file (and the column, the data row counted from
    0 and the file line counted from 1) for: a binary file or one that is not in
    `encoding`, an empty file, a duplicated header name, a row with the wrong number
    of fields, a missing column (with the available ones and a close match), a column
    named twice or as both input and output, an empty, non-numeric or non-finite value,
    non-uniform or non-increasing time, or no sampling given. A missing file raises
    `FileNotFoundError`.
    """
    source = os.fspath(path)
    with open(path, "rb") as fh:
        raw = fh.read()
    enc = encoding
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")) and encoding.lower().replace("_", "-") in (
        "utf-8",
        "utf8",
    ):
        enc = "utf-16"
    else:
        kind = _binary_kind(raw[:8192])
        if kind is not None:
            raise ValueError(f"{source}: not a text CSV: {kind}")
        if enc.lower().replace("_", "-") in ("utf-8", "utf8"):
            enc = "utf-8-sig"  # strips a byte-order mark
    try:
        text = raw.decode(enc)
    except LookupError:
        raise ValueError(f"`encoding` {encoding!r} is not a known text encoding") from None
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        name = "UTF-8" if enc == "utf-8-sig" else encoding
        raise ValueError(
            f"{source}: not {name} text: byte 0x{raw[err.start]:02x} at offset {err.start} "
            f"(line {line}) is not valid {name}; re-save the file as UTF-8 or pass "
            "`encoding=` (e.g. 'latin-1' or 'cp1252')"
        ) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    rows, lines = [], []
    try:
        for r in reader:
            if r and any(c.strip() for c in r):
                rows.append(r)
                lines.append(reader.line_num)
    except csv.Error as err:
        raise ValueError(f"{source}: not a valid CSV at line {reader.line_num}: {err}") from None
    if not rows:
        raise ValueError(f"{source}: empty file")
    header = [h.strip() for h in rows[0]]
    seen: dict[str, int] = {}
    for j, h in enumerate(header):
        if h and h in seen:
            raise ValueError(
                f"{source}: duplicated column name {h!r} in the header (fields {seen[h] + 1} "
                f"and {j + 1}); rename one of them"
            )
        seen.setdefault(h, j)
    _check_names([h for h in header if h], source, inputs, outputs, time, delimiter)
    data_rows, data_lines = rows[1:], lines[1:]
    for i, (r, ln) in enumerate(zip(data_rows, data_lines)):
        if len(r) != len(header):
            raise ValueError(
                f"{source}: row {i} (line {ln}) has {len(r)} fields but the header has "
                f"{len(header)}"
            )
    wanted = list(inputs) + list(outputs) + ([time] if time is not None else [])
    arrays: dict[str, np.ndarray] = {h: np.zeros(0) for h in header if h}
    for h in wanted:
        j = seen[h]
        vals = [r[j].strip() for r in data_rows]
        try:
            arrays[h] = np.array(vals, dtype=str).astype(float) if vals else np.zeros(0)
        except ValueError:
            for i, v in enumerate(vals):
                if not _is_float(v):
                    what = "an empty value" if v == "" else f"a non-numeric value {v!r}"
                    raise ValueError(
                        f"{source}: column {h!r} has {what} at row {i} (line {data_lines[i]})"
                    ) from None
            raise
    return _from_columns(
        arrays, source, inputs, outputs, time, dt, input_units, output_units, lines=data_lines
    )


def _is_float(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def load_npz(
    path,
    *,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | None = None,
    dt: float | None = None,
    input_units: Sequence[str] | None = None,
    output_units: Sequence[str] | None = None,
) -> IOData:
    """Read a NumPy `.npz` archive (one array per column; `allow_pickle=False`, so no code runs).

    Same arguments and checks as `load_csv`; also a `ValueError` for a file that is not
    an `.npz` archive (a text file, a single `.npy` array), object arrays (they need
    pickle) and complex columns.
    """
    source = os.fspath(path)
    with open(path, "rb") as fh:
        head = fh.read(1024)
    if head.startswith(b"\x93NUMPY"):
        raise ValueError(
            f"{source}: a single .npy array, not an .npz archive of named columns; save the "
            "columns with numpy.savez(path, u=..., y=...)"
        )
    if not head.startswith(b"PK"):
        kind = _binary_kind(head)
        what = kind if kind is not None else "it looks like text (a CSV? use load_csv)"
        raise ValueError(f"{source}: not a NumPy .npz archive: {what}")
    try:
        with np.load(path, allow_pickle=False) as z:
            cols = {k: z[k] for k in z.files}
    except ValueError as err:
        if "pickle" in str(err):
            raise ValueError(f"{source}: cannot read without pickle ({err})") from None
        raise ValueError(f"{source}: not a readable .npz archive ({err})") from None
    except Exception as err:  # a damaged ZIP: BadZipFile, EOFError, OSError, ...
        raise ValueError(
            f"{source}: not a readable .npz archive ({type(err).__name__}: {err})"
        ) from None
    return _from_columns(cols, source, inputs, outputs, time, dt, input_units, output_units)


def load_mat(
    path,
    *,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | None = None,
    dt: float | None = None,
    input_units: Sequence[str] | None = None,
    output_units: Sequence[str] | None = None,
) -> IOData:
    """Read a MATLAB `.mat` file (v4-v7.2, `scipy.io.loadmat`), one variable per column.

    Same arguments and checks as `load_csv`; `(N, 1)` and `(1, N)` variables are vectors.
    A v7.3 (HDF5) file, which scipy cannot read, or an unreadable file is a `ValueError`
    naming the file; so are complex and non-numeric variables.
    """
    import scipy.io

    source = os.fspath(path)
    with open(path, "rb") as fh:
        head = fh.read(1024)
    if b"MATLAB 7.3" in head[:116] or head.startswith(_HDF5) or head[512:520] == _HDF5:
        raise ValueError(
            f"{source}: a MATLAB v7.3 (HDF5) file, which scipy.io.loadmat cannot read; "
            "re-save it in MATLAB with save(file, ..., '-v7') or read it with h5py"
        )
    try:
        raw = scipy.io.loadmat(path)
    except Exception as err:  # scipy raises ValueError, TypeError, struct.error, ...
        raise ValueError(
            f"{source}: not a readable MATLAB file ({type(err).__name__}: {err})"
        ) from None
    cols = {k: v for k, v in raw.items() if not k.startswith("__")}
    return _from_columns(cols, source, inputs, outputs, time, dt, input_units, output_units)
