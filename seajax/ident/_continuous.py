r"""Continuous-time state-space identification from sampled states, in plain `jnp` (vmappable).

For states $x_k$ measured every `dt` under zero-order-held inputs $u_k$, least squares
gives the sampled model $x_{k+1} = A_d x_k + B_d u_k$, and the continuous one follows from
the matrix logarithm

$$\begin{bmatrix}A_d & B_d\\ 0 & I\end{bmatrix} = \exp\left(\begin{bmatrix}A & B\\ 0 & 0
\end{bmatrix} dt\right)$$

(exact without noise). Every step is a fixed sequence of `jnp` operations (no SciPy, no
data-dependent shapes), so `jax.vmap` batches it over designs; `seajax._tune.pipeline`
runs it inside the vmapped design pipeline.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["logm_near_identity", "identify_state_space"]


def logm_near_identity(M: Float[Array, "n n"], *, n_roots: int = 8, order: int = 12) -> Array:
    r"""Matrix logarithm by inverse scaling and squaring, for `M` with no eigenvalue on
    the negative real axis: `n_roots` Denman-Beavers square roots, then the Gregory series
    $\log(I + X) = \sum_j (-1)^{j+1} X^j / j$ to `order`, times $2^{n_{roots}}$."""
    n = M.shape[0]
    eye = jnp.eye(n, dtype=M.dtype)

    def sqrt_db(Y):
        def body(_, yz):
            Y, Z = yz
            Yi = jnp.linalg.solve(Y, eye)
            Zi = jnp.linalg.solve(Z, eye)
            return 0.5 * (Y + Zi), 0.5 * (Z + Yi)

        Y, _ = jax.lax.fori_loop(0, 20, body, (Y, eye))
        return Y

    Y = M
    for _ in range(n_roots):
        Y = sqrt_db(Y)
    X = Y - eye
    term, acc = eye, jnp.zeros_like(M)
    for j in range(1, order + 1):
        term = term @ X
        acc = acc + ((-1) ** (j + 1) / j) * term
    return (2.0**n_roots) * acc


def identify_state_space(
    x: Float[Array, "times n_x"], u: Float[Array, "times n_u"], dt
) -> tuple[Array, Array]:
    """Continuous `(A, B)` from sampled states `x` and zero-order-held inputs `u` (least
    squares for `(A_d, B_d)`, then `logm_near_identity`); `dt` in s.

    **Returns:** `(A, B)`, shapes `(n_x, n_x)` and `(n_x, n_u)`, per second.
    """
    n, m = x.shape[1], u.shape[1]
    Phi = jnp.concatenate([x[:-1], u[:-1]], axis=1)
    G = Phi.T @ Phi
    theta = jnp.linalg.solve(G, Phi.T @ x[1:])  # (n + m, n): [Ad^T; Bd^T]
    Ad, Bd = theta[:n].T, theta[n:].T
    M = jnp.block([[Ad, Bd], [jnp.zeros((m, n), x.dtype), jnp.eye(m, dtype=x.dtype)]])
    L = logm_near_identity(M) / dt
    return L[:n, :n], L[:n, n:]
