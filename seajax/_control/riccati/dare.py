r"""The discrete algebraic Riccati equation: structured doubling, Hewer polish, implicit gradients.

The structured doubling algorithm (Chu, Fan & Lin 2005) is quadratically convergent and
needs no inverse of `A`; Newton (Hewer 1971) steps polish it. Gradients by implicit
differentiation (one Stein equation in $A - BK$), as for `care`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._linalg.lyapunov import stein_op
from ..._linalg.solve import solve, solve_sym_operator
from ._checks import solve_are
from ._solution import (
    RESIDUAL_TOL,
    Equation,
    RiccatiSolution,
    fro,
    implicit_jvp,
    polished_stable,
    sym,
)
from .care import reduce_cross_term

__all__ = ["dare"]


def _dare_residual(X, A, B, Q, R, S, linsolve):
    M = B.T @ X @ A + S.T
    return A.T @ X @ A - X - M.T @ solve(R + B.T @ X @ B, M, linsolve) + Q


def _sda_dare(A, B, Q, R, S, max_iter, tol, linsolve):
    n = A.shape[0]
    Ar, Hq, G = reduce_cross_term(A, B, Q, R, S, linsolve)
    I = jnp.eye(n, dtype=A.dtype)
    nrm = lambda M: jnp.max(jnp.sum(jnp.abs(M), axis=0))  # noqa: E731

    def body(state):
        Ak, Gk, Hk, k, _ = state
        W = I + Gk @ Hk
        V = solve(W, jnp.concatenate([Ak, Gk], axis=1), linsolve)
        WiA, WiG = V[:, :n], V[:, n:]
        An = Ak @ WiA
        Gn = sym(Gk + Ak @ WiG @ Ak.T)
        Hn = sym(Hk + Ak.T @ Hk @ WiA)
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
    return solve(R + B.T @ X @ B, B.T @ X @ A + S.T, linsolve)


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
        dX = solve_sym_operator(stein_op(Ac), -sym(F), linsolve)
        Xn = sym(X + dX)
        Fn = _dare_residual(Xn, A, B, Q, R, S, linsolve)
        keep = jnp.all(jnp.isfinite(Xn)) & jnp.all(jnp.isfinite(Fn)) & (fro(Fn) <= fro(F))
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
        moved = fro(X - Xd) <= 1e-6 * fro(X)
        stable = polished_stable((info[2] > 0.5) & moved, Ac, True, linsolve)
        info = info.at[2].set(stable.astype(info.dtype))
    return X, info


def _dare_closing(X, A, B, Q, R, S, linsolve):
    M = B.T @ X @ A + S.T
    K = solve(R + B.T @ X @ B, M, linsolve)
    AXA = A.T @ X @ A
    res = AXA - X - M.T @ K + Q
    return K, res, fro(Q) + fro(X) + fro(AXA) + fro(M.T @ K)


DARE = Equation("dare", True, _dare_core, _dare_residual, _dare_gain, _dare_closing)
_dare_core.defjvp(lambda *args: implicit_jvp(DARE, args[:4], *args[4:]))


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
    residual_tol: float = RESIDUAL_TOL,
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
    return solve_are(
        DARE, A, B, Q, R, S, max_iter=max_iter, tol=tol, newton_steps=newton_steps,
        residual_tol=residual_tol, linsolve=linsolve, throw=throw,
    )  # fmt: skip
