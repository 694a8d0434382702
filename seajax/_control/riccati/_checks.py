"""Argument checks, the shared driver of `care` and `dare`, and the eager failure diagnosis."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._linalg.solve import check_linsolve, check_square
from ..._precision import warn_if_float32
from ._solution import solve_jit, sym

# `care`/`dare` solve nonsymmetric systems: the sweep (symmetric quasi-definite only) is
# the batched CARE's alone
SINGLE_LINSOLVES = ("auto", "lapack", "gauss_jordan")


def solve_are(eq, A, B, Q, R, S, *, max_iter, tol, newton_steps, residual_tol, linsolve, throw):
    """`care`/`dare` (the `Equation` `eq`): checks, the jitted solve, `throw`."""
    which = eq.name
    warn_if_float32(which)
    A, B, Q, R, S = _check_are_args(A, B, Q, R, S)
    linsolve = check_linsolve(linsolve, SINGLE_LINSOLVES, where=which)
    _check_iteration_args(max_iter, newton_steps, tol, residual_tol)
    if throw:
        _check_finite(A=A, B=B, Q=Q, R=R, S=S)
        if not _is_traced(R):
            _check_r_numpy(np.asarray(R), "R")
    sol = solve_jit(
        eq, A, B, Q, R, S, int(max_iter), float(tol), int(newton_steps), float(residual_tol),
        linsolve,
    )  # fmt: skip
    return _maybe_throw(sol, throw, which, (A, B, Q, R, S), max_iter)


def _check_are_args(A, B, Q, R, S):
    A = check_square(A, "A")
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
    return A, B, sym(Q), sym(R), S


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
