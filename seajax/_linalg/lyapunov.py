r"""Lyapunov and Stein equations: Kronecker solves, the stability test, doubling sums.

- `solve_continuous_lyapunov`, `solve_discrete_lyapunov`: SciPy's forms, by one
  (Kronecker) linear solve, exact for the small `n` of control design.
- `lyap_op`, `stein_op` and `is_stable`: the operators $\Delta \mapsto A^\top\Delta +
  \Delta A$ and $A^\top\Delta A - \Delta$ (Newton steps, implicit gradients) and
  Lyapunov's stability test.
- `stein_sum`, `stein_quadratic`, `stein_quadratic_batched`: the finite Stein sum
  $\sum_{k<N} (F^\top)^k M F^k$ by log-depth doubling ($P_{2m} = P_m + G_m^\top P_m G_m$,
  $G_{2m} = G_m^2$): about $3\log_2 N$ products instead of `N` steps, exact for any `F`.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .batched import bmm, bT
from .solve import check_linsolve, check_square, is_positive_definite, solve, solve_sym_operator

__all__ = [
    "solve_continuous_lyapunov",
    "solve_discrete_lyapunov",
    "lyap_op",
    "stein_op",
    "is_stable",
    "stein_sum",
    "stein_quadratic",
    "stein_quadratic_batched",
]

_LYAPUNOV_LINSOLVES = ("auto", "lapack", "gauss_jordan")


def _check_pair(a, q):
    a, q = check_square(a, "a"), check_square(q, "q")
    n = a.shape[0]
    if q.shape != (n, n):
        raise ValueError(f"`q` must have shape ({n}, {n}) like `a`; got {q.shape}")
    return a, q, n


def solve_continuous_lyapunov(
    a: Float[Array, "n_x n_x"], q: Float[Array, "n_x n_x"], *, linsolve: str = "auto"
) -> Float[Array, "n_x n_x"]:
    r"""Solve $A X + X A^T = Q$ (SciPy's `solve_continuous_lyapunov` form).

    Vectorised (Kronecker) solve of the $n^2$ linear equations: exact, differentiable,
    `vmap`-able, meant for the small `n` of control design (cost $O(n^6)$; fine to
    `n` of about 15). Unique when no two eigenvalues of `A` sum to zero (e.g. `A` Hurwitz).
    `linsolve`: `"auto"` (default), `"gauss_jordan"` (no LAPACK) or `"lapack"`
    (`seajax._linalg.solve`).
    """
    a, q, n = _check_pair(a, q)
    linsolve = check_linsolve(linsolve, _LYAPUNOV_LINSOLVES, where="solve_continuous_lyapunov")
    eye = jnp.eye(n, dtype=a.dtype)
    L = jnp.kron(a, eye) + jnp.kron(eye, a)
    return solve(L, q.reshape(n * n, 1), linsolve).reshape(n, n)


def solve_discrete_lyapunov(
    a: Float[Array, "n_x n_x"], q: Float[Array, "n_x n_x"], *, linsolve: str = "auto"
) -> Float[Array, "n_x n_x"]:
    r"""Solve $A X A^T - X + Q = 0$ (SciPy's `solve_discrete_lyapunov` form).

    Kronecker solve as in `solve_continuous_lyapunov`; unique when no product of two
    eigenvalues of `A` equals one (e.g. `A` Schur-stable).
    """
    a, q, n = _check_pair(a, q)
    linsolve = check_linsolve(linsolve, _LYAPUNOV_LINSOLVES, where="solve_discrete_lyapunov")
    L = jnp.kron(a, a) - jnp.eye(n * n, dtype=a.dtype)
    return solve(L, -q.reshape(n * n, 1), linsolve).reshape(n, n)


def lyap_op(Ac: Array) -> Array:
    """Matrix of `dX -> Ac^T dX + dX Ac` on row-major `vec(dX)`."""
    n = Ac.shape[0]
    eye = jnp.eye(n, dtype=Ac.dtype)
    return jnp.kron(Ac.T, eye) + jnp.kron(eye, Ac.T)


def stein_op(Ac: Array) -> Array:
    """Matrix of `dX -> Ac^T dX Ac - dX` on row-major `vec(dX)`."""
    n = Ac.shape[0]
    return jnp.kron(Ac.T, Ac.T) - jnp.eye(n * n, dtype=Ac.dtype)


def is_stable(Ac: Array, *, discrete: bool, linsolve: str) -> Array:
    r"""`True` iff `Ac` is stable (Hurwitz, or Schur when `discrete`), by Lyapunov's theorem:
    $A_c^T P + P A_c = -I$ (or $A_c^T P A_c - P = -I$) has a positive definite solution.

    One symmetric Kronecker solve (the size of a Newton step's) and a leading-minors test.
    """
    n = Ac.shape[0]
    op = stein_op(Ac) if discrete else lyap_op(Ac)
    P = solve_sym_operator(op, -jnp.eye(n, dtype=Ac.dtype), linsolve)
    finite = jnp.all(jnp.isfinite(P))
    P = jnp.where(finite, 0.5 * (P + P.T), jnp.eye(n, dtype=P.dtype))
    return finite & is_positive_definite(P)


def _check_terms(n_terms):
    if not isinstance(n_terms, int) or n_terms < 0:
        raise ValueError(f"`n_terms` must be a non-negative int; got {n_terms!r}")


def _doubling(G, P, y, acc, n_terms, *, mm, tr, add_term, advance):
    """The doubling of the Stein sums: the terms at the set bits of `n_terms`, each from
    the block sum `P` of its length, offset by `y` (`F^offset`, or `F^offset z0`)."""
    m = n_terms
    while m:
        if m & 1:
            acc = add_term(acc, P, y)
            y = advance(G, y)
        m >>= 1
        if m:
            P = P + mm(mm(tr(G), P), G)  # only its symmetric part enters y' P y
            G = mm(G, G)
    return acc


def _matmul(X, Y):
    return X @ Y


def stein_sum(F: Float[Array, "n n"], M: Float[Array, "n n"], n_terms: int) -> Float[Array, "n n"]:
    r"""$\sum_{k=0}^{n-1} (F^\top)^k M F^k$ by doubling, about $3\log_2 n$ products.

    `n_terms` is a Python int (it fixes the unrolled graph). Exact in exact arithmetic
    for any `F` (no stability needed).
    """
    _check_terms(n_terms)
    return _doubling(
        F, M, jnp.eye(F.shape[0], dtype=F.dtype), jnp.zeros_like(M), n_terms,
        mm=_matmul, tr=jnp.transpose,
        add_term=lambda acc, P, T: acc + T.T @ P @ T, advance=_matmul,
    )  # fmt: skip


def stein_quadratic(F, M, z0, n_terms: int):
    r"""$z_0^\top\big(\sum_{k=0}^{n-1} (F^\top)^k M F^k\big) z_0 = \sum_k z_k^\top M z_k$.

    The doubling of `stein_sum`, with the block offsets applied to the vector `z0`
    (matrix-vector products) instead of the matrix: $\approx 3\log_2 n$ products.
    """
    _check_terms(n_terms)
    acc = jnp.zeros((), jnp.result_type(F, M, z0))
    return _doubling(
        F, M, z0, acc, n_terms, mm=_matmul, tr=jnp.transpose,
        add_term=lambda acc, P, y: acc + y @ P @ y, advance=_matmul,
    )  # fmt: skip


def stein_quadratic_batched(
    F: Float[Array, "n n P"], M: Float[Array, "n n P"], z0: Float[Array, "n P"], n_terms: int
) -> Float[Array, " P"]:
    """`stein_quadratic` of every design of a particle-last batch (`bmm` products)."""
    _check_terms(n_terms)
    acc = jnp.zeros(F.shape[2:], jnp.result_type(F, M, z0))
    return _doubling(
        F, M, z0[:, None], acc, n_terms, mm=bmm, tr=bT,
        add_term=lambda acc, P, y: acc + jnp.sum(y * bmm(P, y), axis=(0, 1)), advance=bmm,
    )  # fmt: skip
