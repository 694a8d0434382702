"""Neural identifiers: NARX on a nonlinear system linear models cannot fit, static 2-15-2, Adam."""

import jax.random as jr
import numpy as np
import pytest

from seajax import ident


def _nonlinear_system(n=1500, seed=0):
    """y(t) = 0.7 y(t-1) + 0.6 tanh(1.5 u(t-1)) - 0.1 y(t-1)|y(t-1)| + small noise."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-2, 2, n // 10), 10)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.7 * y[t - 1] + 0.6 * np.tanh(1.5 * u[t - 1]) - 0.1 * y[t - 1] * abs(y[t - 1])
    y += 0.01 * rng.standard_normal(n)
    return ident.IOData(u, y, 1.0)


@pytest.fixture(scope="module")
def blocks():
    return ident.split(_nonlinear_system())


@pytest.fixture(scope="module")
def narx_fit(blocks):
    tr, va, _ = blocks
    return ident.nn(tr, va, key=jr.key(1), na=2, nb=2, hidden=15, epochs=3000)


@pytest.mark.slow
def test_narx_beats_linear_on_nonlinear_system(blocks, narx_fit):
    tr, va, te = blocks
    f = narx_fit
    assert f.stop_reason == "validation" and int(f.epochs_run) < 3000  # early stopping acted
    c = ident.compare(f.model, te, horizon=None)
    assert float(c.scores.fit[0]) > 97.0  # stated target: > 97 % free run
    assert "initial lags" in c.scores.initial and c.scores.skip == 2
    best_arx = ident.select_order(tr, va, na=(1, 2), nb=(1, 2), criterion="fit").model
    assert float(ident.compare(best_arx, te, horizon=None).scores.fit[0]) < 80.0
    # the free run is the last point of the k-step family: k = n gives the same output
    y_inf = np.asarray(f.model.predict(te, horizon=None))
    y_n = np.asarray(f.model.predict(te, horizon=te.n_samples))
    np.testing.assert_allclose(y_n, y_inf, atol=1e-10)
    # the one-step prediction equals the network applied to measured regressors
    y1 = np.asarray(f.model.predict(te, horizon=1))
    u, y = np.asarray(te.u)[:, 0], np.asarray(te.y)[:, 0]
    t = 10
    phi = np.array([y[t - 1], y[t - 2], u[t - 1], u[t - 2]])
    assert y1[t, 0] == pytest.approx(float(f.model(phi)[0]), abs=1e-12)


def test_lm_history_and_determinism(blocks, narx_fit):
    tr, va, _ = blocks
    f = narx_fit
    n = int(f.epochs_run)
    tl = np.asarray(f.train_loss)[:n]
    assert np.all(np.diff(tl) <= 1e-15)  # LM accepts only steps that lower the cost
    assert np.all(np.isnan(np.asarray(f.train_loss)[n:]))
    assert int(f.best_epoch) == n - 6  # stopped after max_fail = 6 epochs without improvement
    g = ident.nn(tr, va, key=jr.key(1), na=2, nb=2, hidden=15, epochs=3000)
    np.testing.assert_array_equal(np.asarray(g.train_loss)[:n], tl)


@pytest.mark.slow
def test_adam_and_simulation_loss(blocks):
    tr, va, te = blocks
    f = ident.nn(
        tr,
        va,
        key=jr.key(0),
        na=2,
        nb=2,
        hidden=15,
        optimizer="adam",
        epochs=1500,
        learning_rate=1e-2,
    )
    assert float(ident.compare(f.model, te).scores.fit[0]) > 90.0
    g = ident.nn(
        tr,
        va,
        key=jr.key(0),
        na=2,
        nb=2,
        hidden=8,
        loss="simulation",
        epochs=200,
        linear_bypass=True,
    )
    assert g.validate_on == "free-run"
    assert float(ident.compare(g.model, te).scores.fit[0]) > 95.0


@pytest.mark.slow
def test_static_2_15_2_network():
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, (800, 2))
    y = np.stack([np.tanh(2 * u[:, 0]) * u[:, 1], u[:, 0] ** 2 - 0.5 * u[:, 1]], 1)
    tr, va, te = ident.split(ident.IOData(u, y, 0.01))
    f = ident.nn(tr, va, key=jr.key(0), structure="static", hidden=15, epochs=300)
    m = f.model
    assert (
        m.mlp.in_size == 2 and m.mlp.out_size == 2 and m.mlp.width_size == 15 and m.mlp.depth == 1
    )
    c = ident.compare(m, te)
    assert np.all(np.asarray(c.scores.fit) > 97.0)
    assert "static network" in c.scores.horizon


def test_nn_errors(blocks):
    tr, va, _ = blocks
    with pytest.raises(ValueError, match="`structure`"):
        ident.nn(tr, key=jr.key(0), structure="rnn")
    with pytest.raises(ValueError, match="`optimizer`"):
        ident.nn(tr, key=jr.key(0), optimizer="sgd")
    with pytest.raises(ValueError, match="`hidden` must be an int >= 1"):
        ident.nn(tr, key=jr.key(0), hidden=0)
    with pytest.raises(ValueError, match="static network has no dynamics"):
        ident.nn(tr, key=jr.key(0), structure="static", loss="simulation")
    with pytest.raises(ValueError, match="`nonlinear='outputs'` needs"):
        ident.nn(tr, key=jr.key(0), nonlinear="outputs")
