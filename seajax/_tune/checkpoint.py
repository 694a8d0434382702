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
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .pso import PSOResult, pso_init, pso_run

__all__ = ["save_checkpoint", "load_checkpoint", "pso_resumable", "ProgressBar"]


def _is_typed_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def save_checkpoint(path: str | os.PathLike, tree: Any) -> None:
    """Write the array leaves of `tree` to `path` (`.npz`, no pickle), atomically."""
    leaves = jax.tree_util.tree_leaves(tree)
    arrays = {}
    for i, leaf in enumerate(leaves):
        if _is_typed_key(leaf):
            arrays[f"key_{i}"] = np.asarray(jr.key_data(leaf))
        else:
            arrays[f"leaf_{i}"] = np.asarray(leaf)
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


def load_checkpoint(path: str | os.PathLike, like: Any) -> Any:
    """Read a checkpoint written by `save_checkpoint` into the structure of `like`.

    Raises `ValueError` if the file's leaves do not match `like` in number, shape or dtype.
    """
    leaves, treedef = jax.tree_util.tree_flatten(like)
    with np.load(os.fspath(path), allow_pickle=False) as data:
        names = sorted(data.files, key=lambda s: int(s.split("_")[1]))
        if len(names) != len(leaves):
            raise ValueError(
                f"checkpoint `{os.fspath(path)}` has {len(names)} arrays; the template `like` "
                f"has {len(leaves)} leaves"
            )
        out = []
        for name, leaf in zip(names, leaves):
            a = data[name]
            if name.startswith("key_"):
                if not _is_typed_key(leaf):
                    raise ValueError(
                        f"checkpoint leaf {name} is a typed key; the template's is not"
                    )
                out.append(jr.wrap_key_data(jnp.asarray(a), impl=jr.key_impl(leaf)))
                continue
            ref = np.asarray(leaf)
            if a.shape != ref.shape or a.dtype != ref.dtype:
                raise ValueError(
                    f"checkpoint leaf {name} has shape {a.shape} and dtype {a.dtype}; the "
                    f"template expects {ref.shape} and {ref.dtype}"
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

    **Arguments:** as `pso`, plus `chunk` (iterations per compiled chunk), `checkpoint`
    (a path or `None`), `progress` (`True` for a `ProgressBar` on stderr, or a callable
    `(iterations_done, best_fitness) -> None`), `stop_after` (stop, checkpointed, after
    this many iterations in total: simulates an interruption, or splits a run over
    sessions).

    **Returns:** a `PSOResult`; after `stop_after` it holds the partial run
    (`n_iterations < n_iters`, history NaN past it).
    """
    if not isinstance(chunk, int | np.integer) or chunk < 1:
        raise ValueError(f"`chunk` must be a positive int; got {chunk!r}")
    if not isinstance(n_iters, int | np.integer) or n_iters < 1:
        raise ValueError(f"`n_iters` must be a positive int; got {n_iters!r}")
    state = pso_init(lower, upper, key=key, n_particles=n_particles, velocity_clamp=velocity_clamp)
    history = jnp.full((n_iters,), jnp.nan, state.best_fitness.dtype)
    template = (state, history)
    if checkpoint is not None and os.path.exists(checkpoint):
        state, history = load_checkpoint(checkpoint, template)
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
            save_checkpoint(checkpoint, (state, history))
        if report is not None:
            report(done, float(state.best_fitness))
    return PSOResult(
        best_position=state.best_position,
        best_fitness=state.best_fitness,
        history=history,
        n_evaluations=state.n_evaluations,
        n_iterations=state.iteration,
        stopped_early=jnp.asarray(False),
        state=state,
    )
