r"""A general neural state-space identifier: a linear state space plus a state network.

In the style of SUBNET (Beintema, Toth & Schoukens 2021) for any number of inputs and
outputs, in standardised units ($\tilde u = (u - \bar u)/s_u$, $\tilde y = (y - \bar
y)/s_y$ of the estimation block):

$$x_{t+1} = A x_t + B \tilde u_t + W_2 \tanh(W_1 z_t + b_1),\qquad \tilde y_t = C x_t,$$

where the network sees $z_t = [x_t; \tilde u_t]$ (`nonlinear="all"`) or only the model's
output $z_t = C x_t$ (`nonlinear="outputs"`): a linear state space with a static
nonlinearity of its output fed back (a nonlinear LFR, the Lur'e form), linear in the
input, as NARX's `nonlinear="outputs"` is. The second form extrapolates in the input
as a linear model does and is nonlinear only in the range its output covered; on the
cascaded tanks, whose last block drives the pump below any input of the estimation
block, it is what holds up in free run (DESIGN.md, "Identification").

- **Start**: $A, B, C$ from `n4sid` (order `n_x`, stable $A$) on the standardised block,
  so training starts from the best linear model and the network only learns what it
  misses; $W_1 \sim N(0, 1/\text{fan-in})$ scaled by `init_scale`, $W_2$ 100x smaller.
- **Encoder of the initial state**: the state of a record is estimated from its first
  `init_samples` samples, $\min_{x_0} \sum_t \|\hat{\tilde y}_t - \tilde y_t\|^2 +
  \rho^2\|x_0 - x_{lin}\|^2$, started at (and regularised towards, weight $\rho$ =
  `x0_prior`) the linear part's least-squares initial state $x_{lin}$
  (`optimistix.LevenbergMarquardt`): the rule `compare(..., init_samples=)` applies to
  every model.
- **Training**: Levenberg-Marquardt on the free-run **simulation** error of the
  estimation block (its initial state a trained parameter), early stopping on the
  validation block's free run (the `trainlm` loop of `ident.nn`); `neural_ss` returns the
  best-validation parameters.

For a system whose physics is known, the two-tank model `ident.nss` is the structured
form of the same idea; `identify(..., models=("nss",), nss_structure="cascade")` uses it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, PRNGKeyArray

from ._checks import check_nonlinear, require_ints
from ._data import IOData, float_array
from ._early_stopping import TrainingResult
from ._lm import check_blocks, check_init_window, train_output_error
from ._statespace import horizon_label, initial_label, initial_state
from ._subspace import n4sid

__all__ = ["NeuralSSParams", "NeuralSSModel", "NeuralSSFit", "neural_ss"]


class NeuralSSParams(eqx.Module):
    """The trained parameters of `NeuralSSModel` (standardised units; module doc)."""

    A: Float[Array, "n_x n_x"] = eqx.field(converter=float_array)
    B: Float[Array, "n_x n_u"] = eqx.field(converter=float_array)
    C: Float[Array, "n_y n_x"] = eqx.field(converter=float_array)
    W1: Float[Array, "hidden n_in"] = eqx.field(converter=float_array)  # n_in: module doc
    b1: Float[Array, " hidden"] = eqx.field(converter=float_array)
    W2: Float[Array, "n_x hidden"] = eqx.field(converter=float_array)


class NeuralSSModel(eqx.Module):
    """A general neural state-space model (module doc); `predict` follows the protocol of
    the linear models, so `compare` scores it with the same rule.

    **Fields:** `params` (`NeuralSSParams`), `u_mean`, `u_std`, `y_mean`, `y_std` (the
    standardisation), `dt` (s), `x0_prior` (weight of the encoder's prior), `nonlinear`
    (what the state network sees, `_checks.NONLINEAR_INPUTS`).
    """

    params: NeuralSSParams
    u_mean: Float[Array, " n_u"] = eqx.field(converter=float_array)
    u_std: Float[Array, " n_u"] = eqx.field(converter=float_array)
    y_mean: Float[Array, " n_y"] = eqx.field(converter=float_array)
    y_std: Float[Array, " n_y"] = eqx.field(converter=float_array)
    dt: float = eqx.field(static=True)
    x0_prior: float = eqx.field(static=True, default=1e-2)
    nonlinear: str = eqx.field(static=True, default="all")

    @property
    def n_x(self) -> int:
        return self.params.A.shape[0]

    def step(self, x, ut):
        """One sample in standardised units: `(x, u~) -> x_next`."""
        p = self.params
        z = p.C @ x if self.nonlinear == "outputs" else jnp.concatenate([x, ut])
        return p.A @ x + p.B @ ut + p.W2 @ jnp.tanh(p.W1 @ z + p.b1)

    def _states(self, u, x0):
        ut = (u - self.u_mean) / self.u_std

        def body(x, uk):
            return self.step(x, uk), x

        return jax.lax.scan(body, x0, ut)[1]

    def simulate(self, u: Float[Array, "times n_u"], *, x0: Float[Array, " n_x"]) -> Array:
        """Free-run output (times, n_y) in output units from the state `x0`."""
        u = jnp.asarray(u, self.y_mean.dtype)
        if u.ndim != 2 or u.shape[1] != self.u_mean.shape[0]:
            raise ValueError(f"`u` must have shape (times, {self.u_mean.shape[0]}); got {u.shape}")
        x0 = jnp.asarray(x0, self.y_mean.dtype)
        if x0.shape != (self.n_x,):
            raise ValueError(f"`x0` must have shape ({self.n_x},); got {x0.shape}")
        return _output(self, u, x0)

    def estimate_x0(self, u: Float[Array, "times n_u"], y: Float[Array, "times n_y"]) -> Array:
        """The encoder: the initial state from a record's first samples (module doc)."""
        return _estimate_x0(self, jnp.asarray(u), jnp.asarray(y))

    def predict(self, data: IOData, *, horizon: int | None = None, x0="estimate",
                init_samples: int | None = None) -> Array:  # fmt: skip
        """Free-run output on `data` (times, n_y); the protocol of `StateSpaceModel.predict`
        (`horizon` must be `None`: an output-error model has no predictor)."""
        horizon_label(horizon)
        if horizon is not None:
            raise ValueError(f"`horizon` for a NeuralSSModel must be None; got {horizon!r}")
        initial_label(x0)
        if data.n_u != self.u_mean.shape[0] or data.n_y != self.y_mean.shape[0]:
            raise ValueError(
                f"`data` must have n_u={self.u_mean.shape[0]}, n_y={self.y_mean.shape[0]}; got "
                f"{data.n_u}, {data.n_y}"
            )
        x0 = initial_state(
            x0, init_samples, data.n_samples,
            lambda w: self.estimate_x0(data.u[:w], data.y[:w]),
            jnp.zeros(self.n_x, self.y_mean.dtype),
        )  # fmt: skip
        return self.simulate(data.u, x0=x0)


@eqx.filter_jit
def _output(model: NeuralSSModel, u, x0):
    return model.y_mean + model.y_std * (model._states(u, x0) @ model.params.C.T)


def _linear_x0(model: NeuralSSModel, u, y):
    """Least-squares initial state of the linear part over the record (the prior)."""
    p = model.params
    ut = (u - model.u_mean) / model.u_std
    yt = (y - model.y_mean) / model.y_std

    def body(x, uk):
        return p.A @ x + p.B @ uk, p.C @ x

    y0 = jax.lax.scan(body, jnp.zeros(p.A.shape[0], p.A.dtype), ut)[1]
    # the free response to x0: C A^t x0
    def resp(x):
        return jax.lax.scan(lambda z, _: (p.A @ z, p.C @ z), x, None, length=u.shape[0])[1]

    J = jax.jacfwd(resp)(jnp.zeros(p.A.shape[0], p.A.dtype)).reshape(-1, p.A.shape[0])
    return jnp.linalg.lstsq(J, (yt - y0).reshape(-1))[0]


def _x0_residuals(x0, args):
    model, u, y, prior = args
    yh = model._states(u, x0) @ model.params.C.T
    yt = (y - model.y_mean) / model.y_std
    return jnp.concatenate([(yh - yt).reshape(-1), model.x0_prior * (x0 - prior)])


@eqx.filter_jit
def _estimate_x0(model: NeuralSSModel, u, y):
    prior = _linear_x0(model, u, y)
    solver = optx.LevenbergMarquardt(rtol=1e-8, atol=1e-8)
    sol = optx.least_squares(_x0_residuals, solver, prior, args=(model, u, y, prior),
                             max_steps=100, throw=False)  # fmt: skip
    return sol.value


class NeuralSSFit(TrainingResult):
    """Result of `neural_ss`: the model (best-validation parameters) and its training
    history (`train_rmse`, `val_rmse` in standardised units, per epoch; NaN after the
    stop), `x0_train` (the estimation block's trained initial state), `epochs_run`,
    `best_epoch`, `stop_reason`."""

    model: NeuralSSModel
    x0_train: Float[Array, " n_x"]
    train_rmse: Float[Array, " epochs"]
    val_rmse: Float[Array, " epochs"]
    epochs_run: Array
    best_epoch: Array
    stop_code: Array


def neural_ss(
    train: IOData,
    validation: IOData,
    *,
    key: PRNGKeyArray,
    n_x: int = 2,
    hidden: int = 10,
    epochs: int = 500,
    max_fail: int = 50,
    mu: float = 1e-3,
    init_samples: int = 10,
    init_scale: float = 1.0,
    x0_prior: float = 1e-2,
    min_grad: float = 1e-10,
    nonlinear: str = "all",
) -> NeuralSSFit:
    """Identify a general neural state-space model (module doc).

    **Arguments:** `train` (the estimation block), `validation` (the early-stopping
    block; same `dt` and signals), `key` (the network's start, explicit), `n_x` (states),
    `hidden` (tanh units), `epochs`, `max_fail` (epochs without a new best validation
    free run before stopping), `mu` (initial LM damping), `init_samples` (the encoder's
    window on the validation block, not scored), `init_scale` (of `W1`), `x0_prior`,
    `min_grad`, `nonlinear` (what the state network sees: `"all"`, the state and the
    input, or `"outputs"`, the model's output; module doc).

    **Raises** `ValueError` naming the argument: not `IOData`, different signals or
    `dt`, a bad integer, a validation block no longer than `init_samples`.
    """
    check_blocks(train, validation)
    require_ints(("n_x", n_x, 1), ("hidden", hidden, 1), ("epochs", epochs, 1),
                 ("max_fail", max_fail, 1), ("init_samples", init_samples, 1))  # fmt: skip
    check_init_window(init_samples, validation)
    check_nonlinear(nonlinear)
    u, y = np.asarray(train.u), np.asarray(train.y)
    um, us = u.mean(0), np.where(u.std(0) > 0, u.std(0), 1.0)
    ym, ys = y.mean(0), np.where(y.std(0) > 0, y.std(0), 1.0)
    std = IOData((u - um) / us, (y - ym) / ys, train.dt)
    lin = n4sid(std, int(n_x), stable=True)
    n_in = train.n_y if nonlinear == "outputs" else int(n_x) + train.n_u
    k1, k2 = jr.split(key)
    dtype = jnp.result_type(float)
    W1 = init_scale * jr.normal(k1, (hidden, n_in), dtype) / np.sqrt(n_in)
    params = NeuralSSParams(
        A=lin.A, B=lin.B, C=lin.C, W1=W1, b1=jnp.zeros(hidden, dtype),
        W2=0.01 * jr.normal(k2, (int(n_x), hidden), dtype) / np.sqrt(hidden),
    )  # fmt: skip
    model = NeuralSSModel(params=params, u_mean=um, u_std=us, y_mean=ym, y_std=ys,
                          dt=float(train.dt), x0_prior=float(x0_prior),
                          nonlinear=nonlinear)  # fmt: skip
    x0 = _estimate_x0(model, train.u, train.y)
    num = (jnp.asarray(max_fail), jnp.asarray(mu, dtype), jnp.asarray(min_grad, dtype))
    best, xb, es = _train(model, x0, train.u, train.y, validation.u, validation.y,
                          int(init_samples), int(epochs), *num)  # fmt: skip
    return NeuralSSFit(model=best, x0_train=xb, train_rmse=es.train, val_rmse=es.val,
                       **es.result_fields())  # fmt: skip


@eqx.filter_jit
def _train(model, x0, u, y, uv, yv, n_init: int, epochs: int, max_fail, mu0, min_grad):
    yt = (y - model.y_mean) / model.y_std
    yvt = (yv - model.y_mean) / model.y_std

    def resid(m, x):
        return (m._states(u, x) @ m.params.C.T - yt).reshape(-1)

    def val_rmse(m):
        xv = _estimate_x0(m, uv[:n_init], yv[:n_init])
        yh = m._states(uv, xv)[n_init:] @ m.params.C.T
        r = jnp.sqrt(jnp.mean((yh - yvt[n_init:]) ** 2))
        return jnp.where(jnp.isfinite(r), r, jnp.inf)

    n_res = yt.size
    return train_output_error(
        model, x0, resid, val_rmse, n_res=n_res, train_metric=lambda c: jnp.sqrt(c / n_res),
        epochs=epochs, max_fail=max_fail, mu0=mu0, min_grad=min_grad,
    )  # fmt: skip
