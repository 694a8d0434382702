"""seajax.ident metrics against numpy / scipy.stats, and `compare`'s bookkeeping."""

import numpy as np
import pytest
import scipy.stats

from seajax import ident


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(0)
    y = rng.standard_normal((200, 2)) + np.array([1.0, 3.0])
    yhat = y + 0.3 * rng.standard_normal((200, 2))
    return y, yhat


def test_fit_rmse_mae_nrmse_vs_numpy(pair):
    y, yh = pair
    fit = 100 * (1 - np.linalg.norm(y - yh, axis=0) / np.linalg.norm(y - y.mean(0), axis=0))
    np.testing.assert_allclose(ident.fit_percent(y, yh), fit, rtol=1e-12)
    r = np.sqrt(np.mean((y - yh) ** 2, axis=0))
    np.testing.assert_allclose(ident.rmse(y, yh), r, rtol=1e-12)
    np.testing.assert_allclose(ident.mae(y, yh), np.mean(np.abs(y - yh), axis=0), rtol=1e-12)
    np.testing.assert_allclose(
        ident.nrmse(y, yh, normalisation="mean"), r / np.abs(y.mean(0)), rtol=1e-12
    )
    np.testing.assert_allclose(
        ident.nrmse(y, yh, normalisation="range"), r / np.ptp(y, 0), rtol=1e-12
    )
    np.testing.assert_allclose(ident.nrmse(y, yh, normalisation="std"), r / y.std(0), rtol=1e-12)


def test_pearson_spearman_vs_scipy(pair):
    y, yh = pair
    for i in range(2):
        np.testing.assert_allclose(
            ident.pearson(y[:, i], yh[:, i]), scipy.stats.pearsonr(y[:, i], yh[:, i])[0], rtol=1e-12
        )
        np.testing.assert_allclose(
            ident.spearman(y, yh)[i], scipy.stats.spearmanr(y[:, i], yh[:, i])[0], rtol=1e-12
        )


def test_spearman_with_ties_vs_scipy():
    rng = np.random.default_rng(1)
    y = np.round(rng.standard_normal(300), 1)  # many ties
    yh = np.round(y + 0.5 * rng.standard_normal(300), 0)
    np.testing.assert_allclose(ident.average_ranks(y), scipy.stats.rankdata(y), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ident.spearman(y, yh), scipy.stats.spearmanr(y, yh)[0], rtol=1e-12)


def test_score_fields_and_sd_ddof1(pair):
    y, yh = pair
    s = ident.score(y, yh, horizon="free-run", initial="x0 = 0", output_names=["a", "b"])
    np.testing.assert_allclose(s.sd, yh.std(0, ddof=1), rtol=1e-12)
    np.testing.assert_allclose(s.mean, yh.mean(0), rtol=1e-12)
    d = s.as_dict()
    assert d["horizon"] == "free-run" and set(d["outputs"]) == {"a", "b"}
    assert (
        abs(d["outputs"]["b"]["rmse"] - float(np.sqrt(np.mean((y[:, 1] - yh[:, 1]) ** 2)))) < 1e-12
    )


def test_metric_errors():
    with pytest.raises(ValueError, match="same shape"):
        ident.rmse(np.zeros(5), np.zeros(4))
    with pytest.raises(ValueError, match="normalisation"):
        ident.nrmse(np.ones(5), np.ones(5), normalisation="max")
    with pytest.raises(ValueError, match="times >= 2"):
        ident.fit_percent(np.zeros(1), np.zeros(1))
