r"""Controllability, observability, rank, and PBH stabilisability/detectability (paper Eq. 26).

`ctrb`, `obsv` and `matrix_rank` are pure JAX (jit/vmap-able). The PBH tests need the
eigenvalues of `A` (a nonsymmetric eig): they run on CPU, eagerly or under `jit`.

Rank tolerance (documented, NumPy's default): singular values $\sigma_i$ of `M` count
when $\sigma_i > \mathrm{tol}$, $\mathrm{tol} = \max(\text{rows}, \text{cols})\,
\varepsilon\,\sigma_{\max}$, $\varepsilon$ the machine epsilon of the dtype. For the SEA
the controllability matrix spans many decades (`B` ~ 5, `A` ~ 1e6), so the report also
gives the singular values, the condition number and the rank of a state- and
time-scaled matrix.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._jit import compiled_outside_jit
from .._params import SEAParams

__all__ = [
    "ctrb",
    "obsv",
    "matrix_rank",
    "is_stabilizable",
    "is_detectable",
    "is_hurwitz",
    "ControllabilityReport",
    "sea_controllability",
]


def ctrb(A: Float[Array, "n_x n_x"], B: Float[Array, "n_x n_u"]) -> Float[Array, "n_x n_x*n_u"]:
    r"""Controllability matrix $[B, AB, \dots, A^{n-1}B]$ (paper Eq. 26; python-control `ctrb`)."""
    A = jnp.asarray(A)
    B = jnp.asarray(B, dtype=A.dtype)
    if B.ndim == 1:
        B = B[:, None]
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"`A` must be a square 2-D array; got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValueError(f"`B` must have shape (n_x, n_u) = ({A.shape[0]}, n_u); got {B.shape}")
    cols, blk = [B], B
    for _ in range(A.shape[0] - 1):
        blk = A @ blk
        cols.append(blk)
    return jnp.concatenate(cols, axis=1)


def obsv(A: Float[Array, "n_x n_x"], C: Float[Array, "n_y n_x"]) -> Float[Array, "n_x*n_y n_x"]:
    r"""Observability matrix $[C; CA; \dots; CA^{n-1}]$ (python-control's `obsv`)."""
    A = jnp.asarray(A)
    C = jnp.atleast_2d(jnp.asarray(C, dtype=A.dtype))
    if C.ndim != 2 or C.shape[1] != A.shape[0]:
        raise ValueError(f"`C` must have shape (n_y, n_x) = (n_y, {A.shape[0]}); got {C.shape}")
    return ctrb(A.T, C.T).T


def matrix_rank(M: Float[Array, "m n"], *, tol: float | None = None) -> Int[Array, ""]:
    r"""Numerical rank: the number of singular values above `tol`.

    Default $\mathrm{tol} = \max(m, n)\,\varepsilon\,\sigma_{\max}$ (NumPy's default).
    """
    M = jnp.asarray(M)
    if M.ndim != 2:
        raise ValueError(f"`M` must be a 2-D array; got shape {M.shape}")
    s = jnp.linalg.svd(M, compute_uv=False)
    if tol is None:
        tol = max(M.shape) * jnp.finfo(M.dtype).eps * s[0]
    return jnp.sum(s > tol)


def _pbh(A, M_of_lam, bad_mode, n, rtol):
    A = np.asarray(A)
    ev = np.linalg.eigvals(A)
    for lam in ev[bad_mode(ev)]:
        M = M_of_lam(lam)
        s = np.linalg.svd(M, compute_uv=False)
        tol = rtol * max(1.0, s[0])
        if np.sum(s > tol) < n:
            return False
    return True


def is_stabilizable(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    *,
    discrete: bool = False,
    rtol: float = 1e-9,
) -> bool:
    r"""PBH test: $\mathrm{rank}[A - \lambda I, B] = n$ for every eigenvalue with
    $\mathrm{Re}\,\lambda \ge 0$ (continuous) or $|\lambda| \ge 1$ (discrete).

    A singular value counts when above `rtol * max(1, sigma_max)`. Eager (NumPy on the
    host): returns a Python `bool`.
    """
    A, B = np.asarray(A, dtype=float), np.atleast_2d(np.asarray(B, dtype=float))
    if B.shape[0] != A.shape[0]:
        B = B.T if B.shape[1] == A.shape[0] else B
    n = A.shape[0]
    margin = 1e-10 * max(1.0, np.linalg.norm(A))
    bad = (lambda ev: np.abs(ev) >= 1 - margin) if discrete else (lambda ev: ev.real >= -margin)
    return _pbh(A, lambda lam: np.concatenate([A - lam * np.eye(n), B], axis=1), bad, n, rtol)


def is_detectable(
    A: Float[Array, "n_x n_x"],
    C: Float[Array, "n_y n_x"],
    *,
    discrete: bool = False,
    rtol: float = 1e-9,
) -> bool:
    r"""PBH test: $\mathrm{rank}[A - \lambda I; C] = n$ for every eigenvalue with
    $\mathrm{Re}\,\lambda \ge 0$ (continuous) or $|\lambda| \ge 1$ (discrete).

    For an LQR weight pass `C = Q` (same kernel as $Q^{1/2}$ for $Q \succeq 0$).
    Eager; returns a Python `bool`.
    """
    A, C = np.asarray(A, dtype=float), np.atleast_2d(np.asarray(C, dtype=float))
    return is_stabilizable(A.T, C.T, discrete=discrete, rtol=rtol)


@compiled_outside_jit
def is_hurwitz(A: Float[Array, "n_x n_x"]) -> Bool[Array, ""]:
    r"""`True` iff `A` is Hurwitz: $A^T P + PA = -I$ has a positive definite solution $P$.

    A Lyapunov test, no eigenvalues: pure JAX, jit- and vmap-able (traced `bool`). The
    solve is `seajax.solve_continuous_lyapunov`; definiteness by Sylvester's criterion
    (leading minors by unpivoted elimination). A non-finite `P` counts as not Hurwitz.
    """
    from .riccati import solve_continuous_lyapunov

    n = A.shape[0]
    P = solve_continuous_lyapunov(A.T, -jnp.eye(n, dtype=A.dtype), linsolve="lapack")
    P = 0.5 * (P + P.T)
    ok = jnp.all(jnp.isfinite(P))
    M = jnp.where(ok, P, jnp.eye(n, dtype=A.dtype))
    for _ in range(n):
        piv = M[0, 0]
        ok = ok & (piv > 0)
        M = M[1:, 1:] - jnp.outer(M[1:, 0], M[0, 1:]) / jnp.where(piv == 0, 1.0, piv)
    return ok


class ControllabilityReport(eqx.Module):
    r"""Paper Eq. 26 for the SEA: rank of $[B, AB, A^2B, A^3B]$.

    **Fields:** `rank` (NumPy tolerance, see module doc), `n_x` (4), `singular_values`
    of the raw matrix, `condition` ($\sigma_{\max}/\sigma_{\min}$), `scaled_rank` and
    `scaled_singular_values` after scaling each state by its typical size
    (`T^{-1} A T / a`, `T^{-1} B` with `T = diag(x_scale)`, `a = max|T^{-1} A T|`, a
    change of time unit that keeps the rank), `controllable` (`rank == n_x`),
    `inputs` (static: which `B` columns were used).
    """

    rank: Int[Array, ""]
    n_x: int = eqx.field(static=True)
    singular_values: Float[Array, " n_x"]
    condition: Float[Array, ""]
    scaled_rank: Int[Array, ""]
    scaled_singular_values: Float[Array, " n_x"]
    controllable: Bool[Array, ""]
    inputs: str = eqx.field(static=True, default="F_m")


def sea_controllability(
    params: SEAParams,
    *,
    inputs: str = "F_m",
    include_rotor: bool = False,
    x_scale: Float[Array, " 4"] | None = None,
) -> ControllabilityReport:
    r"""Eq. 26 for the linear SEA: the controllability matrix's rank and conditioning.

    `inputs`: `"F_m"` (the motor force only; the physical controller, paper_notes.md item 3) or
    `"both"` (`[F_m, F_load]`, Eq. 18's 4x2 `B`, as the paper's Eq. 26 would read).
    `x_scale`: typical state magnitudes `[x1, v1, x2, v2]` (m, m/s) for the scaled rank;
    default `[1e-2, 1e-1, 1e-2, 1e-1]` (1 cm, 10 cm/s). Paper: rank 4, controllable; seajax
    agrees (rank 4 with `F_m` alone; the raw matrix's condition number is about 3e6
    for 50 N/mm, so the rank is not marginal).
    """
    from .._plant.linear import linear_model

    if inputs not in ("F_m", "both"):
        raise ValueError(f"`inputs` must be 'F_m' or 'both'; got {inputs!r}")
    model = linear_model(params, include_rotor=include_rotor)
    A = model.A
    B = model.B_control if inputs == "F_m" else model.B
    Co = ctrb(A, B)
    s = jnp.linalg.svd(Co, compute_uv=False)
    scale = jnp.asarray([1e-2, 1e-1, 1e-2, 1e-1] if x_scale is None else x_scale, A.dtype)
    if scale.shape != (4,):
        raise ValueError(f"`x_scale` must have shape (4,); got {scale.shape}")
    Ti = jnp.diag(1.0 / scale)
    As, Bs = Ti @ A @ jnp.diag(scale), Ti @ B
    # time scaling (A / max|A|, same rank) keeps the powers A^k from spanning decades
    Cs = ctrb(As / jnp.max(jnp.abs(As)), Bs)
    ss = jnp.linalg.svd(Cs, compute_uv=False)
    rank = matrix_rank(Co)
    return ControllabilityReport(
        rank=rank,
        n_x=4,
        singular_values=s,
        condition=s[0] / s[-1],
        scaled_rank=matrix_rank(Cs),
        scaled_singular_values=ss,
        controllable=rank == 4,
        inputs=inputs,
    )
