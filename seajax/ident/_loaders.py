"""Loaders: an `IOData` from a CSV file, a NumPy `.npz` archive or a MATLAB `.mat` file,
and `write_csv`, the CSV that `load_csv` (and `seajax identify`) reads back.

Each reads named columns (`inputs`, `outputs`, and a `time` column or a sample time
`dt`) and raises `ValueError` naming the file, the column and the row (and, for CSV, the
file line) of whatever it cannot use; see `load_csv`.
"""

from __future__ import annotations

import csv
import difflib
import io
import os
from collections.abc import Sequence

import numpy as np
import scipy.io

from .._io import atomic_write_text
from ._data import IOData

__all__ = ["load_csv", "load_npz", "load_mat", "write_csv"]


def write_csv(data: IOData, path, *, time: str = "t") -> str:
    """Write `data` as CSV, atomically: a header row (`time`, the input names, the output
    names), then one row a sample, every number with 17 significant digits (the float64
    read back exactly). `load_csv(path, inputs=data.input_names, outputs=data.output_names,
    time=time)` returns the same record. Returns the path written."""
    if not isinstance(data, IOData):
        raise ValueError(f"`data` must be an IOData; got {type(data).__name__}")
    names = [time, *data.input_names, *data.output_names]
    if len(set(names)) != len(names):
        raise ValueError(f"column names must differ; got {names}")
    cols = np.column_stack([np.asarray(data.t), np.asarray(data.u), np.asarray(data.y)])
    lines = [",".join(names)] + [",".join(f"{v:.17g}" for v in row) for row in cols]
    atomic_write_text(os.fspath(path), "\n".join(lines) + "\n")
    return os.fspath(path)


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
