r"""ARX (least squares) and ARMAX (prediction-error method), one MISO model per output.

$$A(q)\,y_i(t) = \sum_j B_{ij}(q)\,u_j(t - n_k) + C(q)\,e_i(t) \qquad (23)$$

with $A = 1 + a_1 q^{-1} + \dots + a_{n_a} q^{-n_a}$, $B_{ij} = b_0 + \dots + b_{n_b - 1}
q^{-n_b+1}$ (MATLAB's convention: `nb` coefficients, delay `nk`), $C = 1 + c_1 q^{-1} +
\dots + c_{n_c} q^{-n_c}$. ARX ($n_c = 0$) is linear least squares (NumPy). ARMAX minimises
the one-step prediction error $e = (A/C)\,y - (B/C)\,u$ (Eq. 25) with optimistix's
Levenberg-Marquardt (or Gauss-Newton), JAX-differentiated through the $1/C$ filter, from
an extended-least-squares start. Note that ARMAX is a *linear* model although the paper
files it under nonlinear identification (paper_notes.md item 11); the paper gives no orders.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .._jit import compiled_outside_jit
from ._checks import require_ints
from ._data import IOData, experiments, float_array
from ._metrics import fit_percent
from ._statespace import LinearPredictor, StateSpaceModel

__all__ = ["PolyModel", "arx", "armax", "select_order"]


class PolyModel(LinearPredictor):
    r"""ARX/ARMAX model: per output $i$, coefficients `a[i]`, `b[i, j]`, `c[i]` of Eq. 23.

    **Fields:** `a` (n_y, na), `b` (n_y, n_u, nb), `c` (n_y, nc), `nk` (delay, samples),
    `noise_variance` (n_y,) of $e_i$, `u0`, `y0` operating point, `dt` (s), `method`.
    `to_ss()` gives the equivalent innovation-form `StateSpaceModel` (observer canonical
    form per output, block diagonal), which does all simulation and prediction
    (`predict`, `simulate`: see `StateSpaceModel`).
    """

    a: Float[Array, "n_y na"] = eqx.field(converter=float_array)
    b: Float[Array, "n_y n_u nb"] = eqx.field(converter=float_array)
    c: Float[Array, "n_y nc"] = eqx.field(converter=float_array)
    noise_variance: Float[Array, " n_y"] = eqx.field(converter=float_array)
    u0: Float[Array, " n_u"] = eqx.field(converter=float_array)
    y0: Float[Array, " n_y"] = eqx.field(converter=float_array)
    nk: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    method: str = eqx.field(static=True, default="arx")

    @property
    def orders(self) -> dict:
        return {"na": self.a.shape[1], "nb": self.b.shape[2], "nc": self.c.shape[1], "nk": self.nk}

    @property
    def n_params(self) -> int:
        return int(self.a.size + self.b.size + self.c.size)

    def to_ss(self) -> StateSpaceModel:
        """Innovation-form state space with the same input-output and noise behaviour."""
        A, B, C, D, K, noise_cov = _poly_ss(self.a, self.b, self.c, self.noise_variance, self.nk)
        return StateSpaceModel(
            A=A,
            B=B,
            C=C,
            D=D,
            K=K,
            noise_cov=noise_cov,
            u0=self.u0,
            y0=self.y0,
            dt=self.dt,
            method=self.method,
        )


@compiled_outside_jit(static_argnames="nk")
def _poly_ss(a, b, c, noise_variance, nk: int):
    """The matrices of `PolyModel.to_ss`, one compiled program (not an operation at a time)."""
    blocks = [_miso_ss(a[i], b[i], c[i], nk) for i in range(a.shape[0])]
    A = jsl.block_diag(*[bl[0] for bl in blocks])
    B = jnp.concatenate([bl[1] for bl in blocks], axis=0)
    C = jsl.block_diag(*[bl[2][None, :] for bl in blocks])
    D = jnp.stack([bl[3] for bl in blocks], axis=0)
    K = jsl.block_diag(*[bl[4][:, None] for bl in blocks])
    return A, B, C, D, K, jnp.diag(noise_variance)


def _miso_ss(a, b, c, nk: int):
    """Observer canonical form of y = (B/A) u + (C/A) e (q^-1 polynomials), C = e_1^T."""
    na, nb, nc = a.shape[0], b.shape[1], c.shape[0]
    m = b.shape[0]
    n = max(na, nk + nb - 1, nc, 1)
    alpha = jnp.zeros(n + 1).at[0].set(1.0).at[1 : na + 1].set(a)
    beta = jnp.zeros((m, n + 1)).at[:, nk : nk + nb].set(b)
    gamma = jnp.zeros(n + 1).at[0].set(1.0).at[1 : nc + 1].set(c)
    A = jnp.zeros((n, n)).at[:, 0].set(-alpha[1:]).at[jnp.arange(n - 1), jnp.arange(1, n)].set(1.0)
    B = (beta[:, 1:] - alpha[None, 1:] * beta[:, :1]).T
    D = beta[:, 0]
    K = gamma[1:] - alpha[1:]
    C = jnp.zeros(n).at[0].set(1.0)
    return A, B, C, D, K


def _check_orders(na, nb, nc, nk):
    require_ints(("na", na, 0), ("nb", nb, 1), ("nc", nc, 0), ("nk", nk, 0))


def _regressors(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int, t0: int) -> np.ndarray:
    """Rows t = t0..N-1: [-y(t-1..t-na), u_j(t-nk..t-nk-nb+1) for each j]."""
    N = y.shape[0]
    cols = [-y[t0 - k : N - k] for k in range(1, na + 1)]
    for j in range(u.shape[1]):
        cols += [u[t0 - nk - k : N - nk - k, j] for k in range(nb)]
    return np.stack(cols, axis=1) if cols else np.zeros((N - t0, 0))


def _prep(data, detrend):
    exps = experiments(data)
    U = [np.asarray(d.u, float) for d in exps]
    Y = [np.asarray(d.y, float) for d in exps]
    u0 = np.concatenate(U).mean(0) if detrend else np.zeros(U[0].shape[1])
    y0 = np.concatenate(Y).mean(0) if detrend else np.zeros(Y[0].shape[1])
    return exps, [u - u0 for u in U], [y - y0 for y in Y], u0, y0


def arx(
    data: IOData | Sequence[IOData],
    *,
    na: int,
    nb: int,
    nk: int = 1,
    detrend: bool = False,
) -> PolyModel:
    r"""ARX by linear least squares on $A(q) y_i = \sum_j B_{ij}(q) u_j(t-n_k) + e_i$.

    One MISO model per output (MATLAB's convention for multi-output polynomial models):
    output $i$ is regressed on its own past and on every input. Samples before
    $\max(n_a, n_k + n_b - 1)$ are dropped (no pre-sample data assumed).

    **Returns:** a `PolyModel` (`method="arx"`).
    """
    _check_orders(na, nb, 0, nk)
    exps, U, Y, u0, y0 = _prep(data, detrend)
    t0 = max(na, nk + nb - 1)
    thetas, var = [], []
    for i in range(Y[0].shape[1]):
        Phi = np.concatenate([_regressors(u, y[:, i], na, nb, nk, t0) for u, y in zip(U, Y)])
        tgt = np.concatenate([y[t0:, i] for y in Y])
        if Phi.shape[0] <= Phi.shape[1]:
            raise ValueError(
                f"`data` has too few samples ({Phi.shape[0]}) for {Phi.shape[1]} ARX parameters"
            )
        th, *_ = np.linalg.lstsq(Phi, tgt, rcond=None)
        thetas.append(th)
        var.append(np.mean((tgt - Phi @ th) ** 2))
    return _poly_model(thetas, var, na, nb, nk, u0, y0, exps[0].dt, "arx")


def _split(theta, na: int, nb: int, m: int):
    """`(a, b, c)` from parameter vectors `[a (na), b (m x nb, row-major), c]` (last axis)."""
    lead = theta.shape[:-1]
    nab = na + m * nb
    return theta[..., :na], theta[..., na:nab].reshape(lead + (m, nb)), theta[..., nab:]


def _poly_model(thetas, variances, na, nb, nk, u0, y0, dt, method) -> PolyModel:
    """The `PolyModel` of one parameter vector (see `_split`) and noise variance per output."""
    a, b, c = _split(np.array(thetas), na, nb, np.shape(u0)[0])
    return PolyModel(
        a=a, b=b, c=c, noise_variance=np.array(variances), u0=u0, y0=y0, nk=nk, dt=dt,
        method=method,
    )  # fmt: skip


def _els(U, Y, i, na, nb, nc, nk, t0, iters=10):
    """Extended least squares start for output i: ARX, then regress on lagged residuals."""
    Phis = [_regressors(u, y[:, i], na, nb, nk, t0) for u, y in zip(U, Y)]
    tgts = [y[t0:, i] for y in Y]
    th, *_ = np.linalg.lstsq(np.concatenate(Phis), np.concatenate(tgts), rcond=None)
    res = [np.concatenate([np.zeros(t0), t - P @ th]) for P, t in zip(Phis, tgts)]
    c = np.zeros(nc)
    for _ in range(iters):
        Ps = []
        for P, e in zip(Phis, res):
            N = e.shape[0]
            E = np.stack([e[t0 - k : N - k] for k in range(1, nc + 1)], axis=1)
            Ps.append(np.hstack([P, E]))
        full, *_ = np.linalg.lstsq(np.concatenate(Ps), np.concatenate(tgts), rcond=None)
        res = [np.concatenate([np.zeros(t0), t - P @ full]) for P, t in zip(Ps, tgts)]
        th, c = full[: na + nb * U[0].shape[1]], full[na + nb * U[0].shape[1] :]
    # keep the noise model minimum phase (reflect C's roots into the unit circle)
    return np.concatenate([th, _reflect(c)])


def _reflect(c: np.ndarray) -> np.ndarray:
    """C(q) with roots outside the unit circle reflected inside (same spectrum shape)."""
    if c.size == 0:
        return c
    r = np.roots(np.concatenate([[1.0], c]))
    big = np.abs(r) >= 1.0
    if not big.any():
        return c
    r[big] = 0.99 / np.conj(r[big])
    return np.real(np.poly(r))[1:]


def _pem_residual(theta, args):
    """One-step prediction errors e = (A/C) y - (B/C) u, Eq. 25, for all experiments."""
    U, Y, na, nb, nc, nk, t0 = args
    m = U[0].shape[1]
    a, b, c = _split(theta, na, nb, m)
    out = []
    for u, y in zip(U, Y):
        N = y.shape[0]
        v = y[t0:]
        for k in range(1, na + 1):
            v = v + a[k - 1] * y[t0 - k : N - k]
        for j in range(m):
            for k in range(nb):
                v = v - b[j, k] * u[t0 - nk - k : N - nk - k, j]
        if nc == 0:
            out.append(v)
            continue

        def step(past, vt):
            e = vt - jnp.dot(c, past)
            return jnp.concatenate([e[None], past[:-1]]), e

        _, e = jax.lax.scan(step, jnp.zeros(nc, v.dtype), v)
        out.append(e)
    return jnp.concatenate(out)


@eqx.filter_jit
def _pem_solve(theta0, U, Y, orders, solver, max_steps):
    return optx.least_squares(
        _pem_residual, solver, theta0, args=(U, Y) + orders, max_steps=max_steps, throw=False
    )


def armax(
    data: IOData | Sequence[IOData],
    *,
    na: int,
    nb: int,
    nc: int,
    nk: int = 1,
    solver: optx.AbstractLeastSquaresSolver | None = None,
    max_steps: int = 100,
    detrend: bool = False,
) -> PolyModel:
    r"""ARMAX by the prediction-error method (paper Eqs. 22-25).

    Minimises $\sum_t e_i(t)^2$, $e = (A/C)\,y - (B/C)\,u$ (Eq. 25, the error of the
    predictor Eq. 24), per output, over $(a, b, c)$ with `solver` (default
    `optimistix.LevenbergMarquardt(rtol=1e-10, atol=1e-12)`; `optimistix.GaussNewton`
    works too), started from extended least squares. The $1/C$ filter is a `lax.scan`,
    differentiated by JAX; the prediction errors start at $t_0 = \max(n_a, n_k+n_b-1)$
    with zero initial filter state. A final $C$ with roots outside the unit circle is
    reflected inside (the predictor must be stable), as MATLAB does.

    **Returns:** a `PolyModel` (`method="armax"`), with `noise_variance` the mean squared
    prediction error.
    """
    _check_orders(na, nb, nc, nk)
    if nc == 0:
        return arx(data, na=na, nb=nb, nk=nk, detrend=detrend)
    if solver is None:
        solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-12)
    exps, U, Y, u0, y0 = _prep(data, detrend)
    m = U[0].shape[1]
    t0 = max(na, nk + nb - 1, nc)
    Uj = tuple(jnp.asarray(u) for u in U)
    thetas, var = [], []
    for i in range(Y[0].shape[1]):
        th0 = _els(U, Y, i, na, nb, nc, nk, t0)
        Yi = tuple(jnp.asarray(y[:, i]) for y in Y)
        sol = _pem_solve(jnp.asarray(th0), Uj, Yi, (na, nb, nc, nk, t0), solver, max_steps)
        th = np.array(sol.value)
        if not np.all(np.isfinite(th)):
            th = th0
        th[na + m * nb :] = _reflect(th[na + m * nb :])
        r = np.asarray(_pem_residual(jnp.asarray(th), (Uj, Yi, na, nb, nc, nk, t0)))
        thetas.append(th)
        var.append(np.mean(r**2))
    return _poly_model(thetas, var, na, nb, nk, u0, y0, exps[0].dt, "armax")


class OrderSearch(eqx.Module):
    """Result of `select_order`: the chosen model, its orders and the whole table."""

    model: PolyModel
    orders: dict = eqx.field(static=True)
    table: tuple = eqx.field(static=True)  # (orders dict, score) rows
    criterion: str = eqx.field(static=True)


def select_order(
    train: IOData | Sequence[IOData],
    validation: IOData | None = None,
    *,
    na: Sequence[int] = (1, 2, 3, 4),
    nb: Sequence[int] = (1, 2, 3, 4),
    nc: Sequence[int] = (0,),
    nk: Sequence[int] = (1,),
    criterion: str = "fit",
    detrend: bool = False,
    max_steps: int = 50,
) -> OrderSearch:
    r"""Small grid search over ARX/ARMAX orders (ARMAX where `nc > 0`).

    - `criterion="fit"`: the largest mean free-run fit % on `validation` (needed), x0
      estimated on the validation record (MATLAB `compare` convention).
    - `criterion="aic"`: the smallest $\sum_i N \log \hat\sigma_i^2 + 2 d$ on `train`
      ($d$ parameters, $N$ samples): Akaike's criterion.
    """
    if criterion not in ("fit", "aic"):
        raise ValueError(f"`criterion` must be 'fit' or 'aic'; got {criterion!r}")
    if criterion == "fit" and validation is None:
        raise ValueError("`criterion='fit'` needs a `validation` IOData; got None")
    N = sum(d.n_samples for d in experiments(train))
    rows, best = [], None
    for a_, b_, c_, k_ in itertools.product(na, nb, nc, nk):
        if c_ > 0:
            mod = armax(train, na=a_, nb=b_, nc=c_, nk=k_, detrend=detrend, max_steps=max_steps)
        else:
            mod = arx(train, na=a_, nb=b_, nk=k_, detrend=detrend)
        if criterion == "fit":
            yh = mod.predict(validation, horizon=None)
            fit = np.asarray(fit_percent(validation.y, yh))
            score = float(np.mean(fit)) if np.all(np.isfinite(fit)) else -np.inf
            better = best is None or score > best[1]
        else:
            score = float(np.sum(N * np.log(np.asarray(mod.noise_variance))) + 2 * mod.n_params)
            better = best is None or score < best[1]
        o = {"na": a_, "nb": b_, "nc": c_, "nk": k_}
        rows.append((o, score))
        if better:
            best = (mod, score, o)
    return OrderSearch(model=best[0], orders=best[2], table=tuple(rows), criterion=criterion)
