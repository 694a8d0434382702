"""Subspace identification (N4SID, oblique projection) with the noise gain `K`.

NumPy/SciPy, not JAX: the algorithm is a fixed sequence of non-differentiable dense
factorisations (QR, SVD, least squares, one Riccati equation) run once per data set;
`jit` would only add compile time. The resulting `StateSpaceModel` is JAX.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla
from numpy.lib.stride_tricks import sliding_window_view

from ._data import IOData, experiments
from ._statespace import StateSpaceModel

__all__ = ["n4sid"]


def _windows(x: np.ndarray, s: int) -> np.ndarray:
    """View (N - s + 1, s * n): row t = [x[t], x[t+1], ..., x[t+s-1]] (no copy)."""
    w = sliding_window_view(x, s, axis=0)  # (N-s+1, n, s)
    return w


def _rows(uw, yw, t0: int, t1: int, s: int) -> np.ndarray:
    """Data rows h(t) = [u_f(t), u_p(t), y_p(t), y_f(t)] for t in [t0, t1)."""

    def flat(w, a, b):
        return np.ascontiguousarray(w[a:b].transpose(0, 2, 1)).reshape(b - a, -1)

    return np.concatenate(
        [flat(uw, t0, t1), flat(uw, t0 - s, t1 - s), flat(yw, t0 - s, t1 - s), flat(yw, t0, t1)],
        axis=1,
    )


def n4sid(
    data: IOData | Sequence[IOData],
    order: int | None = None,
    *,
    max_order: int = 10,
    block_rows: int | None = None,
    feedthrough: bool = False,
    stable: bool = False,
    detrend: bool = False,
    chunk: int = 4096,
) -> StateSpaceModel:
    r"""Identify $x^+ = Ax + Bu + Ke,\ y = Cx + Du + e$ by N4SID (paper Sec. 3.1).

    1. The block-Hankel rows $h_t = [u_f; u_p; y_p; y_f]$ ($s$ block rows, past
       $p$ = `u, y` at $t-s..t-1$, future $f$ at $t..t+s-1$) are reduced to the
       triangular factor $R$ of $H^T = QR$ chunk by chunk (`chunk` rows at a time), so
       memory is $O(\text{chunk}\cdot s(n_u+n_y) + (2s(n_u+n_y))^2)$, never $N\times N$.
    2. Oblique projection of $Y_f$ along $U_f$ on $W_p$ from $R$ alone; its SVD gives
       the extended observability matrix $\Gamma_s$ and the order (`order`, or the
       largest gap $\sigma_n/\sigma_{n+1}$ for $n \le$ `max_order`).
    3. States $\hat x_t = \Gamma_s^\dagger L_{32}L_{22}^\dagger w_p(t)$, then least
       squares $[\hat x_{t+1}; y_t] = [A\ B; C\ D][\hat x_t; u_t] + [w_t; v_t]$.
    4. Noise gain from the residual covariances $Q = E[ww^T]$, $S = E[wv^T]$,
       $R = E[vv^T]$: the Kalman gain $K = (APC^T + S)(CPC^T + R)^{-1}$ with $P$ from the
       DARE (fallback $K = S R^{-1}$ if the DARE has no stabilising solution).

    Inputs and outputs are scaled to unit standard deviation internally (the SVD is
    scale dependent) and the model is returned in the data's units.

    **Arguments:**

    - `data`: an `IOData` or several experiments (their $R$ factors are accumulated).
    - `order`: state dimension; `None` picks it from the singular values.
    - `max_order`: largest order considered when `order` is `None`.
    - `block_rows`: $s$; default `2 * (order or max_order)` (a longer past makes the
      estimated states closer to the stationary Kalman states when $A - KC$ is slow).
    - `feedthrough`: estimate `D` (default `False`: `D = 0`, as the paper's model).
    - `stable`: if the least-squares `A` has an eigenvalue on or outside the unit circle,
      reflect those eigenvalues into the unit circle ($\lambda \to \lambda/|\lambda|^2$),
      then re-fit `B`, `D` (and the initial states) by least squares on the free-run
      output error for the fixed `A`, `C`; `K` follows from the new residuals.
    - `detrend`: remove the data means first; they become the operating point `u0`, `y0`.
    - `chunk`: rows per QR update.

    **Returns:** a `StateSpaceModel` with `singular_values` of the projection.
    """
    exps = experiments(data)
    m, l = exps[0].n_u, exps[0].n_y
    if order is not None and (not isinstance(order, (int, np.integer)) or order < 1):
        raise ValueError(f"`order` must be a positive int or None; got {order!r}")
    if not isinstance(max_order, (int, np.integer)) or max_order < 1:
        raise ValueError(f"`max_order` must be a positive int; got {max_order!r}")
    nmax = int(order) if order is not None else int(max_order)
    s = int(block_rows) if block_rows is not None else 2 * nmax
    if s * l < nmax or s < 2:
        raise ValueError(
            f"`block_rows` * n_y must be >= the order ({nmax}) and block_rows >= 2; got "
            f"block_rows={s}, n_y={l}"
        )
    if not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"`chunk` must be a positive int; got {chunk!r}")
    U = [np.asarray(d.u, dtype=float) for d in exps]
    Y = [np.asarray(d.y, dtype=float) for d in exps]
    for d, u in zip(exps, U):
        if u.shape[0] < 2 * s + nmax + 2:
            raise ValueError(
                f"`data` ({d.source or 'record'}) has {u.shape[0]} samples; need at least "
                f"{2 * s + nmax + 2} for block_rows={s}"
            )
    uall, yall = np.concatenate(U), np.concatenate(Y)
    u0 = uall.mean(0) if detrend else np.zeros(m)
    y0 = yall.mean(0) if detrend else np.zeros(l)
    su = np.sqrt(np.mean((uall - u0) ** 2, axis=0))
    sy = np.sqrt(np.mean((yall - y0) ** 2, axis=0))
    su = np.where(su > 0, su, 1.0)
    sy = np.where(sy > 0, sy, 1.0)
    U = [(u - u0) / su for u in U]
    Y = [(y - y0) / sy for y in Y]

    # 1. accumulated R factor of the Hankel data
    p1, p2, p3 = s * m, s * (m + l), s * l
    p = p1 + p2 + p3
    R = np.zeros((0, p))
    for u, y in zip(U, Y):
        n = u.shape[0]
        uw, yw = _windows(u, s), _windows(y, s)
        for t0 in range(s, n - s + 1, chunk):
            t1 = min(t0 + chunk, n - s + 1)
            H = _rows(uw, yw, t0, t1, s)
            R = np.linalg.qr(np.vstack([R, H]), mode="r")
    L = R.T
    L21, L22 = L[p1 : p1 + p2, :p1], L[p1 : p1 + p2, p1 : p1 + p2]
    L32 = L[p1 + p2 :, p1 : p1 + p2]

    # 2. oblique projection and its SVD
    Mw = L32 @ np.linalg.pinv(L22, rcond=1e-10)
    O = Mw @ np.hstack([L21, L22])
    Us, sv, _ = np.linalg.svd(O, full_matrices=False)
    if order is None:
        k = min(max_order, len(sv) - 1)
        ratios = np.log(np.maximum(sv[:k], 1e-300)) - np.log(np.maximum(sv[1 : k + 1], 1e-300))
        nx = int(np.argmax(ratios)) + 1
    else:
        nx = int(order)
    Gam = Us[:, :nx] * np.sqrt(sv[:nx])
    G = np.linalg.pinv(Gam) @ Mw  # states x_t = G w_p(t)

    # 3. state sequences and least squares
    Xc, Xn, Uc, Yc = [], [], [], []
    for u, y in zip(U, Y):
        n = u.shape[0]
        uw, yw = _windows(u, s), _windows(y, s)
        # w_p(t) for t = s..n (window starting at t - s)
        # x_t = G w_p(t), t = s..n, w_p(t) from the window starting at t - s (chunked)
        X = np.concatenate(
            [
                np.concatenate(
                    [
                        np.ascontiguousarray(uw[i:j].transpose(0, 2, 1)).reshape(j - i, -1),
                        np.ascontiguousarray(yw[i:j].transpose(0, 2, 1)).reshape(j - i, -1),
                    ],
                    axis=1,
                )
                @ G.T
                for i in range(0, n - s + 1, chunk)
                for j in [min(i + chunk, n - s + 1)]
            ]
        )
        Xc.append(X[:-1])
        Xn.append(X[1:])
        Uc.append(u[s:n])
        Yc.append(y[s:n])
    Xc, Xn, Uc, Yc = (np.concatenate(a) for a in (Xc, Xn, Uc, Yc))
    Phi = np.hstack([Xc, Uc])
    AB, *_ = np.linalg.lstsq(Phi, Xn, rcond=None)
    A, B = AB[:nx].T, AB[nx:].T
    if feedthrough:
        CD, *_ = np.linalg.lstsq(Phi, Yc, rcond=None)
        C, D = CD[:nx].T, CD[nx:].T
    else:
        Cm, *_ = np.linalg.lstsq(Xc, Yc, rcond=None)
        C, D = Cm.T, np.zeros((l, m))
    method = "n4sid"
    if stable and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        A = _reflect_unstable(A)
        B, D = _output_error_bd(A, C, U, Y, s, feedthrough)
        method = "n4sid (stable A: unstable poles reflected, B, D re-fitted)"
    W = Xn - Xc @ A.T - Uc @ B.T
    V = Yc - Xc @ C.T - Uc @ D.T
    N = Xc.shape[0]
    Q, S, Rv = W.T @ W / N, W.T @ V / N, V.T @ V / N

    # 4. Kalman gain from the residual covariances
    K, Re = _kalman_gain(A, C, Q, S, Rv)

    # back to data units
    Sy = np.diag(sy)
    return StateSpaceModel(
        A=A,
        B=B @ np.diag(1 / su),
        C=Sy @ C,
        D=Sy @ D @ np.diag(1 / su),
        K=K @ np.diag(1 / sy),
        noise_cov=Sy @ Re @ Sy,
        u0=u0,
        y0=y0,
        dt=exps[0].dt,
        singular_values=sv,
        method=method,
    )


def _reflect_unstable(A: np.ndarray, margin: float = 1e-6) -> np.ndarray:
    """`A` with every eigenvalue `|lambda| >= 1` replaced by `lambda / |lambda|^2`."""
    lam, V = np.linalg.eig(A)
    big = np.abs(lam) >= 1.0
    lam = np.where(big, lam / np.abs(lam) ** 2 * (1 - margin), lam)
    return np.real(V @ np.diag(lam) @ np.linalg.inv(V))


def _output_error_bd(A, C, U, Y, s, feedthrough):
    """B, D (and one x0 per experiment) minimising the free-run output error for fixed A, C.

    The simulated output is linear in (vec B, vec D, x0); its regressors come from one
    `lax.scan` per experiment (JAX), then one least-squares solve (NumPy).
    """
    n, m, l = A.shape[0], U[0].shape[1], C.shape[0]
    Aj, Cj = jnp.asarray(A), jnp.asarray(C)

    def regressors(u):
        # state sensitivities: Z_(i,j)(t+1) = A Z + e_i u_j(t); X0 columns: A^t e_k
        def step(carry, ut):
            Z, P = carry
            out = (jnp.einsum("li,ijk->ljk", Cj, Z), Cj @ P)
            Zn = jnp.einsum("ab,bjk->ajk", Aj, Z) + jnp.eye(n)[:, None, :] * ut[None, :, None]
            return (Zn, Aj @ P), out

        Z0 = jnp.zeros((n, m, n))  # [state, input j, B row i]
        (_, _), (yz, yp) = jax.lax.scan(step, (Z0, jnp.eye(n)), jnp.asarray(u))
        return np.asarray(yz), np.asarray(yp)  # (N, l, m, n), (N, l, n)

    rows, tgts = [], []
    n_exp = len(U)
    for e, (u, y) in enumerate(zip(U, Y)):
        yz, yp = regressors(u)
        N = u.shape[0]
        cols = [yz.transpose(0, 1, 3, 2).reshape(N * l, n * m)]  # vec B, row-major (i, j)
        if feedthrough:
            Dreg = np.zeros((N, l, l, m))
            for i in range(l):
                Dreg[:, i, i, :] = u
            cols.append(Dreg.reshape(N * l, l * m))
        x0 = np.zeros((N * l, n * n_exp))
        x0[:, e * n : (e + 1) * n] = yp.reshape(N * l, n)
        cols.append(x0)
        rows.append(np.hstack(cols))
        tgts.append(y.reshape(-1))
    th, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(tgts), rcond=None)
    B = th[: n * m].reshape(n, m)
    D = th[n * m : n * m + l * m].reshape(l, m) if feedthrough else np.zeros((l, m))
    return B, D


def _kalman_gain(A, C, Q, S, R):
    """Stationary Kalman (innovation-form) gain and innovation covariance."""
    l = C.shape[0]
    Rr = R + 1e-12 * np.trace(R) / l * np.eye(l)
    try:
        P = sla.solve_discrete_are(A.T, C.T, Q, Rr, s=S)
        Re = C @ P @ C.T + Rr
        K = (A @ P @ C.T + S) @ np.linalg.inv(Re)
        if np.all(np.isfinite(K)) and np.max(np.abs(np.linalg.eigvals(A - K @ C))) < 1:
            return K, Re
    except (np.linalg.LinAlgError, ValueError):
        pass
    # pinv: an output that is exactly predicted (noise-free or constant: R = 0) gets K = 0
    K = S @ np.linalg.pinv(Rr)
    return K, Rr
