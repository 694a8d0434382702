r"""Big sweeps: huge swarms, many seeds, bounded memory, several devices.

- `batched_fitness`: turn a fitness into a swarm fitness `(P, d) -> (P,)` that
  evaluates in chunks of `batch_size` (`lax.map`, so memory is bounded by one chunk)
  and, when several devices are present, splits the particle axis across them with
  `jax.shard_map` over a 1-D `jax.sharding.Mesh`. Pass it to `pso(..., vectorized=True)`.
- `evaluate_points`: one call for any number of points (10,000+ designs).
- `pso_sweep`: many independent swarms (seeds) in one compiled, vmapped call, chunked
  over seeds.

On one machine the devices are the CPU's host devices (set
`--xla_force_host_platform_device_count=N` in `XLA_FLAGS` before JAX starts; one XLA
CPU device keeps only about 1.5 cores busy on small kernels); on a cluster the same
code runs under `jax.distributed` with the mesh spanning all processes' devices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jax.sharding import Mesh, PartitionSpec
from jaxtyping import Array, Float, PRNGKeyArray

from .checks import check_callable, check_count, check_flag, check_key
from .options import PSOOptions, resolve_options
from .pso import PSOResult, pso
from .swarm import evaluate_swarm, pad_rows

__all__ = ["batched_fitness", "evaluate_points", "pso_sweep", "device_mesh"]


def device_mesh(devices=None, *, axis_name: str = "particles") -> Mesh:
    """A 1-D mesh over `devices` (default: all of `jax.devices()`), axis `axis_name`."""
    devs = np.asarray(jax.devices() if devices is None else devices)
    return Mesh(devs.reshape(-1), (axis_name,))


class batched_fitness(eqx.Module):
    r"""A swarm fitness `(n_particles, n_dims) -> (n_particles,)`, chunked and sharded.

    **Arguments:** `fitness` (one point -> scalar, or with `vectorized=True` a whole
    batch -> vector); `batch_size`: evaluate in chunks of this many particles per device
    (`None`: all at once); `mesh`: a 1-D `Mesh` to split the particle axis over (default:
    all devices when there are several, none otherwise).

    The particle count is padded to a multiple of the device count (padding rows repeat
    the last particle and are dropped), so any swarm size works. Results do not depend
    on the chunking or sharding.
    """

    fitness: Callable
    vectorized: bool = eqx.field(static=True, default=False)
    batch_size: int | None = eqx.field(static=True, default=None)
    mesh: Any = eqx.field(static=True, default=None)

    def __check_init__(self):
        check_callable("fitness", self.fitness)
        check_flag("vectorized", self.vectorized)
        check_count("batch_size", self.batch_size, allow_none=True)

    def __call__(self, X: Float[Array, "particles n_dims"]) -> Float[Array, " particles"]:
        X = jnp.asarray(X)
        if X.ndim != 2:
            raise ValueError(f"`X` must have shape (n_particles, n_dims); got {X.shape}")
        mesh = self.mesh
        if mesh is None and len(jax.devices()) > 1:
            mesh = device_mesh()
        local = lambda x: evaluate_swarm(  # noqa: E731
            self.fitness, x, vectorized=self.vectorized, batch_size=self.batch_size
        )
        if mesh is None or mesh.size == 1:
            return local(X)
        name = mesh.axis_names[0]
        f = jax.shard_map(
            local,
            mesh=mesh,
            in_specs=PartitionSpec(name),
            out_specs=PartitionSpec(name),
            check_vma=False,
        )
        return f(pad_rows(X, mesh.size))[: X.shape[0]]


@eqx.filter_jit
def _eval_points(f, X):
    return f(X)


def evaluate_points(
    fitness: Callable,
    X: Float[Array, "points n_dims"],
    *,
    vectorized: bool = False,
    batch_size: int | None = 2048,
    mesh: Mesh | None = None,
) -> Float[Array, " points"]:
    """Evaluate `fitness` at every row of `X` in one compiled call (chunked, sharded).

    See `batched_fitness` for the arguments. Non-finite values are returned as they are.
    """
    f = batched_fitness(fitness, vectorized=vectorized, batch_size=batch_size, mesh=mesh)
    return _eval_points(f, jnp.asarray(X, dtype=jnp.result_type(float)))


def pso_sweep(
    fitness: Callable,
    lower: Float[Array, " n_dims"],
    upper: Float[Array, " n_dims"],
    *,
    key: PRNGKeyArray,
    n_seeds: int,
    seed_batch_size: int | None = None,
    options: PSOOptions | None = None,
    args: Any = None,
    **option_keywords: Any,
) -> PSOResult:
    """`n_seeds` independent swarms in one compiled call: a `PSOResult` with a leading seed axis.

    Seed `i` uses `jax.random.split(key, n_seeds)[i]`, so its result equals
    `pso(..., key=split(key, n_seeds)[i])` with the same `options` and `args` (same
    arithmetic, batched). Seeds are vmapped in chunks of `seed_batch_size` (`lax.map`;
    `None`: all at once), bounding memory. `ok` has the seed axis too: `False` for a seed
    whose swarm saw no finite fitness.

    **Arguments:** as `pso` (`options`, or its fields as keywords; every seed starts from
    the same `init_position` if one is given), plus `n_seeds` and `seed_batch_size`.

    **Raises:** as `pso`; `ValueError` naming `n_seeds` or `seed_batch_size` unless a
    positive int (`seed_batch_size` may be `None`).
    """
    options = resolve_options(options, option_keywords, where="pso_sweep")
    check_key(key)
    check_count("n_seeds", n_seeds)
    check_count("seed_batch_size", seed_batch_size, allow_none=True)
    keys = jr.split(key, n_seeds)

    def one(k):
        return pso(fitness, lower, upper, key=k, options=options, args=args)

    return _sweep(one, keys, seed_batch_size)


@eqx.filter_jit
def _sweep(one, keys, seed_batch_size):
    return jax.lax.map(one, keys, batch_size=seed_batch_size or keys.shape[0])
