r"""Long runs: progress reporting, checkpoints and resume, losing no finished work.

A long swarm run is cut into compiled chunks (`pso_run` of `chunk` iterations each);
between chunks the progress is reported and the state written to disk. Running the
chunks gives the same numbers, bit for bit, as one uninterrupted `pso` call with the same
key, so a resumed run equals a run that never stopped. Gradient refinement does the same
(`seajax.refine_resumable`, `refine_lqr(checkpoint=...)`: the optimizer's loop state,
optax state included).

Checkpoints are `.npz` files of the state's array leaves (no pickle): `save_checkpoint`
writes to a temporary file in the same folder and `os.replace`s it over the target, so a
crash mid-write leaves the previous checkpoint intact. `load_checkpoint` needs a template
of the same structure (e.g. a fresh `pso_init`), as orbax does.

A checkpoint also stores a record of the run that wrote it (`run=`, JSON: the key's
data, the box, every option that changes the trajectory); `pso_resumable` and
`refine_resumable` refuse, with a `ValueError` naming the file and each mismatching field
(old and new value), a checkpoint of another run. The fitness (cost) function is not
recorded: functions cannot be hashed reliably. A file that is empty, truncated, not an
`.npz` archive, fails its CRC, holds pickled (object) arrays or unexpected or missing
entries raises `CheckpointError` (a `ValueError`) naming the file; nothing is ever
unpickled.
"""

from __future__ import annotations

import json
import os
import re
import sys
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .pso import (
    PSOResult,
    _check_count,
    _check_options,
    _check_run_options,
    pso_init,
    pso_run,
)

__all__ = [
    "save_checkpoint",
    "load_checkpoint",
    "pso_resumable",
    "ProgressBar",
    "CheckpointError",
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


def _is_typed_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _jsonable(x):
    """A JSON value for a run-record entry: arrays become (nested) lists, keys their data."""
    if x is None or isinstance(x, bool | str):
        return x
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [_jsonable(v) for v in x]
    if _is_typed_key(x):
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
        if _is_typed_key(leaf):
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
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _corrupt(path: str, why: str) -> CheckpointError:
    return CheckpointError(
        f"checkpoint `{path}` is corrupt or not a seajax checkpoint: {why}. Delete it (or "
        "pass another `checkpoint` path) to start afresh"
    )


def _read_npz(path: str) -> tuple[dict[str, np.ndarray], dict | None]:
    """All arrays of the file (read now, never with pickle) and its run record."""
    with open(path, "rb") as f:  # FileNotFoundError / PermissionError pass through
        head = f.read(4)
    if not head:
        raise _corrupt(path, "the file is empty")
    if head not in _ZIP_MAGIC:  # never hand non-archives to np.load (its pickle path)
        raise _corrupt(path, "it is not an .npz archive (truncated, or another format)")
    try:
        with zipfile.ZipFile(path) as z:  # CRC of every member: catches flipped bytes
            bad = z.testzip()
        if bad is not None:
            raise _corrupt(path, f"member {bad!r} fails its CRC check")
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
        raise _corrupt(path, f"unreadable archive ({why})") from None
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
            raise _corrupt(path, f"its run record is unreadable ({e})") from None
    odd = sorted(n for n in arrays if not _LEAF.match(n))
    if odd:
        raise _corrupt(path, f"unexpected entries {odd}")
    index = {int(_LEAF.match(n).group(2)): n for n in arrays}
    if len(index) != len(arrays):
        raise _corrupt(path, "duplicate leaf numbers")
    missing = [f"leaf_{i}" for i in range(max(index, default=-1) + 1) if i not in index]
    if missing:
        raise _corrupt(path, f"arrays {missing} are missing")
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
            if not _is_typed_key(leaf):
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
        if _is_typed_key(leaf):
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


def _pso_run_record(key, lower, upper, *, n_particles, n_iters, w, c1, c2, bounds,
                    velocity_clamp, vectorized) -> dict:  # fmt: skip
    """What defines a `pso_resumable` run (everything that changes its trajectory)."""
    typed = _is_typed_key(key)
    return {
        "kind": "pso_resumable",
        "format": 1,
        "key": {
            "typed": typed,
            "impl": str(jr.key_impl(key)) if typed else "raw",
            "data": np.asarray(jr.key_data(key) if typed else key).tolist(),
        },
        "n_dims": int(lower.shape[0]),
        "dtype": str(lower.dtype),
        "lower": lower,
        "upper": upper,
        "n_particles": int(n_particles),
        "n_iters": int(n_iters),
        "w": w,
        "c1": c1,
        "c2": c2,
        "bounds": bounds,
        "velocity_clamp": velocity_clamp,
        "vectorized": bool(vectorized),
    }


def pso_resumable(
    fitness: Callable,
    lower: Float[Array, " n_dims"],
    upper: Float[Array, " n_dims"],
    *,
    key: PRNGKeyArray,
    n_particles: int = 10,
    n_iters: int = 1000,
    chunk: int = 100,
    checkpoint: str | os.PathLike | None = None,
    progress: bool | Callable[[int, float], None] = False,
    stop_after: int | None = None,
    w: Any = 0.7,
    c1: Any = 1.5,
    c2: Any = 1.5,
    bounds: str = "periodic",
    velocity_clamp: tuple[Any, Any] | None = None,
    vectorized: bool = False,
    batch_size: int | None = None,
) -> PSOResult:
    """`pso` in chunks of `chunk` iterations, with progress and checkpoint/resume.

    If `checkpoint` names an existing file (from an earlier, interrupted call with the same
    arguments), the run resumes from it; after every chunk the state and the history so
    far are saved there. The result equals `pso(...)` with the same `key` bit for bit.

    The checkpoint records what defines the run: the key's data, the box (`lower`,
    `upper`, their dimension and dtype), `n_particles`, `n_iters`, `w`, `c1`, `c2`,
    `bounds`, `velocity_clamp` and `vectorized`. Resuming with any of them changed raises
    `ValueError` naming the file and each mismatching field with its old and new value
    (so a checkpoint of another run is never resumed by mistake). `chunk`, `batch_size`,
    `progress` and `stop_after` may change between sessions: they do not change the
    numbers. The `fitness` function itself is **not** recorded (a function cannot be
    hashed reliably: closures, jitted wrappers and bound methods of equal behaviour
    differ by identity): resuming with another fitness is not detected.

    **Arguments:** as `pso`, plus `chunk` (iterations per compiled chunk), `checkpoint`
    (a path or `None`), `progress` (`True` for a `ProgressBar` on stderr, or a callable
    `(iterations_done, best_fitness) -> None`), `stop_after` (a positive int: stop,
    checkpointed, after this many iterations in total: simulates an interruption, or
    splits a run over sessions).

    **Returns:** a `PSOResult`; after `stop_after` it holds the partial run
    (`n_iterations < n_iters`, history NaN past it).

    **Raises:** as `pso` for bad arguments; `ValueError` if the checkpoint belongs to
    another run (or records none); `CheckpointError` if it is corrupt or truncated.
    """
    _check_count("chunk", chunk)
    _check_count("n_iters", n_iters)
    _check_count("stop_after", stop_after, allow_none=True)
    _check_options(n_particles, bounds, velocity_clamp, 1)
    _check_run_options(
        fitness, w=w, c1=c1, c2=c2, w_schedule=None, tol=None, vectorized=vectorized,
        batch_size=batch_size,
    )  # fmt: skip
    state = pso_init(lower, upper, key=key, n_particles=n_particles, velocity_clamp=velocity_clamp)
    history = jnp.full((n_iters,), jnp.nan, state.best_fitness.dtype)
    template = (state, history)
    run = None
    if checkpoint is not None:
        run = _pso_run_record(
            key, state.lower, state.upper, n_particles=n_particles, n_iters=n_iters, w=w,
            c1=c1, c2=c2, bounds=bounds, velocity_clamp=velocity_clamp, vectorized=vectorized,
        )  # fmt: skip
        if os.path.exists(checkpoint):
            state, history = load_checkpoint(checkpoint, template, run=run)
            _check_resumed_state(os.fspath(checkpoint), state, template[0], n_iters)
    report = ProgressBar(n_iters) if progress is True else (progress or None)
    limit = n_iters if stop_after is None else min(n_iters, int(stop_after))
    opts = dict(
        w=w, c1=c1, c2=c2, bounds=bounds, velocity_clamp=velocity_clamp,
        vectorized=vectorized, batch_size=batch_size,
    )  # fmt: skip
    done = int(state.iteration)
    while done < limit:
        steps = min(chunk, limit - done)
        state, h, _ = pso_run(fitness, state, steps, **opts)
        history = jax.lax.dynamic_update_slice(history, h, (done,))
        done += steps
        if checkpoint is not None:
            save_checkpoint(checkpoint, (state, history), run=run)
        if report is not None:
            report(done, float(state.best_fitness))
    return PSOResult(
        best_position=state.best_position,
        best_fitness=state.best_fitness,
        history=history,
        n_evaluations=state.n_evaluations,
        n_iterations=state.iteration,
        stopped_early=jnp.asarray(False),
        ok=jnp.isfinite(state.best_fitness),
        state=state,
    )


def _check_resumed_state(path: str, state, fresh, n_iters: int) -> None:
    """A loaded swarm consistent with its run record (else the file was altered)."""
    it, nev = int(state.iteration), int(state.n_evaluations)
    n_particles = fresh.position.shape[0]
    problems = []
    if not 0 <= it <= n_iters:
        problems.append(f"iteration {it} outside [0, n_iters={n_iters}]")
    if nev != it * n_particles:
        problems.append(f"n_evaluations {nev} != iteration {it} x {n_particles} particles")
    if not (np.array_equal(state.lower, fresh.lower) and np.array_equal(state.upper, fresh.upper)):
        problems.append("its stored box differs from its run record")
    if problems:
        raise _corrupt(path, "inconsistent swarm state: " + "; ".join(problems))
