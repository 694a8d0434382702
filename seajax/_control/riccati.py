r"""Continuous and discrete algebraic Riccati equations in pure JAX, with implicit gradients.

Forward solves use neither a Schur decomposition nor a nonsymmetric `eig` (JAX has neither
on GPU). Small dense algebra is chosen by measurement (`linsolve="auto"`): systems of up to
4 unknowns (`R^{-1}`, the PD test) use a hand-written Gauss-Jordan elimination with partial
pivoting in plain `jnp`; larger ones (the `2n x 2n` Hamiltonian inverse, the Kronecker
Lyapunov solve) use one LAPACK LU. On the 2-core CPU, 10,000 inverses of 10x10 took
32-42 ms by batched LU, 128 ms by vmapped Gauss-Jordan and 100-570 ms by a batch-last
Gauss-Jordan, and Gauss-Jordan also compiles slowly when unrolled for 25x25. The batched
LAPACK deadlock hazard of jaxlib 0.10 is handled by the XLA flag (`seajax/_xla.py`);
`linsolve="gauss_jordan"` gives a LAPACK-free solve.

- `care`: matrix sign function of the Hamiltonian with determinant scaling
  (Byers 1987; Kenney & Laub 1995), optional Newton-Kleinman polishing steps.
- `dare`: the structured doubling algorithm (Chu, Fan & Lin 2005), quadratically
  convergent, no inverse of `A` needed, optional Newton (Hewer 1971) polishing steps.
- Gradients: implicit differentiation through a `jax.custom_jvp`. Differentiating the
  residual $F(X, \theta) = 0$ gives one Lyapunov (CARE) or Stein (DARE) equation in the
  closed-loop matrix for the tangent $\dot X$; reverse mode transposes it into the one
  adjoint solve. The iteration is never unrolled.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._precision import warn_if_float32

__all__ = [
    "RiccatiSolution",
    "care",
    "dare",
    "solve_continuous_lyapunov",
    "solve_discrete_lyapunov",
    "riccati_failures",
]

# --------------------------------------------------------------------------------------
# small dense algebra in plain jnp (batched over any leading axes)
# --------------------------------------------------------------------------------------


def _gauss_jordan(M: Array, rhs: Array) -> tuple[Array, Array]:
    r"""Solve `M X = rhs` by Gauss-Jordan elimination with partial pivoting.

    `M`: `(..., m, m)`, `rhs`: `(..., m, p)`. Returns `(X, log|det M|)`. A singular `M`
    gives non-finite entries (callers flag them). Each of the `m` eliminations is a few
    elementwise XLA ops over the whole batch: for the `m <= 20` matrices of control
    design this is faster than batched LAPACK on a CPU and runs anywhere.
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


_GJ_MAX = 4  # "auto": Gauss-Jordan up to this size, LAPACK above (measured, see module doc)


def _solve(M: Array, rhs: Array, linsolve: str) -> Array:
    if linsolve == "lapack" or (linsolve == "auto" and M.shape[-1] > _GJ_MAX):
        return jnp.linalg.solve(M, rhs)
    return _gauss_jordan(M, rhs)[0]


def _lu_inv_logdet(M: Array) -> tuple[Array, Array]:
    """Inverse and log|det| from one LU factorisation (one LAPACK `getrf` + two `trsm`)."""
    n = M.shape[-1]
    lu, _, perm = jax.lax.linalg.lu(M)
    eye = jnp.eye(n, dtype=M.dtype)
    P = eye[perm]
    Y = jax.lax.linalg.triangular_solve(lu, P, left_side=True, lower=True, unit_diagonal=True)
    X = jax.lax.linalg.triangular_solve(lu, Y, left_side=True, lower=False)
    return X, jnp.sum(jnp.log(jnp.abs(jnp.diagonal(lu, axis1=-2, axis2=-1))), axis=-1)


def _inv_logdet(M: Array, linsolve: str) -> tuple[Array, Array]:
    if linsolve == "lapack" or (linsolve == "auto" and M.shape[-1] > _GJ_MAX):
        return _lu_inv_logdet(M)
    eye = jnp.broadcast_to(jnp.eye(M.shape[-1], dtype=M.dtype), M.shape)
    return _gauss_jordan(M, eye)


def _leading_minors_positive(R: Array) -> Array:
    """`True` iff the symmetric `R` is positive definite (Sylvester: unpivoted LU pivots > 0)."""
    m = R.shape[-1]
    ok = jnp.asarray(True)
    for _ in range(m):
        piv = R[0, 0]
        ok = ok & (piv > 0)
        R = R[1:, 1:] - jnp.outer(R[1:, 0], R[0, 1:]) / piv
    return ok


def _sym(M: Array) -> Array:
    return 0.5 * (M + M.T)


def _fro(M: Array) -> Array:
    return jnp.sqrt(jnp.sum(M * M))


# --------------------------------------------------------------------------------------
# Lyapunov and Stein equations (Kronecker form, exact for the small n of control design)
# --------------------------------------------------------------------------------------


def _lyap_op(Ac: Array) -> Array:
    """Matrix of `dX -> Ac^T dX + dX Ac` on row-major `vec(dX)`."""
    n = Ac.shape[0]
    eye = jnp.eye(n, dtype=Ac.dtype)
    return jnp.kron(Ac.T, eye) + jnp.kron(eye, Ac.T)


def _stein_op(Ac: Array) -> Array:
    """Matrix of `dX -> Ac^T dX Ac - dX` on row-major `vec(dX)`."""
    n = Ac.shape[0]
    return jnp.kron(Ac.T, Ac.T) - jnp.eye(n * n, dtype=Ac.dtype)


def _solve_sym_operator(L: Array, E: Array, linsolve: str) -> Array:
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
    v = _solve(Lr, E[a, b][:, None], linsolve)[:, 0]
    k = np.zeros((n, n), dtype=int)
    k[a, b] = np.arange(a.size)
    k[b, a] = np.arange(a.size)
    return v[k]  # a gather (transposable), not a scatter


def solve_continuous_lyapunov(
    a: Float[Array, "n_x n_x"], q: Float[Array, "n_x n_x"], *, linsolve: str = "auto"
) -> Float[Array, "n_x n_x"]:
    r"""Solve $A X + X A^T = Q$ (SciPy's `solve_continuous_lyapunov` form).

    Vectorised (Kronecker) solve of the $n^2$ linear equations: exact, differentiable,
    `vmap`-able, meant for the small `n` of control design (cost $O(n^6)$; fine to
    `n` of about 15). Unique when no two eigenvalues of `A` sum to zero (e.g. `A` Hurwitz).
    `linsolve`: `"auto"` (default: plain-jnp Gauss-Jordan up to 4 unknowns, LAPACK above),
    `"gauss_jordan"` or `"lapack"`.
    """
    a, q = _check_square(a, "a"), _check_square(q, "q")
    n = a.shape[0]
    if q.shape != (n, n):
        raise ValueError(f"`q` must have shape ({n}, {n}) like `a`; got {q.shape}")
    eye = jnp.eye(n, dtype=a.dtype)
    L = jnp.kron(a, eye) + jnp.kron(eye, a)
    return _solve(L, q.reshape(n * n, 1), _check_linsolve(linsolve)).reshape(n, n)


def solve_discrete_lyapunov(
    a: Float[Array, "n_x n_x"], q: Float[Array, "n_x n_x"], *, linsolve: str = "auto"
) -> Float[Array, "n_x n_x"]:
    r"""Solve $A X A^T - X + Q = 0$ (SciPy's `solve_discrete_lyapunov` form).

    Kronecker solve as in `solve_continuous_lyapunov`; unique when no product of two
    eigenvalues of `A` equals one (e.g. `A` Schur-stable).
    """
    a, q = _check_square(a, "a"), _check_square(q, "q")
    n = a.shape[0]
    if q.shape != (n, n):
        raise ValueError(f"`q` must have shape ({n}, {n}) like `a`; got {q.shape}")
    L = jnp.kron(a, a) - jnp.eye(n * n, dtype=a.dtype)
    return _solve(L, -q.reshape(n * n, 1), _check_linsolve(linsolve)).reshape(n, n)


# --------------------------------------------------------------------------------------
# result
# --------------------------------------------------------------------------------------


class RiccatiSolution(eqx.Module):
    r"""Solution of an algebraic Riccati equation, with its traced status.

    Every field is an array, so a batch of solutions (from `jax.vmap`) carries a leading
    axis on each.

    **Fields:**

    - `X`: the stabilising solution, `(n_x, n_x)`, symmetric (also `S`, python-control's name).
    - `K`: the optimal gain, `u = -K x`: $R^{-1}(B^T X + S^T)$ (CARE) or
      $(R + B^T X B)^{-1}(B^T X A + S^T)$ (DARE).
    - `converged`: the iteration met its tolerance within `max_iter`.
    - `residual`: relative Frobenius residual of the Riccati equation (see `care`/`dare`).
    - `stable`: the closed loop `A - B K` is stable (Hurwitz for CARE, Schur for DARE),
      certified without an eigen-decomposition (see `care`, `dare`).
    - `r_positive`: `R` (with the `B^T X B` term for DARE) is positive definite.
    - `iterations`: number of iterations run.
    """

    X: Float[Array, "n_x n_x"]
    K: Float[Array, "n_u n_x"]
    converged: Bool[Array, ""]
    residual: Float[Array, ""]
    stable: Bool[Array, ""]
    r_positive: Bool[Array, ""]
    iterations: Int[Array, ""]

    @property
    def S(self) -> Array:
        """python-control's name for the Riccati solution `X`."""
        return self.X

    @property
    def ok(self) -> Bool[Array, "..."]:
        """`converged & stable & r_positive` and all entries finite (per design in a batch)."""
        finite = jnp.all(jnp.isfinite(self.X), axis=(-2, -1)) & jnp.all(
            jnp.isfinite(self.K), axis=(-2, -1)
        )
        return self.converged & self.stable & self.r_positive & finite

    def check(self) -> RiccatiSolution:
        """Raise `RuntimeError` naming the failed designs of a (batched) solution; else return it.

        Call eagerly, outside `jit`; it reads the flags back to the host.
        """
        bad = riccati_failures(self)
        if bad.size:
            shown = ", ".join(str(tuple(int(i) for i in b)) for b in bad[:10])
            more = "" if bad.shape[0] <= 10 else f" (and {bad.shape[0] - 10} more)"
            raise RuntimeError(
                f"Riccati solve failed for {bad.shape[0]} design(s) at index {shown}{more}: "
                f"converged={np.asarray(self.converged)[tuple(bad[0])]}, "
                f"stable={np.asarray(self.stable)[tuple(bad[0])]}, "
                f"R positive definite={np.asarray(self.r_positive)[tuple(bad[0])]}, "
                f"residual={np.asarray(self.residual)[tuple(bad[0])]:.3g} for the first"
            )
        return self


def riccati_failures(sol: RiccatiSolution) -> np.ndarray:
    """Indices of the failed designs in a batched `RiccatiSolution`, `(n_failed, n_batch_axes)`.

    A design fails when it is not `ok` (not converged, closed loop not stable, `R` not
    positive definite, or non-finite entries). Eager: reads the flags to the host.
    """
    ok = np.asarray(sol.ok)
    return np.argwhere(~ok)


# --------------------------------------------------------------------------------------
# argument checks
# --------------------------------------------------------------------------------------


def _check_square(M, name):
    M = jnp.asarray(M)
    if not jnp.issubdtype(M.dtype, jnp.inexact):
        M = M.astype(jnp.result_type(float))
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"`{name}` must be a square 2-D array; got shape {M.shape}")
    return M


LINSOLVES = ("auto", "gauss_jordan", "lapack")


def _check_linsolve(linsolve):
    if linsolve not in LINSOLVES:
        raise ValueError(f"`linsolve` must be one of {LINSOLVES}; got {linsolve!r}")
    return linsolve


def _check_are_args(A, B, Q, R, S):
    A = _check_square(A, "A")
    n = A.shape[0]
    B = jnp.asarray(B, dtype=A.dtype)
    if B.ndim == 1 and n == B.shape[0]:
        B = B[:, None]
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"`B` must have shape (n_x, n_u) = ({n}, n_u); got {B.shape}")
    m = B.shape[1]
    Q = jnp.asarray(Q, dtype=A.dtype)
    if Q.shape != (n, n):
        raise ValueError(f"`Q` must have shape (n_x, n_x) = ({n}, {n}); got {Q.shape}")
    R = jnp.atleast_2d(jnp.asarray(R, dtype=A.dtype))
    if R.shape != (m, m):
        raise ValueError(f"`R` must have shape (n_u, n_u) = ({m}, {m}); got {R.shape}")
    if S is None:
        S = jnp.zeros((n, m), A.dtype)
    S = jnp.asarray(S, dtype=A.dtype)
    if S.shape != (n, m):
        raise ValueError(
            f"`S` (cross weight) must have shape (n_x, n_u) = ({n}, {m}); got {S.shape}"
        )
    return A, B, _sym(Q), _sym(R), S


def _is_traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in xs)


def _check_finite(**arrays) -> None:
    """Eager check: `ValueError` naming the first concrete argument with NaN or inf entries.

    Traced arguments (and `None`) are skipped: under `jit`/`vmap` a non-finite input is a
    traced status instead (`converged` and `ok` are `False`).
    """
    for name, M in arrays.items():
        if M is None or _is_traced(M):
            continue
        a = np.asarray(M)
        mask = ~np.isfinite(a)
        if mask.any():
            where = tuple(int(i) for i in np.unravel_index(np.argmax(mask), a.shape))
            raise ValueError(
                f"`{name}` has NaN or inf entries ({int(mask.sum())} of {a.size}, the first "
                f"{a[where]} at index {where}); got shape {a.shape}"
            )


def _all_finite(*arrays) -> Array:
    """Traced: all entries of all `arrays` are finite."""
    ok = jnp.asarray(True)
    for M in arrays:
        ok = ok & jnp.all(jnp.isfinite(M))
    return ok


def _is_int(x) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)


def _check_iteration_args(max_iter=1, newton_steps=0, tol=0.0, residual_tol=1.0) -> None:
    """`ValueError` naming a bad iteration setting (all static)."""
    if not _is_int(max_iter) or max_iter < 1:
        raise ValueError(f"`max_iter` must be a positive int; got {max_iter!r}")
    if not _is_int(newton_steps) or newton_steps < 0:
        raise ValueError(f"`newton_steps` must be a non-negative int; got {newton_steps!r}")
    if not isinstance(tol, int | float | np.integer | np.floating) or not tol >= 0:
        raise ValueError(f"`tol` must be a non-negative number; got {tol!r}")
    if not isinstance(residual_tol, int | float | np.integer | np.floating) or not residual_tol > 0:
        raise ValueError(f"`residual_tol` must be positive; got {residual_tol!r}")


# --------------------------------------------------------------------------------------
# CARE
# --------------------------------------------------------------------------------------


def _care_residual(X, A, B, Q, R, S, linsolve):
    XBS = X @ B + S
    return A.T @ X + X @ A - XBS @ _solve(R, XBS.T, linsolve) + Q


def _care_reduce(A, B, Q, R, S, linsolve):
    """Remove the cross term: `A - B R^-1 S^T`, `Q - S R^-1 S^T`, `G = B R^-1 B^T`."""
    RiBS = _solve(R, jnp.concatenate([B.T, S.T], axis=1), linsolve)
    n = A.shape[0]
    RiB, RiS = RiBS[:, :n], RiBS[:, n:]
    return A - B @ RiS, _sym(Q - S @ RiS), _sym(B @ RiB)


def _sign_care(A, B, Q, R, S, max_iter, tol, linsolve):
    """Sign-function solve; returns `(X, info)` with `info = [iterations, last change, stable]`."""
    n = A.shape[0]
    Ar, Qr, G = _care_reduce(A, B, Q, R, S, linsolve)
    H = jnp.block([[Ar, -G], [-Qr, -Ar.T]])
    nrm = lambda M: jnp.max(jnp.sum(jnp.abs(M), axis=0))  # noqa: E731  (1-norm)

    def body(state):
        Z, k, delta = state
        Zi, logdet = _inv_logdet(Z, linsolve)
        # determinant scaling while far from convergence, plain Newton near it
        mu = jnp.where(delta > 1e-2, jnp.exp(-logdet / (2 * n)), 1.0)
        mu = jnp.where(jnp.isfinite(mu) & (mu > 0), mu, 1.0)
        Zn = 0.5 * (mu * Z + Zi / mu)
        d = nrm(Zn - Z) / nrm(Zn)
        d = jnp.where(jnp.isfinite(d), d, jnp.inf)
        return Zn, k + 1, d

    def cond(state):
        _, k, delta = state
        return (k < max_iter) & (delta > tol) & jnp.isfinite(delta)

    init = (H, jnp.asarray(0), jnp.asarray(1.0, H.dtype))
    W, k, delta = jax.lax.while_loop(cond, body, init)
    # polish once more: quadratic convergence turns a change of tol into tol^2
    W, _, _ = body((W, k, jnp.asarray(0.0, H.dtype)))
    I = jnp.eye(n, dtype=H.dtype)
    W11, W12, W21, W22 = W[:n, :n], W[:n, n:], W[n:, :n], W[n:, n:]
    # [I; X] spans ker(W + I): [W12; W22 + I] X = -[W11 + I; W21], least squares by QR
    # (the normal equations square the conditioning: 1e-2 instead of 1e-9 relative
    # error on nearly uncontrollable pairs)
    Mls = jnp.concatenate([W12, W22 + I], axis=0)
    Nls = jnp.concatenate([W11 + I, W21], axis=0)
    Qm, Rm = jnp.linalg.qr(Mls, mode="reduced")
    X = _sym(-jax.lax.linalg.triangular_solve(Rm, Qm.T @ Nls, left_side=True, lower=False))
    stable = _sign_certificate(W, X)
    info = jnp.stack([k.astype(H.dtype), delta, stable.astype(H.dtype)])
    return X, info, W


def _sign_certificate(W, X):
    """`A - G X` is Hurwitz, read from the sign `W` of the Hamiltonian (no eigen-decomposition).

    n eigenvalues of H on each side (trace of the sign = #right - #left half plane) and
    [I; X] in the stable eigenspace => eig(A - G X) = stable eigenvalues of H.
    """
    n = X.shape[0]
    IX = jnp.concatenate([jnp.eye(n, dtype=X.dtype), X], axis=0)
    sub_res = _fro(W @ IX + IX) / _fro(IX)
    return (jnp.abs(jnp.trace(W)) < 0.5) & (sub_res < 1e-6)


def _lyapunov_certificate(Ac, discrete, linsolve):
    r"""`True` iff `Ac` is stable (Hurwitz, or Schur when `discrete`), by Lyapunov's theorem:
    $A_c^T P + P A_c = -I$ (or $A_c^T P A_c - P = -I$) has a positive definite solution.

    One symmetric Kronecker solve (the size of a Newton step's) and a leading-minors test.
    """
    n = Ac.shape[0]
    op = _stein_op(Ac) if discrete else _lyap_op(Ac)
    P = _solve_sym_operator(op, -jnp.eye(n, dtype=Ac.dtype), linsolve)
    finite = jnp.all(jnp.isfinite(P))
    P = jnp.where(finite, _sym(P), jnp.eye(n, dtype=P.dtype))
    return finite & _leading_minors_positive(P)


def _polished_stable(cheap, Ac, discrete, linsolve):
    """Stability of the returned closed loop `Ac` after polishing: the solver's own
    certificate `cheap` (evaluated for the returned `X`), else the Lyapunov test of `Ac`
    (a `lax.cond`: skipped where `cheap` holds, unless batched by `vmap`)."""
    return jax.lax.cond(
        cheap,
        lambda a: jnp.asarray(True),
        lambda a: _lyapunov_certificate(a, discrete, linsolve) & jnp.all(jnp.isfinite(a)),
        Ac,
    )


def _newton_kleinman(X, A, B, Q, R, S, steps, linsolve):
    for _ in range(steps):
        K = _solve(R, (X @ B + S).T, linsolve)
        Ac = A - B @ K
        res = _care_residual(X, A, B, Q, R, S, linsolve)
        dX = _solve_sym_operator(_lyap_op(Ac), -_sym(res), linsolve)
        Xn = _sym(X + dX)
        X = jnp.where(jnp.all(jnp.isfinite(Xn)), Xn, X)
    return X


@functools.partial(jax.custom_jvp, nondiff_argnums=(5, 6, 7, 8))
def _care_core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve):
    X, info, W = _sign_care(A, B, Q, R, S, max_iter, tol, linsolve)
    if newton_steps > 0:
        X = _newton_kleinman(X, A, B, Q, R, S, newton_steps, linsolve)
        # certify the returned (polished) X, not the sign iterate
        Ac = A - B @ _solve(R, (X @ B + S).T, linsolve)
        stable = _polished_stable(_sign_certificate(W, X), Ac, False, linsolve)
        info = info.at[2].set(stable.astype(info.dtype))
    return X, info


@_care_core.defjvp
def _care_core_jvp(max_iter, tol, newton_steps, linsolve, primals, tangents):
    A, B, Q, R, S = primals
    X, info = _care_core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve)
    # dF/dtheta . dtheta at fixed X, then solve Ac^T dX + dX Ac = -that
    _, C = jax.jvp(
        lambda a, b, q, r, s: _care_residual(X, a, b, q, r, s, linsolve), primals, tangents
    )
    K = _solve(R, (X @ B + S).T, linsolve)
    Ac = A - B @ K
    dX = _solve_sym_operator(_lyap_op(Ac), -_sym(C), linsolve)
    return (X, info), (dX, jnp.zeros_like(info))


def care(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    Q: Float[Array, "n_x n_x"],
    R: Float[Array, "n_u n_u"],
    S: Float[Array, "n_x n_u"] | None = None,
    *,
    max_iter: int = 60,
    tol: float = 1e-9,
    newton_steps: int = 1,
    residual_tol: float = 1e-8,
    linsolve: str = "auto",
    throw: bool = True,
) -> RiccatiSolution:
    r"""Stabilising solution of the continuous algebraic Riccati equation (SciPy's form).

    $$A^T X + X A - (X B + S) R^{-1} (B^T X + S^T) + Q = 0$$

    (paper Eq. 28 with `S = 0`). The cross term is removed first, then the matrix sign
    function of the Hamiltonian $H = [[A_r, -G], [-Q_r, -A_r^T]]$ is iterated with
    determinant scaling, $Z_{k+1} = \tfrac12(\mu_k Z_k + \mu_k^{-1} Z_k^{-1})$,
    $\mu_k = |\det Z_k|^{-1/2n}$ (scaling dropped once the change is below 1e-2), until
    the relative 1-norm change is below `tol` (a `lax.while_loop` with cap `max_iter`;
    about 8 iterations for the SEA), plus one more step. $X$ spans the stable eigenspace:
    $[W_{12}; W_{22}+I] X = -[W_{11}+I; W_{21}]$, solved by least squares (QR). `stable` is
    certified by `trace(sign H) = 0` (n eigenvalues each side) and $[I; X]$ lying in
    $\ker(\mathrm{sign} H + I)$ (then the eigenvalues of $A - BK$ are the stable ones of
    $H$). `newton_steps` Newton-Kleinman steps (one Lyapunov solve each, default 1) polish
    `X`: residuals about 1e-15 instead of 1e-10 (the sign function alone loses digits on
    nearly uncontrollable pairs); `newton_steps=0` is about 1.3-1.5x faster for large
    batches (residual <= 4e-11 over the PSO task's box). After polishing, `stable`
    describes the returned `X` and `K`: the subspace certificate for the polished `X`,
    else (where it fails) the Lyapunov test of the returned closed loop,
    $A_c^T P + P A_c = -I$ with $P \succ 0$. Gradients (`jax.grad`, `jax.jvp`, under
    `vmap`) by implicit differentiation.

    **Arguments:** `A` `(n, n)`, `B` `(n, m)`, `Q` `(n, n)` and `R` `(m, m)` (symmetric
    parts used), `S` `(n, m)` cross weight (python-control's `N`). Keyword-only:
    `max_iter`, `tol`, `newton_steps` (static); `residual_tol`: the relative residual
    below which `converged` holds; `linsolve`: `"auto"` (default), `"gauss_jordan"` (no
    LAPACK) or `"lapack"`; `throw`: raise on failure (static; when traced, via `eqx.error_if`; use
    `throw=False` under `vmap` and read the flags).

    **Returns:** a `RiccatiSolution`. `residual` is
    $\|F(X)\|_F / (\|Q\|_F + 2\|A^T X\|_F + \|X G X\|_F)$.

    **Raises:** `ValueError` for bad shapes or bad iteration settings (always); with
    `throw=True` and concrete arguments, `ValueError` for NaN or inf entries (naming the
    argument) or an `R` that is not positive definite, and `RuntimeError` naming the
    failed condition: `(A, B)` not stabilisable, `(A, Q)` not detectable (an unobservable
    mode on the imaginary axis), or no convergence. Traced (`jit`) with `throw=True`: the
    check is tied to every array of the result (`eqx.error_if`), so the failure raises at
    run time whichever output is used. With `throw=False` nothing is raised for values:
    a failed or non-finite design has `ok = False` (`converged = False` for non-finite
    inputs).
    """
    warn_if_float32("care")
    A, B, Q, R, S = _check_are_args(A, B, Q, R, S)
    linsolve = _check_linsolve(linsolve)
    _check_iteration_args(max_iter, newton_steps, tol, residual_tol)
    if throw:
        _check_finite(A=A, B=B, Q=Q, R=R, S=S)
        if not _is_traced(R):
            _check_r_numpy(np.asarray(R), "R")
    sol = _care_jit(
        A, B, Q, R, S, int(max_iter), float(tol), int(newton_steps), float(residual_tol), linsolve
    )
    return _maybe_throw(sol, throw, "care", (A, B, Q, R, S), max_iter)


@functools.partial(jax.jit, static_argnums=(5, 6, 7, 8, 9))
def _care_jit(A, B, Q, R, S, max_iter, tol, newton_steps, residual_tol, linsolve):
    r_pos = _leading_minors_positive(jax.lax.stop_gradient(R))
    X, info = _care_core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve)
    XBS = X @ B + S
    K = _solve(R, XBS.T, linsolve)
    res = A.T @ X + X @ A - XBS @ K + Q
    scale = _fro(Q) + 2 * _fro(A.T @ X) + _fro(XBS @ K)
    rel = jax.lax.stop_gradient(_fro(res) / jnp.where(scale > 0, scale, 1.0))
    finite = jnp.all(jnp.isfinite(X))
    # a non-finite input is never a converged solve, even where X came out finite
    inputs_finite = _all_finite(A, B, Q, R, S)
    converged = (info[1] <= max(tol, 1e-6)) & (rel <= residual_tol) & finite & inputs_finite
    return RiccatiSolution(
        X=X,
        K=K,
        converged=converged,
        residual=jnp.where(finite, rel, jnp.inf),
        stable=(info[2] > 0.5) & finite,
        r_positive=r_pos,
        iterations=info[0].astype(int),
    )


# --------------------------------------------------------------------------------------
# DARE
# --------------------------------------------------------------------------------------


def _dare_residual(X, A, B, Q, R, S, linsolve):
    M = B.T @ X @ A + S.T
    return A.T @ X @ A - X - M.T @ _solve(R + B.T @ X @ B, M, linsolve) + Q


def _sda_dare(A, B, Q, R, S, max_iter, tol, linsolve):
    n = A.shape[0]
    Ar, Hq, G = _care_reduce(A, B, Q, R, S, linsolve)
    I = jnp.eye(n, dtype=A.dtype)
    nrm = lambda M: jnp.max(jnp.sum(jnp.abs(M), axis=0))  # noqa: E731

    def body(state):
        Ak, Gk, Hk, k, _ = state
        W = I + Gk @ Hk
        V = _solve(W, jnp.concatenate([Ak, Gk], axis=1), linsolve)
        WiA, WiG = V[:, :n], V[:, n:]
        An = Ak @ WiA
        Gn = _sym(Gk + Ak @ WiG @ Ak.T)
        Hn = _sym(Hk + Ak.T @ Hk @ WiA)
        d = nrm(Hn - Hk) / jnp.maximum(nrm(Hn), jnp.finfo(A.dtype).tiny)
        d = jnp.where(jnp.isfinite(d), d, jnp.inf)
        return An, Gn, Hn, k + 1, d

    def cond(state):
        *_, k, delta = state
        return (k < max_iter) & (delta > tol) & jnp.isfinite(delta)

    init = (Ar, G, Hq, jnp.asarray(0), jnp.asarray(1.0, A.dtype))
    Ak, Gk, X, k, delta = jax.lax.while_loop(cond, body, init)
    # A_k ~ (A - B K)^(2^k): it vanishes iff the closed loop is Schur stable
    stable = nrm(Ak) <= 1e-6 * jnp.maximum(nrm(Ar), 1.0)
    info = jnp.stack([k.astype(A.dtype), delta, stable.astype(A.dtype)])
    return X, info


def _dare_gain(X, A, B, R, S, linsolve):
    return _solve(R + B.T @ X @ B, B.T @ X @ A + S.T, linsolve)


def _hewer(X, A, B, Q, R, S, steps, linsolve):
    r"""Newton steps on the DARE (Hewer 1971), the discrete Newton-Kleinman: with
    $K = K(X)$ and $A_c = A - BK$, solve the Stein equation $A_c^T \Delta A_c - \Delta = -F(X)$
    ($F$ the DARE residual, $\Delta \mapsto A_c^T\Delta A_c - \Delta$ its derivative) and
    take $X + \Delta$. A step is kept only where it is finite and does not increase
    $\|F\|_F$, so a solution already at the rounding floor is left as it is.
    """
    F = _dare_residual(X, A, B, Q, R, S, linsolve)
    for _ in range(steps):
        Ac = A - B @ _dare_gain(X, A, B, R, S, linsolve)
        dX = _solve_sym_operator(_stein_op(Ac), -_sym(F), linsolve)
        Xn = _sym(X + dX)
        Fn = _dare_residual(Xn, A, B, Q, R, S, linsolve)
        keep = jnp.all(jnp.isfinite(Xn)) & jnp.all(jnp.isfinite(Fn)) & (_fro(Fn) <= _fro(F))
        X, F = jnp.where(keep, Xn, X), jnp.where(keep, Fn, F)
    return X


@functools.partial(jax.custom_jvp, nondiff_argnums=(5, 6, 7, 8))
def _dare_core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve):
    X, info = _sda_dare(A, B, Q, R, S, max_iter, tol, linsolve)
    if newton_steps > 0:
        Xd = X
        X = _hewer(X, A, B, Q, R, S, newton_steps, linsolve)
        # certify the returned X: the doubling's certificate carries over where the
        # polish moved X by less than 1e-6 relative; else the Stein (Lyapunov) test of
        # the returned closed loop
        Ac = A - B @ _dare_gain(X, A, B, R, S, linsolve)
        moved = _fro(X - Xd) <= 1e-6 * _fro(X)
        stable = _polished_stable((info[2] > 0.5) & moved, Ac, True, linsolve)
        info = info.at[2].set(stable.astype(info.dtype))
    return X, info


@_dare_core.defjvp
def _dare_core_jvp(max_iter, tol, newton_steps, linsolve, primals, tangents):
    A, B, Q, R, S = primals
    X, info = _dare_core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve)
    _, C = jax.jvp(
        lambda a, b, q, r, s: _dare_residual(X, a, b, q, r, s, linsolve), primals, tangents
    )
    K = _solve(R + B.T @ X @ B, B.T @ X @ A + S.T, linsolve)
    Ac = A - B @ K
    dX = _solve_sym_operator(_stein_op(Ac), -_sym(C), linsolve)
    return (X, info), (dX, jnp.zeros_like(info))


def dare(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    Q: Float[Array, "n_x n_x"],
    R: Float[Array, "n_u n_u"],
    S: Float[Array, "n_x n_u"] | None = None,
    *,
    max_iter: int = 60,
    tol: float = 1e-13,
    newton_steps: int = 1,
    residual_tol: float = 1e-8,
    linsolve: str = "auto",
    throw: bool = True,
) -> RiccatiSolution:
    r"""Stabilising solution of the discrete algebraic Riccati equation (SciPy's form).

    $$A^T X A - X - (A^T X B + S)(R + B^T X B)^{-1}(B^T X A + S^T) + Q = 0$$

    Structured doubling (SDA) after removing the cross term: with $A_0 = A - BR^{-1}S^T$,
    $G_0 = BR^{-1}B^T$, $H_0 = Q - SR^{-1}S^T$ and $W_k = I + G_k H_k$,
    $A_{k+1} = A_k W_k^{-1} A_k$, $G_{k+1} = G_k + A_k W_k^{-1} G_k A_k^T$,
    $H_{k+1} = H_k + A_k^T H_k W_k^{-1} A_k \to X$, quadratically. $A_k$ behaves as
    $(A-BK)^{2^k}$, so `stable` is $\|A_k\|_1 \le 10^{-6}\max(1, \|A_0\|_1)$. Stops when
    the relative change of $H_k$ is below `tol` or after `max_iter` doublings. Then
    `newton_steps` (default 1) Newton steps (Hewer's iteration, one Stein equation in
    $A - BK$ each, kept only where they lower the residual) polish `X`, as the
    Newton-Kleinman step of `care`: the doubling alone leaves relative residuals of
    1e-8 to 3e-7 on problems with `R` far below `B^T X B` or weights over many decades
    (6e-10 at `cond(X)` = 7e9), one step about 1e-13 to 1e-17 (measured on the cases of
    `tests/test_riccati.py` and a random search; `newton_steps=0`: the doubling alone,
    as before). After polishing, `stable` describes the
    returned `X`: the doubling's certificate where the polish moved `X` by less than 1e-6
    relative, else the Lyapunov test $A_c^T P A_c - P = -I$, $P \succ 0$ of the returned
    closed loop. Gradients by implicit differentiation (one Stein equation in $A - BK$).

    Arguments, returns and errors as for `care` (with `R + B^T X B` in the gain);
    `residual` is $\|F(X)\|_F / (\|Q\|_F + \|X\|_F + \|A^T X A\|_F + \|M^T K\|_F)$.
    """
    warn_if_float32("dare")
    A, B, Q, R, S = _check_are_args(A, B, Q, R, S)
    linsolve = _check_linsolve(linsolve)
    _check_iteration_args(max_iter, newton_steps, tol, residual_tol)
    if throw:
        _check_finite(A=A, B=B, Q=Q, R=R, S=S)
        if not _is_traced(R):
            _check_r_numpy(np.asarray(R), "R")
    sol = _dare_jit(
        A, B, Q, R, S, int(max_iter), float(tol), int(newton_steps), float(residual_tol), linsolve
    )
    return _maybe_throw(sol, throw, "dare", (A, B, Q, R, S), max_iter)


@functools.partial(jax.jit, static_argnums=(5, 6, 7, 8, 9))
def _dare_jit(A, B, Q, R, S, max_iter, tol, newton_steps, residual_tol, linsolve):
    r_pos = _leading_minors_positive(jax.lax.stop_gradient(R))
    X, info = _dare_core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve)
    M = B.T @ X @ A + S.T
    K = _solve(R + B.T @ X @ B, M, linsolve)
    AXA = A.T @ X @ A
    res = AXA - X - M.T @ K + Q
    scale = _fro(Q) + _fro(X) + _fro(AXA) + _fro(M.T @ K)
    rel = jax.lax.stop_gradient(_fro(res) / jnp.where(scale > 0, scale, 1.0))
    finite = jnp.all(jnp.isfinite(X))
    # a non-finite input is never a converged solve, even where X came out finite
    inputs_finite = _all_finite(A, B, Q, R, S)
    converged = (info[1] <= max(tol, 1e-6)) & (rel <= residual_tol) & finite & inputs_finite
    return RiccatiSolution(
        X=X,
        K=K,
        converged=converged,
        residual=jnp.where(finite, rel, jnp.inf),
        stable=(info[2] > 0.5) & finite,
        r_positive=r_pos,
        iterations=info[0].astype(int),
    )


# --------------------------------------------------------------------------------------
# failure diagnosis
# --------------------------------------------------------------------------------------


def _check_r_numpy(R: np.ndarray, name: str) -> None:
    ev = np.linalg.eigvalsh(0.5 * (R + R.T))
    if not np.all(np.isfinite(ev)) or ev.min() <= 0:
        raise ValueError(
            f"`{name}` must be symmetric positive definite; got eigenvalues {np.round(ev, 12)}"
        )


def _maybe_throw(sol, throw, which, mats, max_iter):
    if not throw:
        return sol
    if _is_traced(sol.X, sol.converged):
        msg = (
            f"{which}: the Riccati solve failed (not converged, closed loop not stable, or R "
            "not positive definite). Call it eagerly for a diagnosis, or use throw=False "
            "and read the status flags."
        )
        # tie the check to every array of the result, so that a jitted function that
        # keeps only `K` (or anything derived from it) still raises
        return eqx.error_if(sol, ~sol.ok, msg)
    if np.asarray(sol.ok).all():
        return sol
    A, B, Q, R, S = (np.asarray(m, dtype=float) for m in mats)
    raise _diagnose(which, A, B, Q, R, S, sol, max_iter)


def _diagnose(which, A, B, Q, R, S, sol, max_iter) -> Exception:
    """Eager diagnosis of a failed solve (NumPy, CPU): which condition does not hold."""
    n = A.shape[0]
    Rinv = np.linalg.inv(R)
    Ar = A - B @ Rinv @ S.T
    Qr = Q - S @ Rinv @ S.T
    ev = np.linalg.eigvals(Ar)
    tol = 1e-8 * max(1.0, np.linalg.norm(Ar))
    unstable = (ev.real >= -tol) if which == "care" else (np.abs(ev) >= 1 - tol)
    marginal = (np.abs(ev.real) <= tol) if which == "care" else (np.abs(np.abs(ev) - 1) <= tol)
    for lam in ev[unstable]:
        M = np.concatenate([Ar - lam * np.eye(n), B], axis=1)
        if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.linalg.norm(M))) < n:
            return RuntimeError(
                f"{which}: (A, B) is not stabilisable: the mode at {lam:.6g} is "
                "uncontrollable (PBH rank test) and not stable, so no stabilising solution "
                "exists"
            )
    for lam in ev[marginal]:
        M = np.concatenate([Ar - lam * np.eye(n), Qr], axis=0)
        if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.linalg.norm(M))) < n:
            where = "imaginary axis" if which == "care" else "unit circle"
            return RuntimeError(
                f"{which}: (A, Q) is not detectable: the mode at {lam:.6g} on the {where} "
                "is not observed by Q (PBH rank test), so no stabilising solution exists"
            )
    return RuntimeError(
        f"{which}: no convergence to a stabilising solution within max_iter={max_iter} "
        f"(converged={bool(sol.converged)}, stable={bool(sol.stable)}, "
        f"relative residual={float(sol.residual):.3g}); the problem may be ill-conditioned"
    )
