r"""Particle-last kernels for many small matrices at once: `(rows, cols, P)` arrays.

At the sizes of LQR tuning (5-10 states, thousands of designs) the time of a batched
design goes into the count and memory traffic of small XLA kernels, not into flops. The
kernels here keep every matrix as `(rows, cols, batch)` (the batch in the vectorised,
contiguous axis), write products as unrolled sums over the inner index, and invert only
symmetric matrices, by the sweep operator. Plain `jnp` throughout (no LAPACK), except
`inverse(..., "lapack")`.

Two of them are laid out for XLA's CPU backend (DESIGN.md, "Speed on a CPU"): `bmm`'s
fenced products and `sweep_inverse`'s static in-place pivot writes. `config.plain_jnp`
turns both into the plain form (`einsum`; `jnp.where` on index masks), same arithmetic.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap
from jaxtyping import Array

from . import config
from .solve import gauss_jordan, lu_inverse

__all__ = ["bT", "beye", "bcast", "n_batch", "bmm", "sweep_inverse", "inverse"]


def bT(X: Array) -> Array:
    """Transpose of every matrix of a particle-last batch."""
    return jnp.swapaxes(X, 0, 1)


def beye(n: int, like: Array) -> Array:
    """`I_n` broadcast over the batch axes of `like`."""
    return jnp.broadcast_to(jnp.eye(n, dtype=like.dtype)[:, :, None], (n, n) + like.shape[2:])


def bcast(X, n_batch: int) -> Array:
    """`(r, c)` or `(r, c, P)` as `(r, c, n_batch)` (inexact dtype)."""
    X = jnp.asarray(X, dtype=jnp.result_type(float))
    if X.ndim == 2:
        X = X[:, :, None]
    return jnp.broadcast_to(X, X.shape[:2] + (n_batch,))


def n_batch(*xs) -> int:
    """The common trailing batch size of `(r, c[, P])` arguments (1 when none is batched)."""
    return max([jnp.shape(x)[2] if jnp.ndim(x) == 3 else 1 for x in xs])


def _unrolled_product(X, Y):
    """`(n, k, P) @ (k, m, P)` as `k` broadcast multiply-adds (one fused loop)."""
    Z = X[:, 0][:, None, :] * Y[0][None, :, :]
    for k in range(1, X.shape[1]):
        Z = Z + X[:, k][:, None, :] * Y[k][None, :, :]
    return Z


@custom_vmap
def _fenced_product(X, Y):
    # The product inside a `lax.cond` whose branches are the same: the conditional is a
    # fusion boundary that XLA keeps (a cond of identities, an `optimization_barrier`
    # or a one-trip loop are all simplified away before fusion), so each product is one
    # kernel of its own and a chain of them is never fused into a kernel that recomputes
    # its producers. The predicate only has to be opaque; either branch is right.
    return jax.lax.cond(jnp.isnan(X[0, 0, 0]), _unrolled_product, _unrolled_product, X, Y)


@_fenced_product.def_vmap
def _fenced_product_vmap(axis_size, in_batched, X, Y):
    # Under an outer `vmap` a batched predicate would turn the cond into a select of both
    # branches (fence lost): fold the vmapped axis into the particle axis instead.
    def fold(M, batched):
        M = M if batched else jnp.broadcast_to(M, (axis_size,) + M.shape)
        M = jnp.moveaxis(M, 0, -1)
        return M.reshape(M.shape[:2] + (-1,))

    Z = _fenced_product(fold(X, in_batched[0]), fold(Y, in_batched[1]))
    Z = Z.reshape(Z.shape[:2] + (X.shape[-1], axis_size))
    return jnp.moveaxis(Z, -1, 0), True


def bmm(X: Array, Y: Array) -> Array:
    r"""`(n, k, P) @ (k, m, P) -> (n, m, P)`, batched over the trailing particle axis.

    From `config.FENCED_FROM` designs on, `k` broadcast multiply-adds fenced into one
    kernel per product (`_fenced_product`, several times faster than the batched
    `dot_general` of `einsum` on a CPU: DESIGN.md); smaller batches, and the plain-`jnp`
    form (`config.plain_jnp`), use `einsum`. An operand with one design broadcasts.
    """
    P = max(X.shape[2], Y.shape[2])
    if P < config.FENCED_FROM or config.plain_jnp_enabled():
        return jnp.einsum("ikp,kjp->ijp", X, Y)
    X = jnp.broadcast_to(X, X.shape[:2] + (P,))
    Y = jnp.broadcast_to(Y, Y.shape[:2] + (P,))
    return _fenced_product(X, Y)


def _write_pivot_static(S, k, CD, Dinv):
    """Rows and columns `k..k+b` of the swept `S`: static in-place writes (XLA-CPU layout)."""
    blk = slice(k, k + CD.shape[1])
    return S.at[blk, :].set(bT(CD)).at[:, blk].set(CD).at[blk, blk].set(-Dinv)


def _write_pivot_masked(S, k, CD, Dinv):
    """The same writes as `_write_pivot_static`, as `jnp.where` on index masks (plain)."""
    idx = np.arange(S.shape[0])
    b = CD.shape[1]
    for j in range(b):
        at = idx == k + j
        S = jnp.where(at[:, None, None], CD[:, j][None, :], S)  # row k + j
        S = jnp.where(at[None, :, None], CD[:, j][:, None], S)  # column k + j
    for i in range(b):
        for j in range(b):
            at = (idx == k + i)[:, None, None] & (idx == k + j)[None, :, None]
            S = jnp.where(at, -Dinv[i, j], S)
    return S


def sweep_inverse(S: Array) -> tuple[Array, Array]:
    r"""Inverse and $\log|\det|$ of symmetric `S` `(n, n, P)` by the sweep operator.

    No pivoting: every pivot block of the successive Schur complements must be
    nonsingular, which holds for definite and quasi-definite matrices
    ($[[P, B^\top], [B, -N]]$, `P`, `N` positive definite, in that order). About $n^3$
    flops; the product of the pivot blocks' determinants is $\det S$.

    Pivots are taken two at a time (2x2 blocks, inverted with one reciprocal of their
    determinant; a last 1x1 block when `n` is odd): each is one rank-two update
    $S \leftarrow S - C D^{-1} C^\top$ and writes of the block's rows and columns (static
    in-place writes, or `jnp.where` masks in the plain form: DESIGN.md). The result is
    symmetrised (the rank-two update is symmetric only to rounding).
    """
    write = _write_pivot_masked if config.plain_jnp_enabled() else _write_pivot_static
    n = S.shape[0]
    logdet = jnp.zeros(S.shape[2:], S.dtype)
    for k in range(0, n, 2):
        b = min(2, n - k)
        if b == 1:
            det = S[k, k]
            Dinv = (1.0 / det)[None, None]
        else:
            a, c, d = S[k, k], S[k, k + 1], S[k + 1, k + 1]
            det = a * d - c * c
            idet = 1.0 / det
            Dinv = jnp.stack([jnp.stack([d * idet, -c * idet]), jnp.stack([-c * idet, a * idet])])
        C = S[:, k : k + b]  # (n, b, P)
        CD = C[:, 0:1] * Dinv[0:1]
        for j in range(1, b):
            CD = CD + C[:, j : j + 1] * Dinv[j : j + 1]  # C D^-1, (n, b, P)
        upd = CD[:, 0][:, None] * C[:, 0][None, :]
        for j in range(1, b):
            upd = upd + CD[:, j][:, None] * C[:, j][None, :]
        S = write(S - upd, k, CD, Dinv)
        logdet = logdet + jnp.log(jnp.abs(det))
    return -0.5 * (S + bT(S)), logdet


def inverse(S: Array, linsolve: str) -> tuple[Array, Array]:
    """Inverse and log|det| of `(n, n, P)` matrices by the named kernel (`solve.LINSOLVES`).

    `"sweep"`: `sweep_inverse` (symmetric quasi-definite `S`); `"lapack"`: one batched
    partially pivoted LU; `"gauss_jordan"`: pivoted Gauss-Jordan, plain `jnp`.
    """
    if linsolve == "sweep":
        return sweep_inverse(S)
    Sb = jnp.moveaxis(S, -1, 0)
    if linsolve == "lapack":
        Z, logdet = lu_inverse(Sb)
    else:
        Z, logdet = gauss_jordan(Sb, jnp.broadcast_to(jnp.eye(S.shape[0], dtype=S.dtype), Sb.shape))
    return jnp.moveaxis(Z, 0, -1), logdet
