r"""Exact sampled quadratic cost of a linear closed loop, without time stepping.

A linear plant under state feedback,

$$\dot x = A x + B_u u + B_w w(t),\qquad u = -K x + N w,$$

driven by references/disturbances `w(t)` that are sums of steps, ramps and sinusoids,
is sampled on the grid $t_k = k\,dt$. Every such `w` is the output of a small linear
*exo-system* $\dot\xi = S\xi$, $w = H\xi$ (`ExoSignal`): a step is one state with
$S = 0$, a ramp two states (a Jordan block), a sinusoid two states (a rotation). Its
samples obey $\xi_{k+1} = \Phi\xi_k$, $\Phi = e^{S\,dt}$, exactly.

With the input interpolated linearly between samples (first-order hold, as
`control.forced_response` and `scipy.signal.lsim` do), the exact discretisation
$x_{k+1} = A_d x_k + B_0 w_k + B_1 w_{k+1}$ and $w_{k+1} = H\Phi\xi_k$ make the sampled
loop one autonomous recurrence

$$z_{k+1} = F z_k,\quad z = \begin{bmatrix}x\\ \xi\end{bmatrix},\quad
F = \begin{bmatrix}A_d & B_0 H + B_1 H \Phi\\ 0 & \Phi\end{bmatrix}$$

(zero-order hold: $B_1 = 0$; `hold="exact"`: the true continuous `w(t)`,
$F = e^{[[A_{cl}, B H], [0, S]]\,dt}$). The cost of the sampled performance output
$e_k = C x_k + D w_k$ and control $u_k$,

$$J = dt\sum_{k=0}^{n-1}\left(e_k^\top Q_y e_k + u_k^\top R_u u_k\right)
   = dt\; z_0^\top \Big(\sum_{k=0}^{n-1} (F^\top)^k M F^k\Big) z_0,$$

is a finite Stein sum, computed by log-depth doubling
($P_{2m} = P_m + G_m^\top P_m G_m$, $G_{2m} = G_m^2$): about $3\log_2 n$ small matrix
products instead of `n` time steps. $F$ has eigenvalues on the unit circle (steps,
sinusoids), so the infinite Stein equation is singular; the finite sum is exact.

This is the fast path of the closed-loop cost; it agrees with a `lax.scan`
simulation, with `control.forced_response` and with the diffrax closed loop by test.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._linalg.batched import bcast, beye, bmm, bT
from .._linalg.expm import expm, expm_batched, hold_blocks, hold_blocks_batched
from .._linalg.lyapunov import stein_quadratic, stein_quadratic_batched, stein_sum
from .exo import ExoSignal, ramp_signal, sine_signal, step_signal
from .riccati import care_batched

__all__ = [
    "closed_loop_recurrence",
    "exact_cost",
    "exact_cost_batched",
    "HOLDS",
    # re-exported from their own modules (`exo`, `seajax._linalg`, `riccati`)
    "ExoSignal",
    "step_signal",
    "ramp_signal",
    "sine_signal",
    "stein_sum",
    "stein_quadratic",
    "expm",
    "care_batched",
]

HOLDS = ("foh", "zoh", "exact")


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _check_plant(A, B_u, B_w, K, signal):
    A, B_u, B_w, K = _f(A), _f(B_u), _f(B_w), _f(K)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"`A` must be square (n_x, n_x); got shape {A.shape}")
    n = A.shape[0]
    if B_u.ndim != 2 or B_u.shape[0] != n:
        raise ValueError(f"`B_u` must have shape (n_x={n}, n_u); got {B_u.shape}")
    if B_w.ndim != 2 or B_w.shape[0] != n:
        raise ValueError(f"`B_w` must have shape (n_x={n}, n_w); got {B_w.shape}")
    if K.shape != (B_u.shape[1], n):
        raise ValueError(f"`K` must have shape (n_u, n_x) = ({B_u.shape[1]}, {n}); got {K.shape}")
    if not isinstance(signal, ExoSignal):
        raise ValueError(f"`signal` must be an ExoSignal; got {type(signal).__name__}")
    if signal.n_channels != B_w.shape[1]:
        raise ValueError(
            f"`signal` must have n_w = {B_w.shape[1]} channels (columns of `B_w`); "
            f"got {signal.n_channels}"
        )
    return A, B_u, B_w, K


def closed_loop_recurrence(
    A: Float[Array, "n_x n_x"],
    B_u: Float[Array, "n_x n_u"],
    B_w: Float[Array, "n_x n_w"],
    K: Float[Array, "n_u n_x"],
    signal: ExoSignal,
    *,
    dt,
    hold: str = "foh",
    feedforward: Float[Array, "n_u n_w"] | None = None,
) -> Float[Array, "n_z n_z"]:
    r"""The transition matrix `F` of the sampled closed loop $z_{k+1} = F z_k$, $z = [x, \xi]$.

    `u = -K x + N w` with `N = feedforward` (default 0); `hold`: `"foh"` (input samples
    linearly interpolated, as `control.forced_response`), `"zoh"` or `"exact"` (the
    continuous signal itself). Exact up to the rounding of one matrix exponential.
    """
    A, B_u, B_w, K = _check_plant(A, B_u, B_w, K, signal)
    if hold not in HOLDS:
        raise ValueError(f"`hold` must be one of {HOLDS}; got {hold!r}")
    n, ne = A.shape[0], signal.S.shape[0]
    A_cl = A - B_u @ K
    B_cl = B_w if feedforward is None else B_w + B_u @ _f(feedforward)
    BH = B_cl @ signal.H
    if hold == "exact":
        Mc = jnp.zeros((n + ne, n + ne), A.dtype)
        Mc = Mc.at[:n, :n].set(A_cl).at[:n, n:].set(BH).at[n:, n:].set(signal.S)
        return expm(Mc * dt)
    Phi = expm(signal.S * dt)
    Ad, B0, B1 = hold_blocks(A_cl, B_cl, dt, hold)  # `seajax.c2d`'s kernel
    top = jnp.concatenate([Ad, B0 @ signal.H + B1 @ signal.H @ Phi], axis=1)
    bottom = jnp.concatenate([jnp.zeros((ne, n), A.dtype), Phi], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def _stage_weight(C, D, K, N, H, Q_y, R_u, *, mm, tr):
    r"""`M` of the stage cost $z^\top M z$: $e = [C,\ D H] z$, $u = [-K,\ N H] z$ (`mm`, `tr`:
    the product and transpose of one design or of a particle-last batch)."""
    Ce = jnp.concatenate([C, mm(D, H)], axis=1)
    Cu = jnp.concatenate([-K, mm(N, H)], axis=1)
    return mm(mm(tr(Ce), Q_y), Ce) + mm(mm(tr(Cu), R_u), Cu)


@eqx.filter_jit
def exact_cost(
    A: Float[Array, "n_x n_x"],
    B_u: Float[Array, "n_x n_u"],
    B_w: Float[Array, "n_x n_w"],
    K: Float[Array, "n_u n_x"],
    signal: ExoSignal,
    *,
    dt,
    n_samples: int,
    C: Float[Array, "n_y n_x"],
    D: Float[Array, "n_y n_w"] | None = None,
    Q_y: Float[Array, "n_y n_y"] | None = None,
    R_u: Float[Array, "n_u n_u"] | None = None,
    x0: Float[Array, " n_x"] | None = None,
    feedforward: Float[Array, "n_u n_w"] | None = None,
    hold: str = "foh",
) -> Float[Array, ""]:
    r"""Sampled quadratic cost of the linear closed loop, exactly, without time stepping.

    $$J = dt\sum_{k=0}^{n-1}\left(e_k^\top Q_y e_k + u_k^\top R_u u_k\right),\quad
    e_k = C x_k + D w_k,\quad u_k = -K x_k + N w_k,$$

    on $t_k = k\,dt$, $k = 0..n-1$ (both ends included), from `x0` (default rest),
    `w = signal` held by `hold`. With `C` selecting the tracked output and `D = -1` on
    the reference channel, `Q_y = 1`, `R_u = 0`, `J` is the sampled ISE (s m^2).

    **Arguments:** the plant (`A`, `B_u`, `B_w`), gain `K` (`u = -K x`, python-control
    convention), `signal` (an `ExoSignal`, `n_w` channels), `dt` (s), `n_samples`
    (Python int), output `C`, `D` (default 0), weights `Q_y` (default identity), `R_u`
    (default 0), `feedforward` `N` (default 0), `hold` (`"foh"`, `"zoh"`, `"exact"`).

    **Returns:** the scalar `J`; jit-, vmap- and grad-able in every array argument.
    """
    A, B_u, B_w, K = _check_plant(A, B_u, B_w, K, signal)
    if not isinstance(n_samples, int) or n_samples < 1:
        raise ValueError(f"`n_samples` must be a positive int; got {n_samples!r}")
    n, nu, nw = A.shape[0], B_u.shape[1], B_w.shape[1]
    C = _f(C)
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"`C` must have shape (n_y, n_x={n}); got {C.shape}")
    ny = C.shape[0]
    D = jnp.zeros((ny, nw), A.dtype) if D is None else _f(D)
    if D.shape != (ny, nw):
        raise ValueError(f"`D` must have shape (n_y, n_w) = ({ny}, {nw}); got {D.shape}")
    Q_y = jnp.eye(ny, dtype=A.dtype) if Q_y is None else _f(Q_y)
    if Q_y.shape != (ny, ny):
        raise ValueError(f"`Q_y` must have shape ({ny}, {ny}); got {Q_y.shape}")
    R_u = jnp.zeros((nu, nu), A.dtype) if R_u is None else jnp.atleast_2d(_f(R_u))
    if R_u.shape != (nu, nu):
        raise ValueError(f"`R_u` must have shape ({nu}, {nu}); got {R_u.shape}")
    N = jnp.zeros((nu, nw), A.dtype) if feedforward is None else _f(feedforward)
    if N.shape != (nu, nw):
        raise ValueError(f"`feedforward` must have shape ({nu}, {nw}); got {N.shape}")
    x0 = jnp.zeros((n,), A.dtype) if x0 is None else _f(x0)
    F = closed_loop_recurrence(A, B_u, B_w, K, signal, dt=dt, hold=hold, feedforward=N)
    M = _stage_weight(C, D, K, N, signal.H, Q_y, R_u, mm=jnp.matmul, tr=jnp.transpose)
    z0 = jnp.concatenate([x0, signal.xi0])
    return _f(dt) * stein_quadratic(F, M, z0, n_samples)



def _leading_batch(mats: dict) -> int:
    """The common leading batch size of the 3-D arguments in `mats` (1 when none is)."""
    sizes = {k: jnp.shape(v)[0] for k, v in mats.items() if v is not None and jnp.ndim(v) == 3}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batch sizes of the arguments differ: {sizes}")
    return next(iter(sizes.values()), 1)


def _last(X, P, default=None):
    """`(r, c)` or leading-batched `(P, r, c)` as the kernels' particle-last `(r, c, P)`."""
    X = default if X is None else jnp.asarray(X, dtype=jnp.result_type(float))
    return bcast(jnp.moveaxis(X, 0, -1) if X.ndim == 3 else X, P)


@eqx.filter_jit
def exact_cost_batched(
    A: Float[Array, "*P n_x n_x"],
    B_u: Float[Array, "*P n_x n_u"],
    B_w: Float[Array, "*P n_x n_w"],
    K: Float[Array, "*P n_u n_x"],
    signal: ExoSignal,
    *,
    dt,
    n_samples: int,
    C: Float[Array, "*P n_y n_x"],
    D: Float[Array, "*P n_y n_w"] | None = None,
    Q_y: Float[Array, "*P n_y n_y"] | None = None,
    R_u: Float[Array, "*P n_u n_u"] | None = None,
    x0: Float[Array, "*P n_x"] | None = None,
    feedforward: Float[Array, "*P n_u n_w"] | None = None,
    hold: str = "foh",
) -> Float[Array, " P"]:
    r"""`exact_cost` for a batch of designs, batch axis first, without LAPACK.

    Same maths and arguments as `exact_cost`; any of `A` `(P, n_x, n_x)`, `B_u`, `B_w`,
    `K` `(P, n_u, n_x)`, `C`, `D`, `Q_y`, `R_u`, `feedforward` may carry a leading batch
    axis `P` (the others broadcast); `x0` is `(n_x,)` or `(P, n_x)`. `hold` is `"foh"` or
    `"zoh"`. The hold blocks come from `seajax._linalg.expm.hold_blocks_batched`, the
    Stein sum from the doubling of `stein_quadratic`, on particle-last blocks inside.

    **Returns:** `(P,)` costs (NaN for a design whose closed-loop exponential would need
    more squarings than the kernel allows).
    """
    if hold not in ("foh", "zoh"):
        raise ValueError(f"`hold` must be 'foh' or 'zoh' in the batched path; got {hold!r}")
    if not isinstance(n_samples, int) or n_samples < 1:
        raise ValueError(f"`n_samples` must be a positive int; got {n_samples!r}")
    mats = dict(A=A, B_u=B_u, B_w=B_w, K=K, C=C, D=D, Q_y=Q_y, R_u=R_u, feedforward=feedforward)
    P = _leading_batch(mats)
    A, B_u, B_w, K, C = (_last(x, P) for x in (A, B_u, B_w, K, C))
    n, nu, nw = A.shape[0], B_u.shape[1], B_w.shape[1]
    ny = C.shape[0]
    dtype = A.dtype
    D = _last(D, P, jnp.zeros((ny, nw), dtype))
    Q_y = _last(Q_y, P, jnp.eye(ny, dtype=dtype))
    R_u = _last(None if R_u is None else jnp.atleast_2d(R_u), P, jnp.zeros((nu, nu), dtype))
    N = _last(feedforward, P, jnp.zeros((nu, nw), dtype))
    H = bcast(signal.H, P)
    ne = signal.S.shape[0]
    Phi = bcast(expm_batched((signal.S * dt)[:, :, None]), P)
    dt_ = jnp.asarray(dt, dtype)
    A_cl = A - bmm(B_u, K)
    B_cl = B_w + bmm(B_u, N)
    E, F1, F2 = hold_blocks_batched(A_cl * dt_, B_cl * dt_, jnp.ones((P,), dtype))
    if hold == "foh":  # B0 = F1 - F2, B1 = F2: B0 H + B1 H Phi = F1 H + F2 H (Phi - I)
        Ez = bmm(F1, H) + bmm(F2, bmm(H, Phi - beye(ne, Phi)))
    else:
        Ez = bmm(F1, H)
    F = jnp.concatenate(
        [
            jnp.concatenate([E, Ez], axis=1),
            jnp.concatenate([jnp.zeros((ne, n, P), dtype), Phi], axis=1),
        ],
        axis=0,
    )
    M = _stage_weight(C, D, K, N, H, Q_y, R_u, mm=bmm, tr=bT)
    x0 = jnp.zeros((n,), dtype) if x0 is None else jnp.asarray(x0, dtype)
    x0 = jnp.broadcast_to(x0.T if x0.ndim == 2 else x0[:, None], (n, P))
    z0 = jnp.concatenate([x0, jnp.broadcast_to(signal.xi0[:, None], (ne, P))], axis=0)
    return dt_ * stein_quadratic_batched(F, M, z0, n_samples)

