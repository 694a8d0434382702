r"""Linear-quadratic regulators (paper Eqs. 27-28), python-control's conventions, in JAX.

`lqr` and `dlqr` return an `LQRResult` that unpacks as `K, S, E` (`u = -K x`, `S` the
Riccati solution, `E` the closed-loop eigenvalues). `E` needs a nonsymmetric
eigen-decomposition, which JAX has on CPU only, so it is computed lazily (a property),
and the batched hot path (`K`, `S`, status) never pays for it.

Set-point tracking (paper_notes.md item 16: the paper's pure regulator cannot track a reference):

- integral action (LQI), `integral_action=C`: the plant is augmented with
  $\dot\xi = C x$ (python-control's convention; the closed-loop driver adds $-r$), and
  `Q` weighs `[x; xi]`;
- reference feed-forward: `reference_feedforward(A, B, C)` gives $N_x, N_u$ with
  $A N_x + B N_u = 0$, $C N_x = I$, and $u = N_u r - K (x - N_x r)$.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Complex, Float

from .riccati import RESIDUAL_TOL, RiccatiSolution, _check_finite, care, dare

__all__ = ["LQRDesign", "LQRResult", "lqr", "dlqr", "reference_feedforward", "augment_integral"]


class LQRDesign(eqx.Module):
    r"""What `LQRResult` and `LQRBatch` share: python-control's `(K, S, E)` and the status.

    Unpacks and indexes as the tuple `(K, S, E)` that `control.lqr` returns
    (`K, S, E = res`, `res[0]`, `res[-1]`, `res[:2]`, `len(res) == 3`); `E`, the
    closed-loop eigenvalues, is computed on access (NumPy when concrete,
    `jnp.linalg.eigvals` (CPU only) when traced). `ok`, `converged`, `residual`,
    `stable`, `iterations` are those of `solution` (a `RiccatiSolution`): `ok` is the
    one success flag of every seajax LQR design, batched or not.
    """

    K: eqx.AbstractVar[Array]
    S: eqx.AbstractVar[Array]
    A_cl: eqx.AbstractVar[Array]
    solution: eqx.AbstractVar[RiccatiSolution]

    @property
    def E(self) -> Complex[Array, "... n_s"]:
        """Closed-loop eigenvalues of `A - B K` (lazy; nonsymmetric eig, CPU only)."""
        try:
            return np.linalg.eigvals(np.asarray(self.A_cl))
        except Exception:  # traced
            return jnp.linalg.eigvals(self.A_cl)

    def _item(self, i: int):
        return self.K if i == 0 else self.S if i == 1 else self.E

    def __iter__(self):
        return iter((self.K, self.S, self.E))

    def __len__(self) -> int:
        return 3

    def __getitem__(self, index):
        if isinstance(index, slice):
            return tuple(self._item(i) for i in range(3)[index])
        try:
            return self._item(range(3)[index])
        except IndexError:
            raise IndexError(
                f"{type(self).__name__} index out of range: it indexes as (K, S, E); got {index}"
            ) from None

    @property
    def ok(self) -> Bool[Array, "..."]:
        """`solution.ok`: converged, stable, `R` positive definite, all finite."""
        return self.solution.ok

    @property
    def converged(self) -> Bool[Array, "..."]:
        return self.solution.converged

    @property
    def residual(self) -> Float[Array, "..."]:
        return self.solution.residual

    @property
    def stable(self) -> Bool[Array, "..."]:
        return self.solution.stable

    @property
    def iterations(self) -> Array:
        return self.solution.iterations


class LQRResult(LQRDesign):
    r"""Result of `lqr`/`dlqr`; unpacks and indexes as `(K, S, E)` like python-control.

    **Fields:** `K` `(n_u, n_s)` gain (`u = -K s`), `S` `(n_s, n_s)` Riccati solution,
    `A_cl` `(n_s, n_s)` closed-loop matrix `A - B K`, `solution` (the `RiccatiSolution`
    with the traced status), `discrete` (static). `n_s = n_x + n_i` with integral action.

    **Properties** (`LQRDesign`): `E` closed-loop eigenvalues (on access), `ok`,
    `converged`, `residual`, `stable`, `iterations`.
    """

    K: Float[Array, "n_u n_s"]
    S: Float[Array, "n_s n_s"]
    A_cl: Float[Array, "n_s n_s"]
    solution: RiccatiSolution
    discrete: bool = eqx.field(static=True, default=False)


def augment_integral(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    C: Float[Array, "n_i n_x"],
    *,
    discrete: bool = False,
) -> tuple[Array, Array]:
    r"""Augment a plant with integrators of `C x` (python-control's `integral_action`).

    Continuous: $A_a = [[A, 0], [C, 0]]$; discrete: $A_a = [[A, 0], [C, I]]$;
    $B_a = [B; 0]$. Returns `(A_a, B_a)`.
    """
    A, B = jnp.asarray(A), jnp.asarray(B)
    C = jnp.atleast_2d(jnp.asarray(C, dtype=A.dtype))
    n = A.shape[0]
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(
            f"`integral_action` must have shape (n_i, n_x) with n_x={n}; got {C.shape}"
        )
    ni = C.shape[0]
    corner = jnp.eye(ni, dtype=A.dtype) if discrete else jnp.zeros((ni, ni), A.dtype)
    Aa = jnp.block([[A, jnp.zeros((n, ni), A.dtype)], [C, corner]])
    Ba = jnp.concatenate([B, jnp.zeros((ni, B.shape[1]), A.dtype)], axis=0)
    return Aa, Ba


def _prepare(A, B, Q, R, N, integral_action, discrete, throw):
    A = jnp.asarray(A)
    if not jnp.issubdtype(A.dtype, jnp.inexact):
        A = A.astype(jnp.result_type(float))
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"`A` must be a square 2-D array; got shape {A.shape}")
    B = jnp.asarray(B, dtype=A.dtype)
    shape_b = B.shape
    if B.ndim == 1 and B.shape[0] == A.shape[0]:
        B = B[:, None]
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValueError(f"`B` must have shape (n_x, n_u) = ({A.shape[0]}, n_u); got {shape_b}")
    if throw:  # before the augmentation, so that the message names the user's argument
        _check_finite(A=A, B=B, Q=Q, R=R, N=N, integral_action=integral_action)
    if integral_action is not None:
        A, B = augment_integral(A, B, integral_action, discrete=discrete)
    what = " (augmented with the integrators)" if integral_action is not None else ""
    Q = jnp.atleast_2d(jnp.asarray(Q, dtype=A.dtype))
    if Q.shape != A.shape:
        raise ValueError(f"`Q` must have shape {A.shape}{what}; got {Q.shape}")
    if N is not None:
        N = jnp.asarray(N, dtype=A.dtype)
        want = (A.shape[0], B.shape[1])
        if N.shape != want:
            raise ValueError(
                f"`N` (cross weight) must have shape (n_s, n_u) = {want}{what}; got {N.shape}"
            )
    return A, B, Q, jnp.atleast_2d(jnp.asarray(R, dtype=A.dtype)), N


def lqr(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    Q: Float[Array, "n_s n_s"],
    R: Float[Array, "n_u n_u"],
    N: Float[Array, "n_s n_u"] | None = None,
    *,
    integral_action: Float[Array, "n_i n_x"] | None = None,
    max_iter: int = 60,
    tol: float = 1e-9,
    newton_steps: int = 1,
    residual_tol: float = RESIDUAL_TOL,
    linsolve: str = "auto",
    throw: bool = True,
) -> LQRResult:
    r"""Continuous-time LQR: minimise $J = \int_0^\infty x^T Q x + u^T R u + 2 x^T N u\,dt$.

    (The paper's Eq. 27 has a factor 1/2, which does not change `K`.) Solves the CARE
    (Eq. 28) with `care` and returns $K = R^{-1}(B^T S + N^T)$, `u = -K x`.

    **Arguments:** `A` `(n_x, n_x)`, `B` `(n_x, n_u)` (only the *control* columns: for
    the SEA, `linear_model(p).B_control`, F_load is a disturbance, paper_notes.md item 3), `Q`,
    `R`, `N` as python-control. `integral_action`: `C` `(n_i, n_x)` to augment with
    integrators of `C x` (then `Q` is `(n_x+n_i)` square and `K` `(n_u, n_x+n_i)`).
    `max_iter`, `tol`, `newton_steps`, `residual_tol`, `linsolve`, `throw`: see `care`.

    **Returns:** `LQRResult` (`K, S, E = lqr(...)`, or `lqr(...)[0]` for `K`). jit/vmap/grad
    pass through `K` and `S` (implicit differentiation of the CARE).

    **Raises:** `ValueError` for bad shapes (naming the argument and the shape received);
    with `throw=True` and concrete arguments, `ValueError` for NaN or inf entries in `A`,
    `B`, `Q`, `R`, `N` or `integral_action` or an `R` that is not positive definite, and
    the `RuntimeError` of `care` for a failed solve. Under `jit` with `throw=True` the
    failure raises at run time whichever of `K`, `S`, `A_cl` is used; with `throw=False`
    read `ok`.
    """
    return _design(
        False, A, B, Q, R, N, integral_action, max_iter=max_iter, tol=tol,
        newton_steps=newton_steps, residual_tol=residual_tol, linsolve=linsolve, throw=throw,
    )  # fmt: skip


def dlqr(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    Q: Float[Array, "n_s n_s"],
    R: Float[Array, "n_u n_u"],
    N: Float[Array, "n_s n_u"] | None = None,
    *,
    integral_action: Float[Array, "n_i n_x"] | None = None,
    max_iter: int = 60,
    tol: float = 1e-13,
    newton_steps: int = 1,
    residual_tol: float = RESIDUAL_TOL,
    linsolve: str = "auto",
    throw: bool = True,
) -> LQRResult:
    r"""Discrete-time LQR: minimise $\sum_k x_k^T Q x_k + u_k^T R u_k + 2 x_k^T N u_k$.

    Solves the DARE with `dare`; $K = (R + B^T S B)^{-1}(B^T S A + N^T)$, `u_k = -K x_k`.
    `integral_action=C` augments with $\xi_{k+1} = \xi_k + C x_k$ (python-control).
    `max_iter`, `tol`, `newton_steps` (Hewer steps after the doubling), `residual_tol`,
    `linsolve`, `throw`: see `dare`. Returns an `LQRResult` (`E`: eigenvalues of `A - B K`,
    inside the unit circle). Errors as `lqr`.
    """
    return _design(
        True, A, B, Q, R, N, integral_action, max_iter=max_iter, tol=tol,
        newton_steps=newton_steps, residual_tol=residual_tol, linsolve=linsolve, throw=throw,
    )  # fmt: skip


def _design(discrete, A, B, Q, R, N, integral_action, *, max_iter, tol, newton_steps,
            residual_tol, linsolve, throw) -> LQRResult:  # fmt: skip
    """`lqr` (`care`) or `dlqr` (`dare`): prepare, solve, wrap."""
    A, B, Q, R, N = _prepare(A, B, Q, R, N, integral_action, discrete=discrete, throw=throw)
    sol = (dare if discrete else care)(
        A, B, Q, R, N, max_iter=max_iter, tol=tol, newton_steps=newton_steps,
        residual_tol=residual_tol, linsolve=linsolve, throw=throw,
    )  # fmt: skip
    return LQRResult(K=sol.K, S=sol.X, A_cl=A - B @ sol.K, solution=sol, discrete=discrete)


def reference_feedforward(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    C: Float[Array, "n_r n_x"],
    D: Float[Array, "n_r n_u"] | None = None,
    *,
    discrete: bool = False,
) -> tuple[Float[Array, "n_x n_r"], Float[Array, "n_u n_r"]]:
    r"""Steady-state reference gains $N_x, N_u$ for set-point tracking (paper_notes.md item 16).

    $$\begin{bmatrix} A - \delta I & B \\ C & D\end{bmatrix}
      \begin{bmatrix} N_x \\ N_u \end{bmatrix} = \begin{bmatrix} 0 \\ I \end{bmatrix}$$

    with $\delta = 0$ (continuous) or $1$ (discrete). With $u = N_u r - K(x - N_x r)$ the
    output settles at `r` when no disturbance acts (a constant disturbance leaves an
    offset; integral action removes it). Needs `n_r = n_u` (square system) and no
    transmission zero at `s = 0` (`z = 1`), else the matrix is singular (non-finite
    output). For the SEA: `C = [[0, 0, 1, 0]]` (end-effector position), `B = B_control`.
    """
    A = jnp.asarray(A)
    B = jnp.asarray(B, dtype=A.dtype)
    C = jnp.atleast_2d(jnp.asarray(C, dtype=A.dtype))
    n, m = B.shape
    if C.shape != (m, n):
        raise ValueError(
            f"`C` must have shape (n_u, n_x) = ({m}, {n}) (square system); got {C.shape}"
        )
    D = jnp.zeros((m, m), A.dtype) if D is None else jnp.atleast_2d(jnp.asarray(D, A.dtype))
    if D.shape != (m, m):
        raise ValueError(f"`D` must have shape ({m}, {m}); got {D.shape}")
    shift = jnp.eye(n, dtype=A.dtype) if discrete else jnp.zeros((n, n), A.dtype)
    M = jnp.block([[A - shift, B], [C, D]])
    rhs = jnp.concatenate([jnp.zeros((n, m), A.dtype), jnp.eye(m, dtype=A.dtype)], axis=0)
    sol = jnp.linalg.solve(M, rhs)
    return sol[:n], sol[n:]
