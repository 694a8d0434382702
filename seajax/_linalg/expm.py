r"""The matrix exponential family: one balancing, one matrix, a batch, and hold blocks.

- `balance`: Osborne's balancing with power-of-two factors (an exact similarity), for
  one matrix or a particle-last batch. SI-unit models have entries over many decades;
  balanced first, the exponential needs far fewer squarings.
- `expm`: one matrix, balanced, then SciPy's scaling-and-squaring Pade approximant
  (`jax.scipy.linalg.expm`: differentiable, `vmap`-able).
- `expm_batched`, `hold_blocks_batched`: a particle-last batch, plain `jnp`, no LAPACK:
  a Taylor polynomial by Paterson-Stockmeyer after scaling by $2^{-s}$, then `s`
  squarings.
- `hold_blocks`, `hold_blocks_batched`: the exact zero/first-order-hold discretisation
  blocks of $\dot x = A x + B u$ (Van Loan), the kernel of `seajax.c2d` and of the
  exact closed-loop costs.

No silent clipping: where more than `max_squarings` squarings would be needed (or the
norm is not finite) the result is NaN, for that matrix or design only.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import expm as _pade_expm
from jaxtyping import Array, Float

from .._jit import compiled_outside_jit
from .batched import bcast, beye, bmm

__all__ = ["balance", "expm", "hold_blocks", "expm_batched", "hold_blocks_batched"]

MAX_SQUARINGS = 40  # 2^40 times the scaled norm: ~5e11 for the batched Taylor, 3.5e12 for Pade


def _pow2(e: Array, dtype) -> Array:
    """Exactly `2^e` for integer-valued `e`, built from its exponent bits (clipped to normal)."""
    fi = jnp.finfo(dtype)
    itype = jnp.int64 if fi.bits == 64 else jnp.int32
    e = jnp.clip(e, fi.minexp, fi.maxexp - 1).astype(itype)
    return jax.lax.bitcast_convert_type((e + (fi.maxexp - 1)) << fi.nmant, dtype)


def balance(X: Array, *, passes: int = 2) -> Array:
    """Osborne's balancing (LAPACK gebal's idea) with power-of-two factors.

    `X` is `(n, n)` or particle-last `(n, n, P)`. Returns `d` `(n[, P])` such that
    `D^-1 X D`, `D = diag(d)`, has off-diagonal row and column 1-norms within a factor
    2 of each other after `passes` sweeps over the rows. The similarity is exact in
    floating point, so any `d` is correct; no gradient flows through it.
    """
    X = jax.lax.stop_gradient(X)
    n = X.shape[0]
    off = (1.0 - jnp.eye(n, dtype=X.dtype)).reshape((n, n) + (1,) * (X.ndim - 2))
    A = jnp.abs(X) * off

    def one(k, d):  # balance row/column i = k mod n against the rest
        i = k % n
        row = jax.lax.dynamic_index_in_dim(A, i, axis=0, keepdims=False)  # (n[, P])
        col = jax.lax.dynamic_index_in_dim(A, i, axis=1, keepdims=False)
        di = jax.lax.dynamic_index_in_dim(d, i, axis=0, keepdims=False)
        r, c = jnp.sum(row * d, axis=0) / di, jnp.sum(col / d, axis=0) * di
        ok = (r > 0) & (c > 0) & jnp.isfinite(r / c)
        e = jnp.round(0.5 * jnp.log2(jnp.where(ok, r / c, 1.0)))
        f = _pow2(e, X.dtype)  # exactly 2^e (XLA's `exp2` is not; `ldexp` is slower)
        return jax.lax.dynamic_update_index_in_dim(d, di * f, i, axis=0)

    return jax.lax.fori_loop(0, passes * n, one, jnp.ones((n,) + X.shape[2:], X.dtype))


@compiled_outside_jit(static_argnames="passes")
def expm(M: Float[Array, "n n"], *, passes: int = 4) -> Float[Array, "n n"]:
    r"""$e^M$ of one matrix: balanced (`balance`), then Pade with scaling and squaring.

    $e^M = D\,e^{D^{-1} M D} D^{-1}$. NaN where more than `MAX_SQUARINGS` squarings
    would be needed. Differentiable (`jax.scipy.linalg.expm`'s Frechet rule).
    """
    d = balance(M, passes=passes)
    E = _pade_expm(M * d[None, :] / d[:, None], max_squarings=MAX_SQUARINGS)
    return E * d[:, None] / d[None, :]


@compiled_outside_jit(static_argnames="method")
def hold_blocks(
    A: Float[Array, "n n"], B: Float[Array, "n m"], dt, method: str
) -> tuple[Array, Array, Array]:
    r"""`(A_d, B_0, B_1)` of $x_{k+1} = A_d x_k + B_0 u_k + B_1 u_{k+1}$, exactly.

    `method="zoh"`: $A_d = e^{A dt}$, $B_0 = \int_0^{dt} e^{As} ds\,B$, $B_1 = 0$;
    `"foh"` (input linear between samples): from $e^{M}$,
    $M = [[A dt, B dt, 0], [0, 0, I], [0, 0, 0]]$ (Van Loan), one balanced `expm`.
    """
    n, m = B.shape
    if method == "zoh":
        M = jnp.zeros((n + m, n + m), A.dtype).at[:n, :n].set(A).at[:n, n:].set(B)
        E = expm(M * dt)
        return E[:n, :n], E[:n, n:], jnp.zeros_like(B)
    M = jnp.zeros((n + 2 * m, n + 2 * m), A.dtype)
    M = M.at[:n, :n].set(A * dt).at[:n, n : n + m].set(B * dt)
    M = M.at[n : n + m, n + m :].set(jnp.eye(m, dtype=A.dtype))
    E = expm(M)
    Ad, G1, G2 = E[:n, :n], E[:n, n : n + m], E[:n, n + m :]
    return Ad, G1 - G2, G2


def _taylor_squared(X, Y, gamma, *, theta, degree, max_squarings):
    r"""$e^X$ (`Y` `None`) or the hold blocks `[E, F_1, F_2]` side by side, particle last.

    `X` is balanced by a power-of-two diagonal similarity $D$, then a Taylor series of
    degree 19 for `degree=18` (rounded up to a multiple of four terms; Paterson-Stockmeyer:
    8 batched products instead of 18 for Horner; truncation $\theta^{20}/20! \approx
    4\cdot10^{-19}$) after scaling by $2^{-s}$, $s = \lceil\log_2(\|D^{-1}XD\|_1/\theta)
    \rceil$ per design, then `s` squarings (designs needing fewer are masked, so results
    do not depend on the batch). Designs needing more than `max_squarings`: NaN.
    """
    n = X.shape[0]
    d = balance(X)
    X = X * d[None, :] / d[:, None]
    norm = jnp.max(jnp.sum(jnp.abs(X), axis=0), axis=0)  # 1-norm per design
    s = jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300) / theta))
    fits = jnp.isfinite(norm) & (s <= max_squarings)
    s = jnp.where(fits, jnp.clip(s, 0, max_squarings), 0).astype(jnp.int32)
    sc = jnp.ldexp(jnp.ones_like(norm), -s)  # 2^-s, exact
    Xs = X * sc
    # Paterson-Stockmeyer: the series p_t(X) = sum_j X^j/(j+t)!, t < n_series, side by side,
    # in powers of X^4: 3 products for X^2..X^4, one per chunk of four terms
    n_series = 1 if Y is None else 3
    step = 4
    chunks = -(-(degree + 1) // step)
    fact = [1.0]
    for j in range(1, chunks * step + 3):
        fact.append(fact[-1] * j)
    X2 = bmm(Xs, Xs)
    pw = [beye(n, X), Xs, X2, bmm(X2, Xs)]
    X4 = bmm(X2, X2)

    def chunk(i):  # sum_r X^r [1/(4i+r)!, 1/(4i+r+1)!, ...], (n, n_series n, P)
        return jnp.concatenate(
            [sum(pw[r] / fact[step * i + r + t] for r in range(step)) for t in range(n_series)],
            axis=1,
        )

    Pm = chunk(chunks - 1)
    for i in range(chunks - 2, -1, -1):
        Pm = chunk(i) + bmm(X4, Pm)
    if Y is None:
        U, g = Pm, None
    else:
        m = Y.shape[1]
        Ys, g = Y / d[:, None] * sc, gamma * sc
        F = bmm(jnp.concatenate([Pm[:, n : 2 * n], Pm[:, 2 * n :]], axis=0), Ys)  # (2n, m, P)
        U = jnp.concatenate([Pm[:, :n], F[:n], F[n:] * g], axis=1)

    def body(i, c):  # E -> E^2;  [E, F1, F2] -> [E^2, E F1 + F1, E F2 + g F1 + F2]
        U, g = c
        Un = bmm(U[:, :n], U)
        if g is not None:
            F1 = U[:, n : n + m]
            Un = Un + jnp.concatenate(
                [jnp.zeros_like(U[:, :n]), F1, g * F1 + U[:, n + m :]], axis=1
            )
            g = jnp.where(i < s, 2 * g, g)
        return jnp.where(i < s, Un, U), g

    U, _ = jax.lax.fori_loop(0, jnp.max(s), body, (U, g))
    U = jnp.where(fits, U, jnp.nan)
    E = U[:, :n] * d[:, None] / d[None, :]
    return E if Y is None else (E, U[:, n : n + m] * d[:, None], U[:, n + m :] * d[:, None])


@compiled_outside_jit(static_argnames=("theta", "degree"))
def expm_batched(
    X: Float[Array, "n n P"], *, theta: float = 1.0, degree: int = 18
) -> Float[Array, "n n P"]:
    r"""$e^X$ of every matrix of a particle-last batch, plain `jnp` (`_taylor_squared`)."""
    return _taylor_squared(
        X, None, None, theta=theta, degree=degree, max_squarings=MAX_SQUARINGS
    )


@compiled_outside_jit(static_argnames=("theta", "degree"))
def hold_blocks_batched(
    X: Float[Array, "n n P"],
    Y: Float[Array, "n m P"],
    gamma: Float[Array, " P"],
    *,
    theta: float = 1.0,
    degree: int = 18,
) -> tuple[Array, Array, Array]:
    r"""$e^{M}$ for $M = [[X, Y, 0], [0, 0, \gamma I], [0, 0, 0]]$, batched, particle last.

    Returns `(E, F1, F2)`: $E = e^X$, $F_1 = \sum_j X^j Y/(j+1)!$,
    $F_2 = \gamma\sum_j X^j Y/(j+2)!$, the blocks of `hold_blocks` with `X = A dt`,
    `Y = B dt`, $\gamma = 1$ (ZOH: $B_d = F_1$; FOH: $B_0 = F_1 - F_2$, $B_1 = F_2$).
    """
    return _taylor_squared(
        X, Y, gamma, theta=theta, degree=degree, max_squarings=MAX_SQUARINGS
    )


def expm_one_batched(M: Float[Array, "n n"], n_batch: int) -> Float[Array, "n n P"]:
    """`expm_batched` of one matrix, broadcast to `n_batch` designs (no LAPACK)."""
    return bcast(expm_batched(M[:, :, None]), n_batch)
