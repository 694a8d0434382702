r"""The batched CARE: the sign iteration laid out for many small designs, and its repair.

A strategy of the one CARE solver of seajax for batches: the same equation, the same
`RiccatiSolution` and flags as `seajax.care`, the particle axis internal (last, the
layout of `seajax._linalg.batched`) and leading in the signature. It is the only place
that decides between the unpivoted sweep and the pivoted solver (`linsolve`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._jit import compiled_outside_jit
from ..._linalg import config
from ..._linalg.batched import bcast, beye, bmm, bT, inverse, sweep_inverse
from ..._linalg.solve import check_linsolve, is_positive_definite
from ._solution import RESIDUAL_TOL, SUBSPACE_TOL, RiccatiSolution, status
from .care import care

__all__ = ["care_batched", "designs_per_chunk"]


def care_batched(
    A: Float[Array, "*P n_x n_x"],
    B: Float[Array, "*P n_x n_u"],
    Q: Float[Array, "*P n_x n_x"],
    R: Float[Array, "*P n_u n_u"],
    *,
    max_iter: int = 40,
    rtol: float = 1e-11,
    residual_tol: float = RESIDUAL_TOL,
    linsolve: str = "auto",
    refine_tol: float | None = 1e-10,
) -> RiccatiSolution:
    r"""Stabilising CARE solutions for a batch of designs, batch axis first.

    Solves $A^\top X + X A - X B R^{-1} B^\top X + Q = 0$ (SciPy's form, as `care`) for
    every design: `A` `(P, n, n)`, `B` `(P, n, m)`, `Q` `(P, n, n)` positive definite, `R`
    `(P, m, m)` positive definite; an argument without the leading axis is shared.

    Matrix sign function of the Hamiltonian $\mathcal H = [[A, -G], [-Q, -A^\top]]$,
    $G = B R^{-1} B^\top$, Newton iteration with determinant scaling, carried out on the
    symmetric $S = J^\top Z$ ($Z = J S$): $S \leftarrow (S/c + c\,J^\top S^{-1} J^\top)/2$,
    $c = |\det S|^{1/2n}$, until the relative change is below `rtol` or after `max_iter`
    iterations. With `Q` positive definite every iterate is quasi-definite, so `S^{-1}`
    may come from the sweep operator without pivoting. Converged designs are frozen, so
    a design's result does not depend on the rest of the batch. Then
    $[W_{12}; W_{22} + I] X = -[W_{11} + I; W_{21}]$, $W = \mathrm{sign}(\mathcal H)$, by the
    normal equations (`care` uses QR: the normal equations square the conditioning,
    which shows in the residual, and designs above `refine_tol` are re-solved by `care`).
    `stable`: $[I; X]$ lies in $\ker(W + I)$ (`care`'s certificate; the trace test holds
    identically in the symmetric form).

    `linsolve` (`seajax._linalg.solve`): `"auto"` (default) the sweep, then every design
    that is not `ok` re-solved by `seajax.care` (pivoted LU, one Newton-Kleinman step),
    in rounds of a few designs (`seajax._linalg.config`), kept where `care` is `ok`;
    with `refine_tol` (`None`: off), also the designs whose residual is above it, kept
    where the residual is lower. `"sweep"`, `"lapack"` or `"gauss_jordan"`: that kernel for
    the sign iteration, no repair. `R` and the normal matrix (positive definite) are
    inverted by the sweep in every case. Measurements: DESIGN.md.

    **Returns:** a `RiccatiSolution` with a leading axis `P` on every field, flags with
    `care`'s meaning (`converged`: the iteration stopped on `rtol` and the relative
    residual is at most `residual_tol`; `stable` after the repair). Forward only (use
    `jax.vmap(seajax.care)` to differentiate).
    """
    linsolve = check_linsolve(linsolve)
    if refine_tol is not None and not refine_tol > 0:
        raise ValueError(f"`refine_tol` must be positive or None; got {refine_tol!r}")
    return _care_batched(A, B, Q, R, max_iter=int(max_iter), rtol=float(rtol),
                         residual_tol=float(residual_tol), linsolve=linsolve,
                         refine_tol=None if refine_tol is None else float(refine_tol))  # fmt: skip


@compiled_outside_jit(
    static_argnames=("max_iter", "rtol", "residual_tol", "linsolve", "refine_tol")
)
def _care_batched(A, B, Q, R, *, max_iter, rtol, residual_tol, linsolve, refine_tol):
    """`care_batched` once its options are checked: one compiled program for each batch
    shape and setting (called outside `jit`, not an operation at a time)."""
    args = _particle_last(A, B, Q, R)
    kernel = "sweep" if linsolve == "auto" else linsolve
    sol = _sign_iteration(*args, max_iter=max_iter, rtol=rtol, residual_tol=residual_tol,
                          inverse_by=kernel)  # fmt: skip
    if linsolve != "auto":
        return sol
    return _repair(*args, sol, residual_tol=residual_tol, refine_tol=refine_tol)


def designs_per_chunk(n_x: int, dtype=None) -> int:
    """The most designs of `n_x` states whose sign-iteration loop state (`_sign_iteration`:
    the `(2 n_x, 2 n_x, P)` iterate, a flag and a count per design, the trip count) fits
    XLA-CPU's small-loop size, `config.SMALL_LOOP_BYTES` (at least 1)."""
    item = jnp.dtype(dtype if dtype is not None else jnp.result_type(float)).itemsize
    per_design = item * (2 * n_x) ** 2 + 1 + jnp.dtype(int).itemsize
    return max(1, (config.SMALL_LOOP_BYTES - 4) // per_design)


def _particle_last(*mats):
    """`(P, r, c)` or `(r, c)` arguments as `(r, c, P)` with one common `P`."""
    sizes = {jnp.shape(M)[0] for M in mats if jnp.ndim(M) == 3}
    if len(sizes) > 1:
        raise ValueError(f"batch sizes of the arguments differ: {sorted(sizes)}")
    P = next(iter(sizes), 1)
    dtype = jnp.result_type(float)
    return [bcast(jnp.moveaxis(jnp.asarray(M, dtype), 0, -1) if jnp.ndim(M) == 3 else M, P)
            for M in mats]  # fmt: skip


def _jsj(X, n):  # J' X J' = [[-X22, X21], [X12, -X11]]
    X11, X12, X21, X22 = X[:n, :n], X[:n, n:], X[n:, :n], X[n:, n:]
    return jnp.concatenate(
        [jnp.concatenate([-X22, X21], axis=1), jnp.concatenate([X12, -X11], axis=1)], axis=0
    )


def _sign_iteration(A, B, Q, R, *, max_iter, rtol, residual_tol, inverse_by) -> RiccatiSolution:
    """The sign iteration on particle-last `(n, n, P)` designs; a leading-axis solution."""
    n = A.shape[0]
    Rinv, _ = sweep_inverse(R)
    G = bmm(bmm(B, Rinv), bT(B))
    S = jnp.concatenate([jnp.concatenate([Q, bT(A)], axis=1), jnp.concatenate([A, -G], axis=1)])
    S = 0.5 * (S + bT(S))

    def cond(c):
        return jnp.any(~c[1]) & (c[2] < max_iter)

    def body(c):
        S, done, it, count = c
        Sinv, logdet = inverse(S, inverse_by)
        scale = jnp.exp(logdet / (2 * n))
        S_new = 0.5 * (S / scale + scale * _jsj(Sinv, n))
        if inverse_by != "sweep":  # the sweep and J' X J' keep S exactly symmetric; LU does not
            S_new = 0.5 * (S_new + bT(S_new))
        change2, size2 = jnp.sum(jnp.stack([(S_new - S) ** 2, S_new**2]), axis=(1, 2))
        change, size = jnp.sqrt(change2), jnp.sqrt(size2)
        S_new = jnp.where(done, S, S_new)
        count = count + (~done).astype(count.dtype)
        done = done | (change <= rtol * size) | ~jnp.isfinite(change)
        return S_new, done, it + 1, count

    P = A.shape[2]
    zero = jnp.zeros((), jnp.int32)
    init = (S, jnp.zeros((P,), bool), zero, jnp.zeros((P,), int))
    S, done, _, count = jax.lax.while_loop(cond, body, init)
    S11, S12, S21, S22 = S[:n, :n], S[:n, n:], S[n:, :n], S[n:, n:]
    I = beye(n, S11)
    U = I - S12  # = W22 + I
    Nrm = bmm(S22, S22) + bmm(bT(U), U)
    rhs = -bmm(S22, S21 + I) + bmm(bT(U), S11)
    Ninv, _ = sweep_inverse(0.5 * (Nrm + bT(Nrm)))
    X = bmm(Ninv, rhs)
    X = 0.5 * (X + bT(X))
    K = bmm(Rinv, bmm(bT(B), X))
    XA = bmm(X, A)
    XGX = bmm(bmm(X, G), X)
    res = XA + bT(XA) - XGX + Q

    def fro(Y):
        return jnp.sqrt(jnp.sum(Y**2, axis=(0, 1)))

    rel = fro(res) / (fro(Q) + 2 * fro(XA) + fro(XGX))
    # W = J S: [I; X] in ker(W + I) iff S21 + S22 X = -I and S11 + S12 X = X
    sub = jnp.sqrt(
        jnp.sum((S21 + bmm(S22, X) + I) ** 2 + (S11 + bmm(S12, X) - X) ** 2, axis=(0, 1))
    ) / jnp.sqrt(n + jnp.sum(X**2, axis=(0, 1)))
    inputs_finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(M), axis=(0, 1)) for M in
                                       (A, B, Q, R)]), axis=0)  # fmt: skip
    lead = lambda M: jnp.moveaxis(M, -1, 0)  # noqa: E731
    return status(
        lead(X), lead(K), rel, met=done, stable=sub < SUBSPACE_TOL,
        r_positive=is_positive_definite(0.5 * (R + bT(R))), iterations=count,
        residual_tol=residual_tol, inputs_finite=inputs_finite,
    )  # fmt: skip


def _repair(A, B, Q, R, sol, *, residual_tol, refine_tol) -> RiccatiSolution:
    """Re-solve the designs that are not `ok` with `seajax.care` (pivoted LU + Newton step).

    Also the `ok` designs whose residual exceeds `refine_tol` (when not `None`); a new
    solution replaces the old one where it is `ok` and, for an `ok` design, has a lower
    residual. Rounds of up to `REPAIR_BLOCK` designs, a `REPAIR_SHARE`-th of the batch
    (gathered, solved under `vmap`, scattered back) until none is left untried: a batch
    without such designs costs one `any`.
    """
    n_batch = sol.residual.shape[0]
    blk = max(1, min(config.REPAIR_BLOCK, n_batch // config.REPAIR_SHARE))
    solve = jax.vmap(
        lambda a, b, q, r: care(a, b, q, r, newton_steps=1, residual_tol=residual_tol, throw=False),
        in_axes=-1,
    )

    def body(c):
        sol, todo = c
        idx = jnp.argsort(~todo, stable=True)[:blk]  # designs to (re-)solve first
        new = solve(*(jnp.take(M, idx, axis=-1) for M in (A, B, Q, R)))
        old = jnp.where(sol.ok[idx], sol.residual[idx], jnp.inf)
        good = todo[idx] & new.ok & (new.residual < old)

        def put(field, value):
            keep = good.reshape(good.shape + (1,) * (value.ndim - 1))
            return field.at[idx].set(jnp.where(keep, value, field[idx]))

        sol = jax.tree.map(put, sol, new)
        return sol, todo.at[idx].set(False)

    ok = sol.ok
    todo = ~ok if refine_tol is None else ~ok | (sol.residual > refine_tol)
    sol, _ = jax.lax.while_loop(lambda c: jnp.any(c[1]), body, (sol, todo))
    return sol
