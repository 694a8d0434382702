r"""Neural state-space identifier structured as two tanks in series (monotone outflow nets).

A continuous-time model whose *structure* is the physics of a cascade of two tanks,
with the unknown functions learned by small monotone networks:

$$\dot x_1 = -f_1(x_1) + g(u),\qquad \dot x_2 = f_1(x_1) - f_2(x_2),\qquad \hat y = x_2$$

- $x_1$, $x_2$: contents of the upper and lower tank, both in output units (V of the
  level sensor; $x_1$ is the upper tank's water expressed as the lower tank's level it
  would fill). $u$: pump input (V), held constant over each sample (zero-order hold).
- $f_i$ (V/s): the outflow of tank $i$, the Torricelli term plus a monotone network,
  $f_i(x) = r\,[\,k_i\sqrt{\max(x,0)} + \lambda_i (z - z_0) + \sum_j a_{ij}(\sigma_j(w_{ij}
  z + b_{ij}) - \sigma_j(w_{ij} z_0 + b_{ij}))]$, $z = (x - m)/s$ ($m$, $s$: mean and
  standard deviation of the training output, $z_0$ the $z$ of an empty tank), with
  $k_i, \lambda_i, a_{ij}, w_{ij} > 0$ (softplus of free parameters) and increasing
  units $\sigma_j$ (tanh, or half tanh and half softplus: `activation="mixed"`), so
  that each $f_i$ increases with the level and $f_i(0) = 0$: more water, more
  outflow; no water, no outflow. Steep units bend the outflow up near the rim, which
  is how the overflow (a hard nonlinearity of the cascaded-tanks rig: water leaving
  the system) is represented; water that overflows the upper tank *into* the lower
  one is part of $f_1$. $r = 0.01\ \mathrm{s^{-1}}$ is a fixed rate scale that makes
  the free parameters $O(1)$.
- $g(u) = r\,\kappa\,u$, $\kappa > 0$: the pump flow is linear in its voltage (no
  network on the input): this is what makes the model extrapolate sensibly to inputs
  outside the training range, where a network in $u$ has no data to follow.

The discrete model is the classical Runge-Kutta map (RK4) over one sample with the
input held, in `substeps` equal steps: $x_{t+1} = \Phi_{\Delta t}(x_t, u_t)$. The
model *is* this map (as in SUBNET-style neural state-space identification); it is
written as a `lax.scan`, not through seajax's diffrax adapter, because training
needs forward-mode Jacobians of the whole simulated trajectory at every epoch, which a
fixed-grid scan gives cheaply and exactly; the tests check that the map agrees with
`seajax._plant.simulate.integrate` (adaptive Tsit5) on the same vector field.

Training minimises the free-run **simulation** error on the estimation block
(output-error model; the block's initial state is a trained parameter) by
Levenberg-Marquardt, written as the same MATLAB-`trainlm` loop as `seajax.ident.nn`
(Marquardt's $\mu$ schedule, Cholesky solve from lineax) because early stopping on
the validation block between LM steps is not something `optimistix.least_squares`
offers; the validation criterion is the free-run RMSE from an initial state estimated
on the block's first `init_samples` samples, exactly the rule `compare` applies to
every model. That small initial-state problem is solved by
`optimistix.LevenbergMarquardt`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, PRNGKeyArray

from ._checks import require_ints
from ._data import IOData, float_array
from ._early_stopping import TrainingResult
from ._lm import check_blocks, check_init_window, train_output_error
from ._statespace import horizon_label, initial_label, initial_state

__all__ = ["CascadeParams", "NSSModel", "NSSFit", "nss"]

RATE = 0.01  # 1/s, the fixed rate scale r of the vector field


def _mixed(a):
    """First half of the units tanh (saturating steps), second half softplus (ramps)."""
    h = a.shape[-1] // 2
    return jnp.concatenate([jnp.tanh(a[..., :h]), jax.nn.softplus(a[..., h:])], axis=-1)


_ACTIVATIONS = {"tanh": jnp.tanh, "mixed": _mixed}


def _inv_softplus(y):
    return np.log(np.expm1(y))


class CascadeParams(eqx.Module):
    r"""The trained (free, unconstrained) parameters of `NSSModel`; row `i` is tank `i + 1`.

    Positive quantities are `softplus` of these: `torricelli` $k_i$ (V$^{1/2}$, times
    $r$ per s), `linear` $\lambda_i$, `out_weight` $a_{ij}$, `in_weight` $w_{ij}$;
    `bias` $b_{ij}$ is free; `pump` $\kappa$ (1/s after $r$, per V).
    """

    torricelli: Float[Array, " 2"] = eqx.field(converter=float_array)
    linear: Float[Array, " 2"] = eqx.field(converter=float_array)
    in_weight: Float[Array, "2 hidden"] = eqx.field(converter=float_array)
    bias: Float[Array, "2 hidden"] = eqx.field(converter=float_array)
    out_weight: Float[Array, "2 hidden"] = eqx.field(converter=float_array)
    pump: Float[Array, ""] = eqx.field(converter=float_array)


class NSSModel(eqx.Module):
    r"""An identified two-tank neural state-space model (see the module docstring).

    `predict(data, horizon=None, x0=..., init_samples=...)` follows the protocol of the
    linear models (`StateSpaceModel.predict`), so `compare` scores it with the same
    rule: `x0="estimate"` fits the initial state $(x_1, x_2)$ (V) by regularised
    nonlinear least squares on the first `init_samples` samples.

    **Fields:** `params` (`CascadeParams`), `level_mean`, `level_std` (V, the $m$, $s$
    of the network input), `dt` (s), `substeps` (RK4 steps per sample), `activation`
    ("mixed" | "tanh", see `nss`), `x0_prior` (weight of the initial-state prior, see
    `estimate_x0`).
    """

    params: CascadeParams
    level_mean: Float[Array, ""] = eqx.field(converter=float_array)
    level_std: Float[Array, ""] = eqx.field(converter=float_array)
    dt: float = eqx.field(static=True)
    substeps: int = eqx.field(static=True)
    activation: str = eqx.field(static=True, default="mixed")
    x0_prior: float = eqx.field(static=True, default=1e-2)

    n_x = 2
    n_u = 1
    n_y = 1

    def outflow(self, x: Float[Array, " 2"]) -> Float[Array, " 2"]:
        """$(f_1(x_1), f_2(x_2))$ in V/s: monotone increasing, zero for an empty tank."""
        p = self.params
        sp = jax.nn.softplus
        z = (x - self.level_mean) / self.level_std
        z0 = -self.level_mean / self.level_std
        w = sp(p.in_weight)
        act = _ACTIVATIONS[self.activation]
        units = act(w * z[:, None] + p.bias) - act(w * z0 + p.bias)
        net = sp(p.linear) * (z - z0) + jnp.sum(sp(p.out_weight) * units, axis=1)
        pos = x > 0.0  # the double `where` keeps the derivative finite for x <= 0
        root = jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)
        return RATE * (sp(p.torricelli) * root + net)

    def inflow(self, u: Float[Array, ""]) -> Float[Array, ""]:
        """$g(u) = r \\kappa u$ (V/s): pump flow, linear in the pump voltage `u` (V)."""
        return RATE * jax.nn.softplus(self.params.pump) * u

    def vector_field(self, t, x: Float[Array, " 2"], u: Float[Array, ""]) -> Float[Array, " 2"]:
        """$\\dot x = (-f_1(x_1) + g(u),\\ f_1(x_1) - f_2(x_2))$, V/s (`t` unused)."""
        f = self.outflow(x)
        return jnp.stack([self.inflow(u) - f[0], f[0] - f[1]])

    def step(self, x: Float[Array, " 2"], u: Float[Array, ""]) -> Float[Array, " 2"]:
        """One sample: `substeps` RK4 steps of $\\Delta t$/`substeps` with `u` held."""
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            k1 = self.vector_field(0.0, x, u)
            k2 = self.vector_field(0.0, x + 0.5 * h * k1, u)
            k3 = self.vector_field(0.0, x + 0.5 * h * k2, u)
            k4 = self.vector_field(0.0, x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def states(self, u: Float[Array, "times 1"], x0: Float[Array, " 2"]) -> Array:
        """States $x_t$ (times, 2) for inputs `u` (V), $x_0$ = `x0` (V)."""
        return _states(self, jnp.asarray(u, self.level_mean.dtype), jnp.asarray(x0))

    def simulate(self, u: Float[Array, "times 1"], *, x0: Float[Array, " 2"]) -> Array:
        """Free-run output $\\hat y_t = x_{2,t}$ (times, 1), V, from the state `x0` (V)."""
        u = jnp.asarray(u, self.level_mean.dtype)
        if u.ndim != 2 or u.shape[1] != 1:
            raise ValueError(f"`u` must have shape (times, 1); got {u.shape}")
        x0 = jnp.asarray(x0, self.level_mean.dtype)
        if x0.shape != (2,):
            raise ValueError(f"`x0` must have shape (2,); got {x0.shape}")
        return _states(self, u, x0)[:, 1:2]

    def estimate_x0(self, u: Float[Array, "times 1"], y: Float[Array, "times 1"]) -> Array:
        r"""Initial state from a record: $\min_{x_0} \sum_t (\hat y_t - y_t)^2/s^2 +
        \rho^2 \|x_0 - (y_0, y_0)\|^2/s^2$ ($\rho$ = `x0_prior`).

        The prior (both tanks at the first measured level) keeps the upper tank's
        content, barely observable over a few samples, well posed. Solved by
        `optimistix.LevenbergMarquardt` (at most 100 steps; an unconverged solve keeps
        its last iterate: the estimate is a starting point, scored with the rest).
        **Returns:** $x_0$ (V).
        """
        return _estimate_x0(self, jnp.asarray(u), jnp.asarray(y))

    def predict(
        self,
        data: IOData,
        *,
        horizon: int | None = None,
        x0="estimate",
        init_samples: int | None = None,
    ) -> Array:
        """Free-run output on `data` (times, 1), V; the protocol of `StateSpaceModel.predict`.

        `horizon` must be `None` (an output-error model has no predictor); `x0`:
        `"estimate"` (on the first `init_samples` samples, or the whole record),
        `"zero"` or an array (2,) in V.
        """
        horizon_label(horizon)
        if horizon is not None:
            raise ValueError(
                f"`horizon` for an NSSModel must be None (free-run simulation); got {horizon!r}"
            )
        initial_label(x0)
        if data.n_u != 1 or data.n_y != 1:
            raise ValueError(f"`data` must have n_u=1, n_y=1; got {data.n_u}, {data.n_y}")
        x0 = initial_state(
            x0, init_samples, data.n_samples,
            lambda w: self.estimate_x0(data.u[:w], data.y[:w]), jnp.zeros(2, self.level_mean.dtype),
        )  # fmt: skip
        return self.simulate(data.u, x0=x0)


@eqx.filter_jit
def _states(model: NSSModel, u, x0):
    def body(x, ut):
        return model.step(x, ut[0]), x

    _, xs = jax.lax.scan(body, x0, u)
    return xs


def _x0_residuals(x0, args):
    model, u, y = args
    yh = _states(model, u, x0)[:, 1]
    guess = jnp.stack([y[0, 0], y[0, 0]])
    return jnp.concatenate(
        [(yh - y[:, 0]) / model.level_std, model.x0_prior * (x0 - guess) / model.level_std]
    )


@eqx.filter_jit
def _estimate_x0(model: NSSModel, u, y):
    guess = jnp.stack([y[0, 0], y[0, 0]])
    sol = optx.least_squares(
        _x0_residuals,
        optx.LevenbergMarquardt(rtol=1e-8, atol=1e-8),
        guess,
        args=(model, u, y),
        max_steps=100,
        throw=False,
    )
    return sol.value


class NSSFit(TrainingResult):
    """Result of `nss`: the model (best-validation parameters) and the training history.

    `train_rmse`, `val_rmse` (V): per epoch, the free-run RMSE on the estimation block
    and on the validation block (initial state from its first `init_samples` samples,
    those not scored); NaN after the stop. `x0_train` (V): the trained initial state of
    the estimation block. `epochs_run`, `best_epoch`, `stop_reason` ("max_epochs",
    "validation" (`max_fail` epochs without a new best), "mu_max", "min_grad").
    """

    model: NSSModel
    x0_train: Float[Array, " 2"]
    train_rmse: Float[Array, " epochs"]
    val_rmse: Float[Array, " epochs"]
    epochs_run: Array
    best_epoch: Array
    stop_code: Array


def nss(
    train: IOData,
    validation: IOData,
    *,
    key: PRNGKeyArray,
    hidden: int = 6,
    activation: str = "mixed",
    init: str = "unit",
    substeps: int = 2,
    epochs: int = 600,
    max_fail: int = 150,
    mu: float = 1e-3,
    init_samples: int = 15,
    x0_prior: float = 1e-2,
    min_grad: float = 1e-10,
) -> NSSFit:
    r"""Identify a two-tank neural state-space model (see the module docstring).

    **Arguments:**

    - `train`: the estimation block; `validation`: the early-stopping block (SISO
      `IOData` each, same `dt`; input the pump voltage, output the lower-tank level).
    - `key`: initialisation of the tanh units (explicit; same key, same model).
    - `hidden`: units per outflow network (`hidden = 0`: Torricelli plus linear).
    - `activation`: "mixed" (the first `hidden // 2` units tanh, the rest softplus:
      saturating steps and convex ramps, the overflow's wall among them) or "tanh".
    - `substeps`: RK4 steps per sample of the discrete map.
    - `epochs`: most Levenberg-Marquardt epochs; `max_fail`: stop after this many
      epochs without a new best validation RMSE (and return the best; a simulation-error
      fit wanders through long plateaus, hence the patience); `mu`: initial
      damping; `min_grad`: stop when $\|J^Tr\| <$ `min_grad`.
    - `init_samples`: samples at the start of the validation block used for its initial
      state and not scored (the rule `compare(..., init_samples=)` applies).
    - `x0_prior`: weight $\rho$ of the initial-state prior (see
      `NSSModel.estimate_x0`).

    - `init`: the pump gain's start, "unit" ($\kappa = 0.97$, i.e. $g(u) \approx
      0.01\,u$ V/s, the same $O(1)$ scale as every other gain) or "steady-state"
      ($\kappa\bar u = k\sqrt{\bar y}$: the initial cascade is at rest at the mean
      training level). A simulation-error fit has local minima, so the start matters;
      `cascaded_tanks_study` tries both and picks on the validation block.

    Initialisation otherwise: $k_i = 2.13$, $\lambda_i \approx 0$, $a_{ij} = 0.01$ (the
    networks start nearly switched off, so training starts from the Torricelli
    cascade), $w_{ij} \sim U(0.5, 3)$, $b_{ij} \sim U(-2, 2)$; the estimation block's
    initial state starts at $(y_0, y_0)$.

    **Returns:** an `NSSFit`.
    """
    check_blocks(train, validation, siso=True)
    require_ints(
        ("hidden", hidden, 0), ("substeps", substeps, 1), ("epochs", epochs, 1),
        ("max_fail", max_fail, 1), ("init_samples", init_samples, 1),
    )  # fmt: skip
    check_init_window(init_samples, validation)
    if init not in ("unit", "steady-state"):
        raise ValueError(f"`init` must be 'unit' or 'steady-state'; got {init!r}")
    if activation not in _ACTIVATIONS:
        raise ValueError(f"`activation` must be 'mixed' or 'tanh'; got {activation!r}")
    if not (np.isfinite(x0_prior) and x0_prior >= 0):
        raise ValueError(f"`x0_prior` must be a finite number >= 0; got {x0_prior!r}")
    y = np.asarray(train.y)[:, 0]
    u_mean = float(np.mean(np.asarray(train.u)))
    if init == "steady-state":  # kappa u_mean = k sqrt(y_mean): the mean level is a steady state
        kappa = float(jax.nn.softplus(2.0)) * np.sqrt(max(y.mean(), 1e-3)) / max(abs(u_mean), 1e-3)
    else:
        kappa = float(jax.nn.softplus(0.5))
    k1, k2 = jr.split(key)
    H = int(hidden)
    dtype = jnp.result_type(float)
    params = CascadeParams(
        torricelli=np.full(2, 2.0),
        linear=np.full(2, -12.0),
        in_weight=_inv_softplus(np.asarray(jr.uniform(k1, (2, H), dtype, 0.5, 3.0))),
        bias=jr.uniform(k2, (2, H), dtype, -2.0, 2.0),
        out_weight=np.full((2, H), _inv_softplus(0.01)),
        pump=_inv_softplus(kappa),
    )
    model = NSSModel(
        params=params,
        level_mean=float(y.mean()),
        level_std=float(y.std()) if y.std() > 0 else 1.0,
        dt=float(train.dt),
        substeps=int(substeps),
        activation=activation,
        x0_prior=float(x0_prior),
    )
    x0 = jnp.asarray([y[0], y[0]], dtype)
    # max_fail, mu and min_grad travel as arrays: a new value does not recompile
    num = (jnp.asarray(max_fail), jnp.asarray(mu, dtype), jnp.asarray(min_grad, dtype))
    blocks = (train.u, train.y, validation.u, validation.y)
    best, x0_best, es = _train_lm(model, x0, *blocks, int(init_samples), int(epochs), *num)
    return NSSFit(
        model=best, x0_train=x0_best, train_rmse=es.train, val_rmse=es.val, **es.result_fields()
    )


@eqx.filter_jit
def _train_lm(model, x0, u, y, uv, yv, n_init: int, epochs: int, max_fail, mu0, min_grad):
    s = model.level_std

    def resid(m, x):
        return (_states(m, u, x)[:, 1] - y[:, 0]) / s

    def val_rmse(m):
        xv = _estimate_x0(m, uv[:n_init], yv[:n_init])
        yh = _states(m, uv, xv)[n_init:, 1]
        r = jnp.sqrt(jnp.mean((yh - yv[n_init:, 0]) ** 2))
        return jnp.where(jnp.isfinite(r), r, jnp.inf)

    n_res = y.shape[0]
    return train_output_error(
        model, x0, resid, val_rmse, n_res=n_res, train_metric=lambda c: jnp.sqrt(c / n_res) * s,
        epochs=epochs, max_fail=max_fail, mu0=mu0, min_grad=min_grad,
    )  # fmt: skip
