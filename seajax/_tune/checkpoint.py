r"""Checkpoints and progress reporting for long runs, losing no finished work.

A long run is cut into compiled chunks (`seajax.pso_resumable`: `pso_run` of `chunk`
iterations each; `seajax.refine_resumable`: the optimizer's loop state, optax state
included); between chunks the progress is reported and the state written to disk.
Running the chunks gives the same numbers, bit for bit, as one uninterrupted run, so a
resumed run equals a run that never stopped.

Checkpoints are `.npz` files of the state's array leaves (no pickle): `save_checkpoint`
writes them with `seajax._io.atomic_write_bytes` (a temporary file in the same folder,
renamed over the target), so a crash mid-write leaves the previous checkpoint intact.
`load_checkpoint` needs a template of the same structure (e.g. a fresh `pso_init`), as
orbax does.

A checkpoint also stores a record of the run that wrote it (`run=`, JSON: the key's
data, the box, every option that changes the trajectory); `pso_resumable` and
`refine_resumable` refuse, with a `ValueError` naming the file and each mismatching field
(old and new value), a checkpoint of another run. The fitness (cost) function is not
recorded: functions cannot be hashed reliably. A file that is empty, truncated, not an
`.npz` archive, fails its CRC, holds pickled (object) arrays or unexpected or missing
entries raises `CheckpointError` (a `ValueError`) naming the file; nothing is ever
unpickled. This module knows nothing of swarms or optimizers: the drivers (`pso.py`,
`refine.py`) build their run records and templates.
"""

from __future__ import annotations

import io
import json
import os
import re
import sys
import zipfile
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from .._io import atomic_write_bytes
from .checks import describe

__all__ = [
    "save_checkpoint",
    "load_checkpoint",
    "ProgressBar",
    "CheckpointError",
    "corrupt_checkpoint",
    "progress_reporter",
    "key_record",
]

_RUN = "run"  # the npz entry holding the run record (JSON, as uint8 bytes)
_LEAF = re.compile(r"^(leaf|key)_(\d+)$")
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # an archive with members / an empty one


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: corrupt, truncated, not a seajax checkpoint,
    holding pickled (object) data, or not matching the template's structure.

    A checkpoint of *another run* (valid file, other arguments) raises a plain
    `ValueError` instead: the file is fine, the call is not.
    """


def is_typed_key(x) -> bool:
    """Whether `x` is a typed JAX PRNG key array (`jax.random.key`), not a raw `uint32` one."""
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _jsonable(x):
    """A JSON value for a run-record entry: arrays become (nested) lists, keys their data."""
    if x is None or isinstance(x, bool | str):
        return x
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [_jsonable(v) for v in x]
    if is_typed_key(x):
        return {"typed_key": str(jr.key_impl(x)), "data": np.asarray(jr.key_data(x)).tolist()}
    if isinstance(x, np.bool_):
        return bool(x)
    return np.asarray(x).tolist()


def _canonical(run: Mapping) -> dict:
    """`run` as it reads back from the file (tuples -> lists, floats exact, keys sorted)."""
    return json.loads(json.dumps(_jsonable(run), sort_keys=True))


def save_checkpoint(
    path: str | os.PathLike, tree: Any, *, run: Mapping[str, Any] | None = None
) -> None:
    """Write the array leaves of `tree` to `path` (`.npz`, no pickle), atomically.

    `run`: an optional record of what defines the run (JSON-able values, arrays and PRNG
    keys allowed), stored with the arrays; `load_checkpoint(..., run=...)` refuses a file
    whose record differs. Object (pickled) leaves are refused with `ValueError`.
    """
    leaves = jax.tree_util.tree_leaves(tree)
    arrays = {}
    for i, leaf in enumerate(leaves):
        if is_typed_key(leaf):
            arrays[f"key_{i}"] = np.asarray(jr.key_data(leaf))
        else:
            a = np.asarray(leaf)
            if a.dtype.hasobject:
                raise ValueError(
                    f"leaf {i} of `tree` is an object array ({a.dtype}): it cannot be saved "
                    "without pickle, which checkpoints never use"
                )
            arrays[f"leaf_{i}"] = a
    if run is not None:
        text = json.dumps(_jsonable(run), sort_keys=True)
        arrays[_RUN] = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(os.fspath(path), buffer.getvalue())


def corrupt_checkpoint(path: str, why: str) -> CheckpointError:
    """The `CheckpointError` for a file at `path` that cannot be used, and why."""
    return CheckpointError(
        f"checkpoint `{path}` is corrupt or not a seajax checkpoint: {why}. Delete it (or "
        "pass another `checkpoint` path) to start afresh"
    )


def _read_npz(path: str) -> tuple[dict[str, np.ndarray], dict | None]:
    """All arrays of the file (read now, never with pickle) and its run record."""
    with open(path, "rb") as f:  # FileNotFoundError / PermissionError pass through
        head = f.read(4)
    if not head:
        raise corrupt_checkpoint(path, "the file is empty")
    if head not in _ZIP_MAGIC:  # never hand non-archives to np.load (its pickle path)
        raise corrupt_checkpoint(path, "it is not an .npz archive (truncated, or another format)")
    try:
        with zipfile.ZipFile(path) as z:  # CRC of every member: catches flipped bytes
            bad = z.testzip()
        if bad is not None:
            raise corrupt_checkpoint(path, f"member {bad!r} fails its CRC check")
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except CheckpointError:
        raise
    except Exception as e:  # noqa: BLE001 - zip, npy-header, CRC, EOF, ... errors
        text = str(e)
        if "pickle" in text.lower() or "object arrays" in text.lower():
            why = "it holds pickled (object) arrays, which are never loaded"
        else:
            why = f"{type(e).__name__}: {text}" if text else type(e).__name__
        raise corrupt_checkpoint(path, f"unreadable archive ({why})") from None
    run = None
    if _RUN in arrays:
        raw = arrays.pop(_RUN)
        try:
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise ValueError("not a byte string")
            run = json.loads(raw.tobytes().decode("utf-8"))
            if not isinstance(run, dict):
                raise ValueError("not a JSON object")
        except (ValueError, UnicodeDecodeError) as e:
            raise corrupt_checkpoint(path, f"its run record is unreadable ({e})") from None
    odd = sorted(n for n in arrays if not _LEAF.match(n))
    if odd:
        raise corrupt_checkpoint(path, f"unexpected entries {odd}")
    index = {int(_LEAF.match(n).group(2)): n for n in arrays}
    if len(index) != len(arrays):
        raise corrupt_checkpoint(path, "duplicate leaf numbers")
    missing = [f"leaf_{i}" for i in range(max(index, default=-1) + 1) if i not in index]
    if missing:
        raise corrupt_checkpoint(path, f"arrays {missing} are missing")
    return {index[i]: arrays[index[i]] for i in sorted(index)}, run


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 160 else r[:157] + "..."


def _same(a, b) -> bool:
    """Equality of run-record values, NaN equal to NaN (so a run always matches itself)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    if isinstance(a, bool) or isinstance(b, bool):  # False == 0 in Python
        return type(a) is type(b) and a == b
    return a == b


def _check_run(path: str, stored: dict | None, run: Mapping) -> None:
    want = _canonical(run)
    if stored is None:
        raise ValueError(
            f"checkpoint `{path}` has no record of the run that wrote it (written by "
            "`save_checkpoint` without `run=`, or by an older seajax), so it cannot be "
            "verified to belong to this run; delete it (or pass another `checkpoint` path) "
            "to start afresh"
        )
    fields = sorted(set(stored) | set(want))
    if not _same(stored.get("kind"), want.get("kind")):  # another kind of run altogether
        fields = ["kind"]
    diff = [
        f"{k}: checkpoint {_short(stored.get(k, '<absent>'))}, requested "
        f"{_short(want.get(k, '<absent>'))}"
        for k in fields
        if not _same(stored.get(k, "<absent>"), want.get(k, "<absent>"))
    ]
    if diff:
        raise ValueError(
            f"checkpoint `{path}` was written by another run; refusing to resume it. "
            f"Mismatching: {'; '.join(diff)}. Delete the file (or pass another "
            "`checkpoint` path) to start a new run"
        )


def load_checkpoint(
    path: str | os.PathLike, like: Any, *, run: Mapping[str, Any] | None = None
) -> Any:
    """Read a checkpoint written by `save_checkpoint` into the structure of `like`.

    Never unpickles. With `run` (a record as given to `save_checkpoint`), the file's
    record must equal it.

    **Raises:** `CheckpointError` (a `ValueError`) naming the file if it is empty,
    truncated, not an `.npz` archive, holds pickled (object) arrays, unexpected or
    missing entries, or leaves that do not match `like` in number, shape or dtype;
    `ValueError` naming the file and the mismatching fields (old and new values) if
    `run` differs from the file's record, or the file has none;
    `FileNotFoundError` if there is no file.
    """
    path = os.fspath(path)
    leaves, treedef = jax.tree_util.tree_flatten(like)
    arrays, stored = _read_npz(path)
    if run is not None:
        _check_run(path, stored, run)
    names = list(arrays)
    if len(names) != len(leaves):
        raise CheckpointError(
            f"checkpoint `{path}` has {len(names)} arrays; the template `like` has "
            f"{len(leaves)} leaves (a corrupt file, or a checkpoint of another structure)"
        )
    out = []
    for name, leaf in zip(names, leaves):
        a = arrays[name]
        if name.startswith("key_"):
            if not is_typed_key(leaf):
                raise CheckpointError(
                    f"checkpoint `{path}`: leaf {name} is a typed key; the template's is not"
                )
            ref = np.asarray(jr.key_data(leaf))
            if a.shape != ref.shape or a.dtype != ref.dtype:
                raise CheckpointError(
                    f"checkpoint `{path}` is corrupt: key {name} has shape {a.shape} and "
                    f"dtype {a.dtype}; the template expects {ref.shape} and {ref.dtype}"
                )
            out.append(jr.wrap_key_data(jnp.asarray(a), impl=jr.key_impl(leaf)))
            continue
        if is_typed_key(leaf):
            raise CheckpointError(
                f"checkpoint `{path}`: leaf {name} is a plain array; the template's is a typed key"
            )
        ref = np.asarray(leaf)
        if a.shape != ref.shape or a.dtype != ref.dtype:
            raise CheckpointError(
                f"checkpoint `{path}`: leaf {name} has shape {a.shape} and dtype {a.dtype}; "
                f"the template expects {ref.shape} and {ref.dtype}"
            )
        out.append(jnp.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, out)


class ProgressBar:
    """A one-line text progress bar on a stream (stderr by default): `done/total`, best value."""

    def __init__(self, total: int, *, stream=None, width: int = 30, label: str = "pso"):
        self.total, self.width, self.label = total, width, label
        self.stream = sys.stderr if stream is None else stream

    def __call__(self, done: int, best: float) -> None:
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(round(frac * self.width))
        self.stream.write(
            f"\r{self.label} [{bar:<{self.width}}] {done}/{self.total} best={best:.6g}"
        )
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def progress_reporter(
    progress: bool | Callable[[int, float], None], total: int, *, label: str
) -> Callable[[int, float], None] | None:
    """`progress=True`: a `ProgressBar` on stderr; a callable: itself; `False`: none."""
    if progress is True:
        return ProgressBar(total, label=label)
    if not progress:
        return None
    if not callable(progress):
        raise TypeError(
            f"`progress` must be True, False or a callable (done, best); got {describe(progress)}"
        )
    return progress


def key_record(key) -> dict:
    """A PRNG key as a run record holds it (typed or raw, its implementation and data)."""
    typed = is_typed_key(key)
    return {
        "typed": typed,
        "impl": str(jr.key_impl(key)) if typed else "raw",
        "data": np.asarray(jr.key_data(key) if typed else key).tolist(),
    }
