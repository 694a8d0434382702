r"""Many LQR designs at once: `lqr_batched`, the batched CARE in chunks and over devices.

`jax.vmap(seajax.lqr)` works (and differentiates), but at the sizes of LQR tuning (5-10
states, thousands of designs) its time goes into the count and layout of small XLA
operations. `lqr_batched` solves the same CARE for a whole batch with the batched
strategy of the Riccati family, `seajax.care_batched`, in chunks of `batch_size` designs
(`lax.map`, so memory is bounded and the working set stays in cache), split across
devices with `jax.shard_map` when several are present (on one machine:
`XLA_FLAGS=--xla_force_host_platform_device_count=N` before JAX starts; one XLA CPU
device keeps only about 1.5 cores busy).

It is the forward solve only (no implicit gradients: use `seajax.lqr` under `vmap` to
differentiate), and it flags every design (`ok`, `converged`, `stable`, `residual`)
instead of raising inside the batch.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec
from jaxtyping import Array, Float

from .._linalg import config
from .._linalg.solve import check_linsolve
from .._precision import warn_if_float32
from .lqr import LQRDesign, augment_integral
from .riccati import RESIDUAL_TOL, RiccatiSolution, care_batched
from .riccati.batched import designs_per_chunk

__all__ = ["LQRBatch", "lqr_batched"]


class LQRBatch(LQRDesign):
    r"""Result of `lqr_batched`: a batch of `P` designs, batch axis first.

    **Fields:** `K` `(P, n_u, n_s)` gains (`u = -K s`), `S` `(P, n_s, n_s)` CARE
    solutions, `A_cl` `(P, n_s, n_s)` closed loops, `solution` (the `RiccatiSolution` of
    `care_batched`, a leading `P` on every field).

    **Properties** (`LQRDesign`, as `LQRResult`): `ok` `(P,)` (converged, stable, `R`
    positive definite, all finite: the same flag as `LQRResult.ok`), `converged`,
    `stable`, `residual` `(P,)` (relative CARE residual
    $\|A^\top S + S A - S B R^{-1} B^\top S + Q\|_F / (\|Q\|_F + 2\|SA\|_F + \|SGS\|_F)$),
    `iterations` `(P,)`, `E` `(P, n_s)` closed-loop eigenvalues (on access, eager).
    Unpacks and indexes as `(K, S, E)` like python-control.
    """

    K: Float[Array, "P n_u n_s"]
    S: Float[Array, "P n_s n_s"]
    A_cl: Float[Array, "P n_s n_s"]
    solution: RiccatiSolution


def _batch_size_of(x, name, ndim):
    s = jnp.shape(x)
    if len(s) == ndim:
        return None
    if len(s) == ndim + 1:
        return s[0]
    raise ValueError(f"`{name}` must have {ndim} or {ndim + 1} dimensions; got shape {s}")


def lqr_batched(
    A: Float[Array, "*P n_x n_x"],
    B: Float[Array, "*P n_x n_u"],
    Q: Float[Array, "*P n_s n_s"],
    R: Float[Array, "*P n_u n_u"],
    *,
    integral_action: Float[Array, "n_i n_x"] | None = None,
    batch_size: int | str | None = "auto",
    mesh: Mesh | None = None,
    max_iter: int = 40,
    residual_tol: float = RESIDUAL_TOL,
    linsolve: str = "auto",
    refine_tol: float | None = 1e-10,
) -> LQRBatch:
    r"""Continuous-time LQR for a batch of designs: $K_p = R_p^{-1} B_p^\top S_p$, `u = -K x`.

    Every argument may carry a leading batch axis `P` (the others broadcast): `A`
    `(P, n_x, n_x)` or `(n_x, n_x)`, `B` `(P, n_x, n_u)`, `Q` `(P, n_s, n_s)`, `R`
    `(P, n_u, n_u)`. `integral_action` `C` `(n_i, n_x)` (shared) augments every plant
    with $\dot\xi = C x$ as in `seajax.lqr` (`Q` then weighs `[x; xi]`). `Q` must be
    positive definite (the sign iteration's symmetric form needs it) and `R` positive
    definite.

    `batch_size`: designs per chunk and device; `"auto"` (default) the fewest equal
    chunks of at most `designs_per_chunk(n_s)` designs (81 for five states in float64),
    whose sign iteration XLA's CPU backend runs as one call (`seajax._linalg.config.
    SMALL_LOOP_BYTES`; measurements: DESIGN.md), and none under `config.FENCED_FROM`
    designs (a batch of 100 is one chunk); `None`: all at once. `mesh`: a 1-D
    `jax.sharding.Mesh` to split the batch over (default: all devices when there are
    several). Results do not depend on the chunking or sharding (each design's sign
    iteration is frozen once it converges), except that chunks of fewer than
    `config.FENCED_FROM` designs multiply with `einsum`, which differs in the last bit
    (up to about 1e-11 relative in `K` after the sign iteration).

    Same CARE as `seajax.care` (SciPy's form), solved by `seajax.care_batched` (its
    `max_iter`, `residual_tol`, `linsolve` and `refine_tol`): `S` agrees with SciPy to
    about 1e-11 relative over the PSO box of the benchmark task (tested). With
    `linsolve="auto"` (default) the unpivoted sweep, then the designs that are not `ok`,
    and the `ok` ones whose residual is above `refine_tol` (default 1e-10; `None`: off),
    re-solved by `seajax.care`, so every returned design meets it unless `seajax.care`
    cannot do better. Call it under `jax.jit` for repeated use.

    **Returns:** an `LQRBatch` (`K, S, E = lqr_batched(...)`, or `lqr_batched(...)[0]`).
    """
    warn_if_float32("lqr_batched")
    A = jnp.asarray(A)
    if not jnp.issubdtype(A.dtype, jnp.inexact):
        A = A.astype(jnp.result_type(float))
    dtype = A.dtype
    B, Q, R = (jnp.asarray(x, dtype) for x in (B, Q, R))
    sizes = {
        name: _batch_size_of(x, name, 2) for name, x in (("A", A), ("B", B), ("Q", Q), ("R", R))
    }
    batched = {k: v for k, v in sizes.items() if v is not None}
    for name, size in batched.items():
        if size == 0:
            shape = jnp.shape({"A": A, "B": B, "Q": Q, "R": R}[name])
            raise ValueError(
                f"`{name}` has 0 designs (shape {shape}): the batch is empty; lqr_batched "
                "needs at least one design"
            )
    if len(set(batched.values())) > 1:
        raise ValueError(f"batch sizes of the arguments differ: {batched}")
    n_batch = next(iter(batched.values()), 1)
    n = A.shape[-1]
    if A.shape[-2] != n:
        raise ValueError(f"`A` must be square; got shape {A.shape}")
    if B.shape[-2] != n:
        raise ValueError(f"`B` must have shape (..., n_x={n}, n_u); got {B.shape}")
    m = B.shape[-1]
    if integral_action is not None:
        C = jnp.asarray(integral_action, dtype)
        aug = jax.vmap(lambda a, b: augment_integral(a, b, C))
        A, B = aug(*(jnp.broadcast_to(x, (n_batch,) + x.shape[-2:]) for x in (A, B)))
        n = A.shape[-1]
    if Q.shape[-2:] != (n, n):
        what = " (augmented with the integrators)" if integral_action is not None else ""
        raise ValueError(f"`Q` must have shape (..., {n}, {n}){what}; got {Q.shape}")
    if R.shape[-2:] != (m, m):
        raise ValueError(f"`R` must have shape (..., {m}, {m}); got {R.shape}")
    if batch_size is not None and not (isinstance(batch_size, str) and batch_size == "auto"):
        if (
            not isinstance(batch_size, int | np.integer)
            or isinstance(batch_size, bool | np.bool_)
            or batch_size < 1
        ):
            raise ValueError(
                f"`batch_size` must be a positive int, 'auto' or None; got {batch_size!r}"
            )
        batch_size = int(batch_size)
    args = [jnp.broadcast_to(x, (n_batch,) + x.shape[-2:]) for x in (A, B, Q, R)]
    if mesh is None and len(jax.devices()) > 1:
        mesh = Mesh(np.asarray(jax.devices()), ("designs",))
    n_dev = 1 if mesh is None else mesh.size
    chunk = chunk_size(-(-n_batch // n_dev), batch_size, n, dtype)
    per = chunk * n_dev
    total = -(-n_batch // per) * per
    if total != n_batch:  # pad with copies of the last design, dropped at the end
        args = [jnp.concatenate([x, jnp.repeat(x[-1:], total - n_batch, axis=0)]) for x in args]
    linsolve = check_linsolve(linsolve)
    sol = _solve(
        *args, chunk=chunk, mesh=mesh, max_iter=max_iter, residual_tol=residual_tol,
        linsolve=linsolve, refine_tol=refine_tol,
    )  # fmt: skip
    sol = jax.tree.map(lambda x: x[:n_batch], sol)  # drop the padding
    A_cl = args[0][:n_batch] - jnp.einsum("pij,pjk->pik", args[1][:n_batch], sol.K)
    return LQRBatch(K=sol.K, S=sol.X, A_cl=A_cl, solution=sol)


def chunk_size(per_device: int, batch_size: int | str | None, n_s: int, dtype) -> int:
    """Designs per chunk for `per_device` designs on a device (`lqr_batched`'s `batch_size`)."""
    if batch_size is None:
        return per_device
    if batch_size == "auto":  # the fewest equal chunks, none under `config.FENCED_FROM`
        n_chunks = max(1, min(-(-per_device // designs_per_chunk(n_s, dtype)),
                              per_device // config.FENCED_FROM))  # fmt: skip
        return -(-per_device // n_chunks)
    return min(batch_size, per_device)


@eqx.filter_jit
def _solve(A, B, Q, R, *, chunk, mesh, max_iter, residual_tol, linsolve, refine_tol):
    def local(A, B, Q, R):
        def one(args):
            return care_batched(
                *args, max_iter=max_iter, residual_tol=residual_tol, linsolve=linsolve,
                refine_tol=refine_tol,
            )  # fmt: skip

        c = A.shape[0] // chunk
        shaped = [x.reshape((c, chunk) + x.shape[1:]) for x in (A, B, Q, R)]
        sol = jax.lax.map(one, shaped)
        return jax.tree.map(lambda y: y.reshape((c * chunk,) + y.shape[2:]), sol)

    if mesh is None or mesh.size == 1:
        return local(A, B, Q, R)
    spec = PartitionSpec(mesh.axis_names[0])
    return jax.shard_map(local, mesh=mesh, in_specs=(spec,) * 4, out_specs=spec, check_vma=False)(
        A, B, Q, R
    )
