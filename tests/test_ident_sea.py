"""SEA identification data from the simulated plant, and the paper's Table 6 pipeline."""

import jax.random as jr
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

import seajax
from seajax import ident


@pytest.fixture(scope="module")
def linear_data():
    return ident.sea_dataset(
        key=jr.key(0), model="linear", n_samples=3000, dt=1e-3, noise_std=0.0, excitation="prbs"
    )


def test_linear_data_matches_scipy(linear_data):
    d = linear_data
    assert d.input_names == ("F_m", "F_load") and d.output_names == ("v1", "v2")
    assert d.output_units == ("m/s", "m/s") and d.dt == 1e-3
    p = seajax.SEAParams()
    A, B = (np.asarray(x) for x in seajax.linear_model(p))
    C = np.array([[0, 1, 0, 0], [0, 0, 0, 1.0]])
    sysd = scipy.signal.cont2discrete((A, B, C, np.zeros((2, 2))), 1e-3, method="zoh")
    _, y, _ = scipy.signal.dlsim(sysd, np.asarray(d.u))
    np.testing.assert_allclose(np.asarray(d.y), y, atol=1e-7 * np.abs(y).max())
    # F_m = excitation - F_load: the arm's weight is held by feed-forward
    f_load = np.asarray(d.u)[:, 1]  # arm weight (10-20.6 N) plus a +-2 N PRBS
    assert f_load.min() > 10.0 - 2.0 and f_load.max() < 2.1 * 9.81 + 2.0 + 1e-9


def test_n4sid_recovers_sea_modes(linear_data):
    """The velocity outputs see 3 modes: the spring pair and the slow damping mode."""
    m = ident.n4sid(linear_data, max_order=6)
    assert m.n_x == 3
    A, _ = seajax.linear_model(seajax.SEAParams())
    lam = np.linalg.eigvals(np.asarray(A))
    lam = lam[np.abs(lam) > 1e-6]  # drop the unobservable rigid-body position mode
    z_true = np.sort_complex(np.exp(lam * 1e-3))
    z = np.sort_complex(np.asarray(m.poles))
    # the spring pair (about 195 Hz) is sharp; the slow damping mode (time constant
    # (m1 + m2 + m3) / c2 = 60 s, seen over a 3 s record) only to 1e-4
    np.testing.assert_allclose(z[:2], z_true[:2], atol=1e-5)
    np.testing.assert_allclose(z[2], z_true[2], atol=1e-4)
    assert np.all(np.asarray(ident.compare(m, linear_data).scores.fit) > 99.0)


def test_noise_and_errors():
    d = ident.sea_dataset(key=jr.key(1), model="linear", n_samples=500, noise_std=1e-2)
    clean = ident.sea_dataset(key=jr.key(1), model="linear", n_samples=500, noise_std=0.0)
    r = np.asarray(d.y - clean.y)
    assert r.std() == pytest.approx(1e-2, rel=0.1)
    with pytest.raises(ValueError, match="`model` must be"):
        ident.sea_dataset(key=jr.key(0), model="rigid")
    with pytest.raises(ValueError, match="`excitation` must be"):
        ident.sea_dataset(key=jr.key(0), excitation="noise")


@pytest.mark.slow
def test_paper_table6_pipeline(linear_data):
    rng = np.random.default_rng(0)
    noisy = ident.IOData(
        linear_data.u,
        np.asarray(linear_data.y) + 1e-3 * rng.standard_normal((3000, 2)),
        1e-3,
        input_names=linear_data.input_names,
        output_names=("v1", "v2"),
        output_units=("m/s", "m/s"),
    )
    r = ident.paper_table6(
        noisy, key=jr.key(0), ss_order=3, armax_orders=(3, 3, 1, 1), nn_epochs=30, narx=False
    )
    rows = r.rows()
    assert [(x["model"], x["output"]) for x in rows] == [
        ("ss", "v1"),
        ("ss", "v2"),
        ("armax", "v1"),
        ("armax", "v2"),
        ("nn_static", "v1"),
        ("nn_static", "v2"),
    ]
    assert all(x["horizon"] == "free-run" or x["horizon"].startswith("free-run") for x in rows)
    assert rows[0]["paper_fit"] == 53.0 and rows[1]["paper_fit"] == 72.8
    assert rows[2]["paper"]["rmse"] == 0.3689 and rows[5]["paper"]["spearman"] == 0.8929
    # linear data: the linear families fit it closely
    assert rows[0]["fit"] > 95 and rows[2]["fit"] > 90
    assert "| ss | v1 |" in r.to_markdown()
    # each row's scores equal an independent recomputation from the returned output
    c = r.free_run["armax"]
    y, yh = np.asarray(r.test.y), np.asarray(c.yhat)
    np.testing.assert_allclose(
        rows[3]["rmse"], np.sqrt(np.mean((y[:, 1] - yh[:, 1]) ** 2)), rtol=1e-12
    )
    figs = ident.paper_figures(r)
    assert set(figs) == {"fig7", "fig8", "fig10"}
    assert len(figs["fig8"].axes) == 2
