"""The two-tank neural state-space identifier (`seajax.ident.nss`) against oracles."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from seajax import ident
from seajax._plant.simulate import integrate
from seajax.ident._nss import CascadeParams, NSSModel

DT = 4.0  # s
K1, K2, KAPPA = 0.02, 0.018, 0.015  # V^(1/2)/s, V^(1/2)/s, 1/s: the true cascade


def _true_field(t, x, u):
    f1 = K1 * np.sqrt(max(x[0], 0.0))
    return [KAPPA * u - f1, f1 - K2 * np.sqrt(max(x[1], 0.0))]


def _tanks_record(seed, n, x0):
    """Noise-free two-tank record: SciPy's RK45 at rtol 1e-10, the input held per sample."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(1.5, 4.5, n // 20 + 1), 20)[:n]
    x = np.asarray(x0, float)
    y = np.empty(n)
    for t in range(n):
        y[t] = x[1]
        sol = solve_ivp(_true_field, (0.0, DT), x, args=(u[t],), rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
    return ident.IOData(u, y, DT, source=f"two tanks seed {seed}")


@pytest.fixture(scope="module")
def fitted():
    tr = _tanks_record(0, 400, (5.0, 6.0))
    va = _tanks_record(1, 150, (3.0, 4.0))
    # the steady-state start: from the "unit" start, LM on the simulation error can end in a
    # local minimum on this record (seen for one key of two); four keys from this start
    # all reached a fit of 99.8 %
    fit = ident.nss(tr, va, key=jr.key(0), hidden=2, epochs=150, max_fail=40, init="steady-state")
    return tr, va, fit


@pytest.mark.slow
def test_recovers_known_two_tank_ode(fitted):
    """A record of the true ODE that training never saw: free-run fit above 99 %."""
    _, _, fit = fitted
    te = _tanks_record(2, 200, (4.0, 5.0))
    c = ident.compare(fit.model, te, horizon=None, init_samples=15)
    assert c.scores.horizon == "free-run" and c.scores.skip == 15
    assert "first 15 samples" in c.scores.initial
    assert float(c.scores.fit[0]) > 99.0  # percent (measured 99.84)
    assert float(c.scores.rmse[0]) < 0.005  # V (measured 3.6e-4; the level swings over 4 V)
    # the learned outflow of tank 2 follows Torricelli's 0.018 sqrt(x) within 3 %
    xs = jnp.linspace(2.0, 9.0, 8)
    f2 = jax.vmap(lambda v: fit.model.outflow(jnp.stack([v, v]))[1])(xs)
    np.testing.assert_allclose(np.asarray(f2), K2 * np.sqrt(np.asarray(xs)), rtol=0.03)


def test_history_and_early_stopping(fitted):
    _, va, fit = fitted
    n, b = int(fit.epochs_run), int(fit.best_epoch)
    assert 1 <= b <= n <= 150
    assert np.all(np.isnan(np.asarray(fit.val_rmse)[n:]))
    # the returned model is the best-validation one, scored with the rule of `compare`
    c = ident.compare(fit.model, va, horizon=None, init_samples=15)
    np.testing.assert_allclose(float(c.scores.rmse[0]), float(fit.val_rmse[b - 1]), rtol=1e-6)
    assert fit.stop_reason in ("max_epochs", "validation", "mu_max", "min_grad")


@pytest.mark.slow
def test_discrete_map_matches_diffrax(fitted):
    """The RK4 map (2 steps of 2 s, input held) against adaptive Tsit5 on the same field."""
    _, _, fit = fitted
    m = fit.model
    u = jnp.asarray(np.r_[np.full(10, 4.0), np.full(10, 1.5)])
    ts = DT * jnp.arange(21.0)

    def field(t, x, args):
        k = jnp.clip(jnp.floor(t / DT).astype(int), 0, u.shape[0] - 1)
        return m.vector_field(t, x, args[k])

    x0 = jnp.asarray([5.0, 6.0])
    ref = integrate(field, x0, ts, u, rtol=1e-10, atol=1e-12, jump_ts=ts)
    got = m.states(u[:, None], x0)
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref[:-1]), atol=1e-5)  # V


@pytest.mark.slow
def test_outflow_monotone_and_zero_when_empty():
    """Any parameters: f_i(0) = 0 and f_i nondecreasing (positive weights), both activations."""
    xs = jnp.linspace(0.0, 15.0, 301)
    for act in ("mixed", "tanh"):
        for k in jr.split(jr.key(2), 3):  # random free parameters
            ks = jr.split(k, 6)
            params = CascadeParams(
                torricelli=3.0 * jr.normal(ks[0], (2,)),
                linear=3.0 * jr.normal(ks[1], (2,)),
                in_weight=3.0 * jr.normal(ks[2], (2, 4)),
                bias=3.0 * jr.normal(ks[3], (2, 4)),
                out_weight=3.0 * jr.normal(ks[4], (2, 4)),
                pump=jr.normal(ks[5], ()),
            )
            m = NSSModel(
                params=params, level_mean=5.0, level_std=2.0, dt=DT, substeps=2, activation=act
            )
            f = np.asarray(jax.vmap(lambda v, m=m: m.outflow(jnp.stack([v, v])))(xs))
            np.testing.assert_allclose(f[0], 0.0, atol=1e-12)
            assert np.all(np.diff(f, axis=0) >= -1e-12)
            assert np.all(f[-1] > 0.0)


@pytest.mark.slow
def test_estimate_x0_recovers_the_state(fitted):
    """Without the prior, x0 from 15 noise-free samples of the model's own output."""
    _, _, fit = fitted
    m = fit.model
    m0 = NSSModel(
        params=m.params,
        level_mean=m.level_mean,
        level_std=m.level_std,
        dt=m.dt,
        substeps=m.substeps,
        activation=m.activation,
        x0_prior=0.0,
    )
    u = jnp.full((15, 1), 3.5)
    x_true = jnp.asarray([7.0, 4.0])
    y = m0.simulate(u, x0=x_true)
    np.testing.assert_allclose(np.asarray(m0.estimate_x0(u, y)), np.asarray(x_true), atol=1e-4)


def test_same_key_same_model(fitted):
    tr, va, _ = fitted
    kw = dict(hidden=2, epochs=150, max_fail=2, init="steady-state")  # the fixture's shapes
    a = ident.nss(tr, va, key=jr.key(3), **kw)
    b = ident.nss(tr, va, key=jr.key(3), **kw)
    c = ident.nss(tr, va, key=jr.key(4), **kw)
    for x, y in zip(jax.tree_util.tree_leaves(a.model), jax.tree_util.tree_leaves(b.model)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(a.val_rmse), np.asarray(b.val_rmse))
    assert not np.array_equal(np.asarray(a.model.params.bias), np.asarray(c.model.params.bias))


def test_bad_arguments(fitted):
    tr, va, fit = fitted
    mimo = ident.IOData(np.zeros((50, 2)), np.zeros((50, 1)), DT)
    with pytest.raises(ValueError, match=r"`train` must be SISO"):
        ident.nss(mimo, va, key=jr.key(0))
    with pytest.raises(ValueError, match=r"`validation` must be one IOData; got tuple"):
        ident.nss(tr, (va, va), key=jr.key(0))
    other = ident.IOData(np.asarray(va.u), np.asarray(va.y), 1.0)
    with pytest.raises(ValueError, match=r"same dt; got 4.0 and 1.0"):
        ident.nss(tr, other, key=jr.key(0))
    with pytest.raises(ValueError, match=r"`hidden` must be an int >= 0; got -1"):
        ident.nss(tr, va, key=jr.key(0), hidden=-1)
    with pytest.raises(ValueError, match=r"`substeps` must be an int >= 1; got 0"):
        ident.nss(tr, va, key=jr.key(0), substeps=0)
    with pytest.raises(ValueError, match=r"`init` must be 'unit' or 'steady-state'; got 'zero'"):
        ident.nss(tr, va, key=jr.key(0), init="zero")
    with pytest.raises(ValueError, match=r"`activation` must be 'mixed' or 'tanh'; got 'relu'"):
        ident.nss(tr, va, key=jr.key(0), activation="relu")
    with pytest.raises(ValueError, match=r"`init_samples` must be < the validation length 150"):
        ident.nss(tr, va, key=jr.key(0), init_samples=150)
    with pytest.raises(ValueError, match=r"`x0_prior` must be a finite number >= 0; got -1"):
        ident.nss(tr, va, key=jr.key(0), x0_prior=-1.0)
    with pytest.raises(ValueError, match=r"must be None \(free-run simulation\); got 1"):
        ident.compare(fit.model, va, horizon=1)
    with pytest.raises(ValueError, match=r"`x0` must be 'estimate', 'zero' or an array"):
        fit.model.predict(va, x0="data")
    with pytest.raises(ValueError, match=r"`init_samples` must be an int in \[1, 150\]"):
        fit.model.predict(va, init_samples=0)
    with pytest.raises(ValueError, match=r"`u` must have shape \(times, 1\); got \(5,\)"):
        fit.model.simulate(jnp.ones(5), x0=jnp.ones(2))
    with pytest.raises(ValueError, match=r"`x0` must have shape \(2,\); got \(3,\)"):
        fit.model.simulate(jnp.ones((5, 1)), x0=jnp.ones(3))
