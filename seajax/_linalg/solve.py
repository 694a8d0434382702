r"""Small dense solves and inverses, and the one `linsolve` choice of seajax.

Every solver of seajax takes `linsolve`, which names the kernel for its dense linear
systems, with one meaning everywhere:

| `linsolve` | kernel | pivoting | LAPACK | valid for |
|---|---|---|---|---|
| `"lapack"` | LU (`getrf`, two `trsm`) | partial | yes | any nonsingular matrix |
| `"gauss_jordan"` | `gauss_jordan` | partial | no | any nonsingular matrix |
| `"sweep"` | `batched.sweep_inverse` | none | no | symmetric quasi-definite (*) |
| `"auto"` | the measured choice (below) | ends pivoted | - | - |

(*) the batched CARE's sign iterates; `care`, `dare` and the Lyapunov solves refuse it.

`"auto"`: for one matrix, Gauss-Jordan up to `GJ_MAX` unknowns and LAPACK above
(`pick`); for the batched CARE, the sweep, and the designs it fails re-solved by the
pivoted single solver (`seajax.care_batched`). Measurements: DESIGN.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from . import config

__all__ = [
    "LINSOLVES",
    "check_linsolve",
    "check_square",
    "gauss_jordan",
    "pivots_to_permutation",
    "lu_inverse",
    "pick",
    "solve",
    "inv_logdet",
    "is_positive_definite",
    "solve_sym_operator",
]

LINSOLVES = ("auto", "lapack", "gauss_jordan", "sweep")


def check_linsolve(linsolve, allowed: tuple[str, ...] = LINSOLVES, *, where: str = "") -> str:
    """`ValueError` unless `linsolve` is one of `LINSOLVES` that `allowed` accepts."""
    if linsolve not in LINSOLVES:
        raise ValueError(f"`linsolve` must be one of {LINSOLVES}; got {linsolve!r}")
    if linsolve not in allowed:
        raise ValueError(
            f"`linsolve={linsolve!r}` is not available in {where or 'this solver'} (its "
            f"systems are not all symmetric quasi-definite); use one of {allowed}"
        )
    return linsolve


def check_square(M, name: str) -> Array:
    """`M` as an inexact array; `ValueError` naming `name` unless it is square 2-D."""
    M = jnp.asarray(M)
    if not jnp.issubdtype(M.dtype, jnp.inexact):
        M = M.astype(jnp.result_type(float))
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"`{name}` must be a square 2-D array; got shape {M.shape}")
    return M


def gauss_jordan(M: Array, rhs: Array) -> tuple[Array, Array]:
    r"""Solve `M X = rhs` by Gauss-Jordan elimination with partial pivoting, plain `jnp`.

    `M`: `(..., m, m)`, `rhs`: `(..., m, p)`. Returns `(X, log|det M|)`. A singular `M`
    gives non-finite entries (callers flag them). Each of the `m` eliminations is a few
    elementwise XLA operations over the whole batch.
    """
    m = M.shape[-1]
    dtype = jnp.result_type(M, rhs)
    aug = jnp.concatenate([M.astype(dtype), rhs.astype(dtype)], axis=-1)
    idx = jnp.arange(m)
    logdet = jnp.zeros(M.shape[:-2], dtype)
    for k in range(m):
        ek = idx == k  # (m,)
        col = aug[..., :, 0]
        score = jnp.where(idx >= k, jnp.abs(col), -1.0)
        p = jnp.argmax(score, axis=-1)
        onep = idx == p[..., None]  # (..., m)
        rowp = jnp.sum(jnp.where(onep[..., :, None], aug, 0.0), axis=-2)
        rowk = aug[..., k, :]
        # row swap and pivot-row normalisation by selection, not by adding differences:
        # `rowk + (rowp - rowk)` or `rowp - (piv - 1) rowp / piv` lose eps * |piv| relative
        # (1e-6 for a pivot of 1e10, as `R + B^T X B` of an ill-conditioned DARE)
        aug = jnp.where(onep[..., :, None], rowk[..., None, :], aug)
        piv = rowp[..., 0]
        logdet = logdet + jnp.log(jnp.abs(piv))
        row = rowp / piv[..., None]
        colk = jnp.where(ek, 0.0, aug[..., :, 0])
        aug = aug - colk[..., :, None] * row[..., None, :]
        aug = jnp.where(ek[:, None], row[..., None, :], aug)
        aug = aug[..., :, 1:]  # the pivot column is now e_k: drop it
    return aug, logdet


def pivots_to_permutation(pivots: Array, n: int) -> Array:
    """The row permutation of LAPACK `getrf` pivots, `(..., n)`, by `n` unrolled swaps.

    `jax.lax.linalg.lu` also returns it, but builds it in an XLA while loop on the CPU
    (about ten small kernels per row swap); unrolled, a small swarm's sign iteration
    runs about half as many kernels (an XLA-CPU layout: `config.plain_jnp`).
    """
    idx = jnp.arange(n, dtype=pivots.dtype)
    perm = jnp.broadcast_to(idx, pivots.shape[:-1] + (n,))
    for i in range(pivots.shape[-1]):
        p = pivots[..., i : i + 1]
        at_i = perm[..., i : i + 1]
        at_p = jnp.take_along_axis(perm, p, axis=-1)
        perm = jnp.where(idx == p, at_i, perm)
        perm = jnp.where(idx == i, at_p, perm)
    return perm


def lu_inverse(M: Array) -> tuple[Array, Array]:
    """Inverse and log|det| of `(..., n, n)` matrices: one LAPACK `getrf`, two `trsm`."""
    n = M.shape[-1]
    lu, piv, perm = jax.lax.linalg.lu(M)
    if not config.plain_jnp_enabled():
        perm = pivots_to_permutation(piv, n)  # `lu`'s own permutation is then dropped
    Pb = (perm[..., :, None] == jnp.arange(n)).astype(M.dtype)
    Y = jax.lax.linalg.triangular_solve(lu, Pb, left_side=True, lower=True, unit_diagonal=True)
    X = jax.lax.linalg.triangular_solve(lu, Y, left_side=True, lower=False)
    logdet = jnp.sum(jnp.log(jnp.abs(jnp.diagonal(lu, axis1=-2, axis2=-1))), axis=-1)
    return X, logdet


def pick(linsolve: str, n: int) -> str:
    """The kernel that `linsolve` names for one `n x n` system: `"auto"` resolved."""
    if linsolve == "auto":
        return "gauss_jordan" if n <= config.GJ_MAX else "lapack"
    return linsolve


def solve(M: Array, rhs: Array, linsolve: str) -> Array:
    """`M^-1 rhs` for `(..., m, m)` `M`, by the kernel `linsolve` names (`pick`)."""
    if pick(linsolve, M.shape[-1]) == "lapack":
        return jnp.linalg.solve(M, rhs)
    return gauss_jordan(M, rhs)[0]


def inv_logdet(M: Array, linsolve: str) -> tuple[Array, Array]:
    """`(M^-1, log|det M|)` for `(..., n, n)` `M`, by the kernel `linsolve` names."""
    if pick(linsolve, M.shape[-1]) == "lapack":
        return lu_inverse(M)
    eye = jnp.broadcast_to(jnp.eye(M.shape[-1], dtype=M.dtype), M.shape)
    return gauss_jordan(M, eye)


def is_positive_definite(R: Array) -> Array:
    """`True` iff the symmetric `R` is positive definite (Sylvester: unpivoted LU pivots > 0).

    `R` is `(m, m)` or particle-last `(m, m, P)` (then one flag per design).
    """
    m = R.shape[0]
    ok = jnp.ones(R.shape[2:], bool)
    for _ in range(m):
        piv = R[0, 0]
        ok = ok & (piv > 0)
        R = R[1:, 1:] - R[1:, 0][:, None] * R[0, 1:][None, :] / piv
    return ok


def solve_sym_operator(L: Array, E: Array, linsolve: str) -> Array:
    """Solve `L vec(X) = vec(E)` for symmetric `X`, given symmetric `E` and an operator `L`
    (row-major `vec`) that maps symmetric matrices to symmetric ones.

    Only the `n(n+1)/2` upper-triangle unknowns and equations are kept: a 15x15 instead of a
    25x25 solve for `n = 5`, about 4x fewer flops (the Newton and gradient steps' cost).
    """
    n = E.shape[-1]
    a, b = np.triu_indices(n)
    ab, ba = a * n + b, b * n + a
    offdiag = jnp.asarray((a != b).astype(float), L.dtype)
    Lr = (L[:, ab] + L[:, ba] * offdiag)[ab]
    v = solve(Lr, E[a, b][:, None], linsolve)[:, 0]
    k = np.zeros((n, n), dtype=int)
    k[a, b] = np.arange(a.size)
    k[b, a] = np.arange(a.size)
    return v[k]  # a gather (transposable), not a scatter
