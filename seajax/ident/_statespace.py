r"""`StateSpaceModel`: a discrete linear model in innovation form, its simulation and predictors.

$$x_{t+1} = A x_t + B u_t + K e_t,\qquad y_t = C x_t + D u_t + e_t$$

Every linear identifier in `seajax.ident` returns one (ARX/ARMAX convert to it), so
simulation, $k$-step prediction and initial-state estimation are written once, in JAX
(`lax.scan`), and `compare` treats all linear models alike.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._data import IOData, float_array

__all__ = ["LinearPredictor", "StateSpaceModel", "horizon_label", "initial_label", "initial_state"]


def horizon_label(horizon) -> str:
    """`None` -> `"free-run"`, `1` -> `"1-step"`, `k` -> `"k-step"` (after checking it)."""
    if horizon is None:
        return "free-run"
    if (
        isinstance(horizon, (bool, np.bool_))
        or not isinstance(horizon, (int, np.integer))
        or horizon < 1
    ):
        raise ValueError(f"`horizon` must be None (free run) or an int >= 1; got {horizon!r}")
    return f"{int(horizon)}-step"


def initial_label(x0, init_samples: int | None = None) -> str:
    if isinstance(x0, str):
        if x0 not in ("estimate", "zero"):
            raise ValueError(f"`x0` must be 'estimate', 'zero' or an array; got {x0!r}")
        if x0 == "estimate":
            if init_samples is None:
                return "x0 estimated by least squares on the scored record"
            return f"x0 estimated by least squares on the first {init_samples} samples (not scored)"
        return "x0 = 0"
    return "x0 given"


def check_init_samples(init_samples, n_samples: int) -> int | None:
    """`init_samples` validated: `None` or an int in `[1, n_samples]` (ValueError otherwise)."""
    if init_samples is not None and not (
        isinstance(init_samples, (int, np.integer)) and 1 <= init_samples <= n_samples
    ):
        raise ValueError(
            f"`init_samples` must be an int in [1, {n_samples}] or None; got {init_samples!r}"
        )
    return None if init_samples is None else int(init_samples)


def initial_state(x0, init_samples, n_samples: int, estimate, zero):
    """The initial state of the `x0` protocol of `predict` (after `initial_label(x0)`):
    `"estimate"`: `estimate(w)` on the first `w` samples (`init_samples`, default all
    `n_samples`), `"zero"`: `zero`, an array: itself; `init_samples` is checked first."""
    check_init_samples(init_samples, n_samples)
    if not isinstance(x0, str):
        return x0
    if x0 == "zero":
        return zero
    return estimate(n_samples if init_samples is None else int(init_samples))


def _free_run(A, B, C, D, u, x0):
    def step(x, ut):
        return A @ x + B @ ut, C @ x + D @ ut

    _, y = jax.lax.scan(step, x0, u)
    return y


def _one_step_states(A, B, C, D, K, u, y, x0):
    """Predictor states x(t|t-1), t = 0..N-1 (x(0|-1) = x0)."""
    Ak, Bk = A - K @ C, B - K @ D

    def step(x, uy):
        ut, yt = uy
        return Ak @ x + Bk @ ut + K @ yt, x

    _, xs = jax.lax.scan(step, x0, (u, y))
    return xs


@eqx.filter_jit
def _predict(A, B, C, D, K, u, y, x0, horizon: int | None):
    if horizon is None:
        return _free_run(A, B, C, D, u, x0)
    xp = _one_step_states(A, B, C, D, K, u, y, x0)
    if horizon == 1:
        return xp @ C.T + u @ D.T
    n = u.shape[0]
    k = horizon
    if k > n:
        return _free_run(A, B, C, D, u, x0)
    m = n - k + 1

    def body(j, Z):
        uj = jax.lax.dynamic_slice_in_dim(u, j, m, axis=0)
        return Z @ A.T + uj @ B.T

    Z = jax.lax.fori_loop(0, k - 1, body, xp[:m])
    tail = Z @ C.T + u[k - 1 :] @ D.T
    head = _free_run(A, B, C, D, u[: k - 1], x0)
    return jnp.concatenate([head, tail], axis=0)


@eqx.filter_jit
def _estimate_x0(A, B, C, D, K, u, y, horizon: int | None):
    n = A.shape[0]
    z = jnp.zeros(n, A.dtype)
    if horizon is not None and horizon > u.shape[0]:
        horizon = None
    y0 = _predict(A, B, C, D, K, u, y, z, horizon)
    J = jax.jacfwd(lambda x: _predict(A, B, C, D, K, u, y, x, horizon))(z)  # (N, n_y, n)
    r = (y - y0).reshape(-1)
    Jm = J.reshape(-1, n)
    # Scaled least squares (columns can differ by orders of magnitude).
    s = jnp.linalg.norm(Jm, axis=0)
    s = jnp.where(s > 0, s, 1.0)
    x, *_ = jnp.linalg.lstsq(Jm / s, r)
    return x / s


class LinearPredictor(eqx.Module):
    """Base of the linear models (`StateSpaceModel`, `PolyModel`): simulation and
    prediction, written once, on the innovation form `to_ss()`."""

    @abc.abstractmethod
    def to_ss(self) -> StateSpaceModel:
        """The innovation-form `StateSpaceModel` with the same input-output and noise behaviour."""

    def predict(
        self,
        data: IOData,
        *,
        horizon: int | None = 1,
        x0="estimate",
        init_samples: int | None = None,
    ) -> Array:
        """Model output on `data`: `horizon=None` free run, `1` one-step, `k` k-step ahead.

        A `k`-step prediction of `y[t]` uses measured outputs up to `t - k` (the Kalman
        predictor with gain `K`), then the model alone; the first `k - 1` samples have no
        such data and are the free run from `x0`. `x0`: `"estimate"` (least squares on this
        record, as MATLAB's `compare`; or on its first `init_samples` samples only, the
        fair match to a NARX model's measured initial lags), `"zero"` or an array (n_x,)
        (of a `PolyModel`: the state of its observer canonical form, `to_ss()`).

        **Returns:** `yhat` of shape `(times, n_y)` in output units.
        """
        ss = self.to_ss()
        horizon_label(horizon)
        initial_label(x0)
        u, y = ss._uy(data)
        h = None if horizon is None else int(horizon)
        x0 = initial_state(
            x0, init_samples, data.n_samples,
            lambda w: _estimate_x0(ss.A, ss.B, ss.C, ss.D, ss.K, u[:w], y[:w], h),
            jnp.zeros(ss.n_x, ss.A.dtype),
        )  # fmt: skip
        x0 = jnp.asarray(x0, ss.A.dtype)
        if x0.shape != (ss.n_x,):
            raise ValueError(f"`x0` must have shape ({ss.n_x},); got {x0.shape}")
        return ss.y0 + _predict(ss.A, ss.B, ss.C, ss.D, ss.K, u, y, x0, h)

    def simulate(self, u: Float[Array, "times n_u"], *, x0=None) -> Array:
        """Free-run output for input samples `u` (in input units), from `x0` (default 0)."""
        ss = self.to_ss()
        u = jnp.asarray(u, ss.A.dtype)
        if u.ndim != 2 or u.shape[1] != ss.B.shape[1]:
            raise ValueError(f"`u` must have shape (times, {ss.B.shape[1]}); got {u.shape}")
        x0 = jnp.zeros(ss.n_x, ss.A.dtype) if x0 is None else jnp.asarray(x0, ss.A.dtype)
        return ss.y0 + _free_run(ss.A, ss.B, ss.C, ss.D, u - ss.u0, x0)


class StateSpaceModel(LinearPredictor):
    r"""Discrete-time linear model in innovation form, operating point `(u0, y0)`.

    $$x_{t+1} = A x_t + B (u_t - u_0) + K e_t,\quad y_t = y_0 + C x_t + D (u_t - u_0) + e_t$$

    **Fields:** `A` (n_x, n_x), `B` (n_x, n_u), `C` (n_y, n_x), `D` (n_y, n_u), `K`
    (n_x, n_y) the noise (Kalman) gain, `noise_cov` (n_y, n_y) the innovation covariance
    $E[e e^T]$ in output units squared, `u0`, `y0` the operating point (zero unless the
    identifier was asked to `detrend`), `dt` the sample time (s), `singular_values` of the
    subspace step (empty for models not from `n4sid`), `method` (str).
    """

    A: Float[Array, "n_x n_x"] = eqx.field(converter=float_array)
    B: Float[Array, "n_x n_u"] = eqx.field(converter=float_array)
    C: Float[Array, "n_y n_x"] = eqx.field(converter=float_array)
    D: Float[Array, "n_y n_u"] = eqx.field(converter=float_array)
    K: Float[Array, "n_x n_y"] = eqx.field(converter=float_array)
    noise_cov: Float[Array, "n_y n_y"] = eqx.field(converter=float_array)
    u0: Float[Array, " n_u"] = eqx.field(converter=float_array)
    y0: Float[Array, " n_y"] = eqx.field(converter=float_array)
    dt: float = eqx.field(static=True)
    singular_values: Float[Array, " n_sv"] = eqx.field(converter=float_array, default=())
    method: str = eqx.field(static=True, default="")

    @property
    def n_x(self) -> int:
        return int(self.A.shape[0])

    @property
    def poles(self) -> Array:
        """Eigenvalues of `A` (discrete-time poles)."""
        return jnp.asarray(np.linalg.eigvals(np.asarray(self.A)))

    def _uy(self, data: IOData):
        if data.n_u != self.B.shape[1] or data.n_y != self.C.shape[0]:
            raise ValueError(
                f"`data` must have n_u={self.B.shape[1]}, n_y={self.C.shape[0]}; got "
                f"n_u={data.n_u}, n_y={data.n_y} ({data.source})"
            )
        return data.u - self.u0, data.y - self.y0

    def to_ss(self) -> StateSpaceModel:
        """The model itself (it is the innovation form)."""
        return self
