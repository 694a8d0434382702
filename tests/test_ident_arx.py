"""ARX and ARMAX against known coefficients, scipy.signal.lfilter and statsmodels."""

import numpy as np
import pytest
import scipy.signal

from seajax import ident

A_TRUE, B_TRUE, C_TRUE = [1.0, -1.5, 0.7], [0.0, 1.0, 0.5], [1.0, 0.5, 0.2]


@pytest.fixture(scope="module")
def armax_data():
    rng = np.random.default_rng(1)
    n = 6000
    u = rng.standard_normal(n)
    e = 0.3 * rng.standard_normal(n)
    y = scipy.signal.lfilter(B_TRUE, A_TRUE, u) + scipy.signal.lfilter(C_TRUE, A_TRUE, e)
    return ident.IOData(u, y, 1.0), u, y, e


@pytest.fixture(scope="module")
def armax_model(armax_data):
    return ident.armax(armax_data[0], na=2, nb=2, nc=2, nk=1)


def test_arx_exact_on_noise_free_data():
    rng = np.random.default_rng(0)
    u = rng.standard_normal((500, 2))
    # MISO per output: y1 depends on u1 and u2
    y1 = scipy.signal.lfilter([0, 0.5, 0.2], [1, -0.6, 0.1], u[:, 0]) + scipy.signal.lfilter(
        [0, -1.0, 0.3], [1, -0.6, 0.1], u[:, 1]
    )
    y2 = scipy.signal.lfilter([0, 2.0, -0.5], [1, -0.3, 0.2], u[:, 1])
    m = ident.arx(ident.IOData(u, np.stack([y1, y2], 1), 0.1), na=2, nb=2, nk=1)
    np.testing.assert_allclose(np.asarray(m.a[0]), [-0.6, 0.1], atol=1e-10)
    np.testing.assert_allclose(np.asarray(m.b[0]), [[0.5, 0.2], [-1.0, 0.3]], atol=1e-10)
    np.testing.assert_allclose(np.asarray(m.a[1]), [-0.3, 0.2], atol=1e-10)
    np.testing.assert_allclose(np.asarray(m.b[1]), [[0.0, 0.0], [2.0, -0.5]], atol=1e-10)
    # state-space conversion simulates exactly like lfilter
    ysim = np.asarray(m.simulate(u))
    np.testing.assert_allclose(ysim[:, 0], y1, atol=1e-8)
    np.testing.assert_allclose(ysim[:, 1], y2, atol=1e-8)


@pytest.mark.slow
def test_armax_recovers_coefficients(armax_model):
    m = armax_model
    np.testing.assert_allclose(np.asarray(m.a[0]), A_TRUE[1:], atol=0.02)
    np.testing.assert_allclose(np.asarray(m.b[0, 0]), B_TRUE[1:], atol=0.03)
    np.testing.assert_allclose(np.asarray(m.c[0]), C_TRUE[1:], atol=0.04)
    assert float(m.noise_variance[0]) == pytest.approx(0.09, rel=0.05)


def test_armax_predictor_is_eq25(armax_data, armax_model):
    """One-step errors of the state-space predictor equal (A/C) y - (B/C) u (Eq. 25)."""
    d, u, y, _ = armax_data
    m = armax_model
    a = np.concatenate([[1.0], np.asarray(m.a[0])])
    b = np.concatenate([[0.0], np.asarray(m.b[0, 0])])
    c = np.concatenate([[1.0], np.asarray(m.c[0])])
    e_ref = scipy.signal.lfilter(a, c, y) - scipy.signal.lfilter(b, c, u)
    e = y - np.asarray(m.predict(d, horizon=1, x0="zero"))[:, 0]
    np.testing.assert_allclose(e, e_ref, atol=1e-9)


@pytest.mark.slow
def test_armax_agrees_with_statsmodels(armax_data, armax_model):
    """ARMAX = regression on lagged y, u with MA(2) errors: statsmodels SARIMAX(0,0,2) + exog."""
    from statsmodels.tsa.statespace.sarimax import SARIMAX

    _, u, y, _ = armax_data
    n = 3000  # a shorter record keeps the statsmodels fit quick
    m = ident.armax(ident.IOData(u[:n], y[:n], 1.0), na=2, nb=2, nc=2, nk=1)
    exog = np.stack([y[1 : n - 1], y[: n - 2], u[1 : n - 1], u[: n - 2]], 1)
    res = SARIMAX(y[2:n], exog=exog, order=(0, 0, 2), trend="n").fit(disp=False)
    p = res.params
    np.testing.assert_allclose(-p[:2], np.asarray(m.a[0]), atol=5e-3)
    np.testing.assert_allclose(p[2:4], np.asarray(m.b[0, 0]), atol=5e-3)
    np.testing.assert_allclose(p[4:6], np.asarray(m.c[0]), atol=1e-2)
    assert p[6] == pytest.approx(float(m.noise_variance[0]), rel=0.02)


def test_gauss_newton_matches_lm(armax_data, armax_model):
    import optimistix as optx

    d = armax_data[0]
    m = ident.armax(d, na=2, nb=2, nc=2, nk=1, solver=optx.GaussNewton(rtol=1e-10, atol=1e-12))
    np.testing.assert_allclose(np.asarray(m.c), np.asarray(armax_model.c), atol=1e-6)


@pytest.mark.slow
def test_order_search_picks_true_order():
    rng = np.random.default_rng(2)
    u = rng.standard_normal(3000)
    y = scipy.signal.lfilter(B_TRUE, A_TRUE, u) + 0.05 * rng.standard_normal(3000)
    tr, va, _ = ident.split(ident.IOData(u, y, 1.0))
    for crit in ("aic", "fit"):
        r = ident.select_order(tr, va, na=(1, 2, 3), nb=(1, 2, 3), criterion=crit)
        assert r.orders["na"] >= 2 and r.orders["nb"] >= 2
        assert len(r.table) == 9
    r = ident.select_order(tr, va, na=(1, 2), nb=(1, 2), criterion="aic")
    assert (r.orders["na"], r.orders["nb"]) == (2, 2)


def test_arx_errors():
    d = ident.IOData(np.zeros(20), np.zeros(20), 1.0)
    with pytest.raises(ValueError, match="`na` must be an int >= 0"):
        ident.arx(d, na=-1, nb=1)
    with pytest.raises(ValueError, match="`nb` must be an int >= 1"):
        ident.armax(d, na=1, nb=0, nc=1)
    with pytest.raises(ValueError, match="too few samples"):
        ident.arx(ident.IOData(np.zeros(6), np.zeros(6), 1.0), na=3, nb=3)
    with pytest.raises(ValueError, match="`criterion`"):
        ident.select_order(d, d, criterion="bic")
