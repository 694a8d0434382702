r"""`RiccatiSolution`, the one result type of the Riccati family, and its status rule."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..._linalg.lyapunov import is_stable, lyap_op, stein_op
from ..._linalg.solve import is_positive_definite, solve_sym_operator

__all__ = ["RiccatiSolution", "riccati_failures", "RESIDUAL_TOL", "SUBSPACE_TOL"]

RESIDUAL_TOL = 1e-8
"""Default `residual_tol` of every solver of the family: the relative residual above which
a design is not `converged` (a backward-stable solve of a well-posed problem is far below)."""

SUBSPACE_TOL = 1e-6
"""The sign-function certificate of `stable`: $[I; X]$ lies in $\\ker(\\mathrm{sign} H + I)$
to this relative Frobenius residual."""


class RiccatiSolution(eqx.Module):
    r"""Solution of an algebraic Riccati equation, with its traced status.

    The result of `care`, `dare` and `care_batched`, with one meaning of every flag.
    Every field is an array, so a batch of solutions (`care_batched`, or `jax.vmap` of
    `care`/`dare`) carries a leading axis on each.

    **Fields:**

    - `X`: the stabilising solution, `(n_x, n_x)`, symmetric (also `S`, python-control's name).
    - `K`: the optimal gain, `u = -K x`: $R^{-1}(B^T X + S^T)$ (CARE) or
      $(R + B^T X B)^{-1}(B^T X A + S^T)$ (DARE).
    - `converged`: the iteration met its stopping test within `max_iter`, the relative
      residual is at most `residual_tol`, and `X` and the inputs are finite.
    - `residual`: relative Frobenius residual of the Riccati equation at the returned `X`
      (`inf` where `X` is not finite; the scale is in `care`/`dare`).
    - `stable`: the closed loop `A - B K` of the returned `X`, `K` is stable (Hurwitz for
      CARE, Schur for DARE), certified without an eigen-decomposition, after any
      polishing or repair.
    - `r_positive`: `R` (with the `B^T X B` term for DARE) is positive definite.
    - `iterations`: iterations run (of the sign iteration or the doubling).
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
        """`converged & stable & r_positive` and all of `X`, `K` finite (per design).

        The one success flag of seajax's LQR designs: `LQRResult.ok` and `LQRBatch.ok`
        are this flag of their solution.
        """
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


def status(
    X, K, rel, *, met, stable, r_positive, iterations, residual_tol, inputs_finite
) -> RiccatiSolution:
    """The solution with its flags, set by the one rule of the family (see the fields)."""
    finite = jnp.all(jnp.isfinite(X), axis=(-2, -1))
    return RiccatiSolution(
        X=X,
        K=K,
        converged=met & (rel <= residual_tol) & finite & inputs_finite,
        residual=jnp.where(finite, rel, jnp.inf),
        stable=stable & finite,
        r_positive=r_positive,
        iterations=iterations,
    )


def sym(M: Array) -> Array:
    return 0.5 * (M + M.T)


def fro(M: Array) -> Array:
    return jnp.sqrt(jnp.sum(M * M))


def relative(res: Array, scale: Array) -> Array:
    """`|res|_F / scale` (no gradient: a status, not a quantity)."""
    return jax.lax.stop_gradient(fro(res) / jnp.where(scale > 0, scale, 1.0))


def all_finite(*arrays) -> Array:
    """Traced: all entries of all `arrays` are finite."""
    ok = jnp.asarray(True)
    for M in arrays:
        ok = ok & jnp.all(jnp.isfinite(M))
    return ok


def polished_stable(cheap: Array, Ac: Array, discrete: bool, linsolve: str) -> Array:
    """`stable` of the returned closed loop `Ac` after polishing: the solver's own
    certificate `cheap` (evaluated for the returned `X`), else Lyapunov's test of `Ac`.

    The test is skipped where `cheap` holds (a `lax.cond`); under `vmap`, where a batched
    predicate would turn the conditional into a select that runs the test for every
    design, it is skipped when `cheap` holds for the whole batch (`_polished_stable`'s
    batching rule), and otherwise run for the batch at once.
    """
    return _polished_stable(discrete, linsolve)(cheap, jax.lax.stop_gradient(Ac))


@functools.cache
def _polished_stable(discrete: bool, linsolve: str):
    def lyapunov(a):
        return is_stable(a, discrete=discrete, linsolve=linsolve) & jnp.all(jnp.isfinite(a))

    @jax.custom_batching.custom_vmap
    def one(cheap, Ac):
        return jax.lax.cond(cheap, lambda a: jnp.asarray(True), lyapunov, Ac)

    @one.def_vmap
    def batch(axis_size, in_batched, cheap, Ac):
        cheap = cheap if in_batched[0] else jnp.broadcast_to(cheap, (axis_size,))
        Ac = Ac if in_batched[1] else jnp.broadcast_to(Ac, (axis_size,) + Ac.shape)
        out = jax.lax.cond(
            jnp.all(cheap),
            lambda c, a: c,
            lambda c, a: c | jax.vmap(lyapunov)(a),
            cheap, Ac,
        )  # fmt: skip
        return out, True

    return one


class Equation(NamedTuple):
    """One algebraic Riccati equation, as the family's shared machinery needs it (static).

    `core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve) -> (X, info)` with `info =
    [iterations, last change, stable]`; `residual(X, A, B, Q, R, S, linsolve)` the
    equation's left side; `gain(X, A, B, R, S, linsolve)` the optimal `K`;
    `closing(X, A, B, Q, R, S, linsolve) -> (K, residual, scale)` for the status.
    """

    name: str
    discrete: bool
    core: Callable
    residual: Callable
    gain: Callable
    closing: Callable


def implicit_jvp(eq: Equation, nondiff, primals, tangents):
    r"""The JVP rule of `eq.core`: $F(X, \theta) = 0$ differentiated at the solution gives
    one Lyapunov (CARE) or Stein (DARE) equation in $A - BK$ for the tangent $\dot X$."""
    X, info = eq.core(*primals, *nondiff)
    linsolve = nondiff[-1]
    _, C = jax.jvp(lambda *p: eq.residual(X, *p, linsolve), primals, tangents)
    A, B, _, R, S = primals
    Ac = A - B @ eq.gain(X, A, B, R, S, linsolve)
    dX = solve_sym_operator((stein_op if eq.discrete else lyap_op)(Ac), -sym(C), linsolve)
    return (X, info), (dX, jnp.zeros_like(info))


@functools.partial(jax.jit, static_argnums=(0, 6, 7, 8, 9, 10))
def solve_jit(eq: Equation, A, B, Q, R, S, max_iter, tol, newton_steps, residual_tol, linsolve):
    """`eq` solved (`core`), its gain and residual (`closing`), flagged (`status`)."""
    r_pos = is_positive_definite(jax.lax.stop_gradient(R))
    X, info = eq.core(A, B, Q, R, S, max_iter, tol, newton_steps, linsolve)
    K, res, scale = eq.closing(X, A, B, Q, R, S, linsolve)
    return status(
        X, K, relative(res, scale), met=info[1] <= max(tol, 1e-6), stable=info[2] > 0.5,
        r_positive=r_pos, iterations=info[0].astype(int), residual_tol=residual_tol,
        inputs_finite=all_finite(A, B, Q, R, S),
    )  # fmt: skip
