r"""The continuous algebraic Riccati equation: sign function, Newton polish, implicit gradients.

Forward solves use neither a Schur decomposition nor a nonsymmetric `eig` (JAX has
neither on GPU); the dense solves are the `linsolve` kernels of `seajax._linalg.solve`.
Gradients by implicit differentiation through a `jax.custom_jvp`: differentiating the
residual $F(X, \theta) = 0$ gives one Lyapunov equation in the closed-loop matrix for the
tangent $\dot X$; reverse mode transposes it into the one adjoint solve. The iteration
is never unrolled.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._linalg.lyapunov import lyap_op
from ..._linalg.solve import inv_logdet, solve, solve_sym_operator
from ._checks import solve_are
from ._solution import (
    RESIDUAL_TOL,
    SUBSPACE_TOL,
    Equation,
    RiccatiSolution,
    fro,
    implicit_jvp,
    polished_stable,
    sym,
)

__all__ = ["care", "reduce_cross_term"]


def _care_residual(X, A, B, Q, R, S, linsolve):
    XBS = X @ B + S
    return A.T @ X + X @ A - XBS @ solve(R, XBS.T, linsolve) + Q


def reduce_cross_term(A, B, Q, R, S, linsolve):
    """Remove the cross term: `A - B R^-1 S^T`, `Q - S R^-1 S^T`, `G = B R^-1 B^T`."""
    RiBS = solve(R, jnp.concatenate([B.T, S.T], axis=1), linsolve)
    n = A.shape[0]
    RiB, RiS = RiBS[:, :n], RiBS[:, n:]
    return A - B @ RiS, sym(Q - S @ RiS), sym(B @ RiB)


def _sign_care(A, B, Q, R, S, max_iter, tol, linsolve):
    """Sign-function solve; returns `(X, info)` with `info = [iterations, last change, stable]`."""
    n = A.shape[0]
    Ar, Qr, G = reduce_cross_term(A, B, Q, R, S, linsolve)
    H = jnp.block([[Ar, -G], [-Qr, -Ar.T]])
    nrm = lambda M: jnp.max(jnp.sum(jnp.abs(M), axis=0))  # noqa: E731  (1-norm)

    def body(state):
        Z, k, delta = state
        Zi, logdet = inv_logdet(Z, linsolve)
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
    X = sym(-jax.lax.linalg.triangular_solve(Rm, Qm.T @ Nls, left_side=True, lower=False))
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
    sub_res = fro(W @ IX + IX) / fro(IX)
    return (jnp.abs(jnp.trace(W)) < 0.5) & (sub_res < SUBSPACE_TOL)


def _newton_kleinman(X, A, B, Q, R, S, steps, linsolve):
    for _ in range(steps):
        Ac = A - B @ _care_gain(X, A, B, R, S, linsolve)
        res = _care_residual(X, A, B, Q, R, S, linsolve)
        dX = solve_sym_operator(lyap_op(Ac), -sym(res), linsolve)
        Xn = sym(X + dX)
        X = jnp.where(jnp.all(jnp.isfinite(Xn)), Xn, X)
    return X


@functools.partial(jax.custom_jvp, nondiff_argnums=(5, 6, 7, 8))
def _care_core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve):
    X, info, W = _sign_care(A, B, Q, R, S, max_iter, tol, linsolve)
    if newton_steps > 0:
        X = _newton_kleinman(X, A, B, Q, R, S, newton_steps, linsolve)
        # certify the returned (polished) X, not the sign iterate
        Ac = A - B @ _care_gain(X, A, B, R, S, linsolve)
        stable = polished_stable(_sign_certificate(W, X), Ac, False, linsolve)
        info = info.at[2].set(stable.astype(info.dtype))
    return X, info


def _care_gain(X, A, B, R, S, linsolve):
    return solve(R, (X @ B + S).T, linsolve)


def _care_closing(X, A, B, Q, R, S, linsolve):
    XBS = X @ B + S
    K = solve(R, XBS.T, linsolve)
    res = A.T @ X + X @ A - XBS @ K + Q
    return K, res, fro(Q) + 2 * fro(A.T @ X) + fro(XBS @ K)


CARE = Equation("care", False, _care_core, _care_residual, _care_gain, _care_closing)
_care_core.defjvp(lambda *args: implicit_jvp(CARE, args[:4], *args[4:]))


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
    residual_tol: float = RESIDUAL_TOL,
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
    nearly uncontrollable pairs); `newton_steps=0` is faster for large batches (DESIGN.md),
    with residuals <= 4e-11 over the PSO task's box. After polishing, `stable`
    describes the returned `X` and `K`: the subspace certificate for the polished `X`,
    else (where it fails) the Lyapunov test of the returned closed loop,
    $A_c^T P + P A_c = -I$ with $P \succ 0$. Gradients (`jax.grad`, `jax.jvp`, under
    `vmap`) by implicit differentiation.

    **Arguments:** `A` `(n, n)`, `B` `(n, m)`, `Q` `(n, n)` and `R` `(m, m)` (symmetric
    parts used), `S` `(n, m)` cross weight (python-control's `N`). Keyword-only:
    `max_iter`, `tol`, `newton_steps` (static); `residual_tol`: the relative residual
    below which `converged` holds; `linsolve`: `"auto"` (default), `"gauss_jordan"` (no
    LAPACK) or `"lapack"`, as everywhere in seajax (`seajax._linalg.solve`); `throw`:
    raise on failure (static; when traced, via `eqx.error_if`; use `throw=False` under
    `vmap` and read the flags).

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
    return solve_are(
        CARE, A, B, Q, R, S, max_iter=max_iter, tol=tol, newton_steps=newton_steps,
        residual_tol=residual_tol, linsolve=linsolve, throw=throw,
    )  # fmt: skip
