"""The general neural state-space identifier `ident.neural_ss`."""

from __future__ import annotations

import jax
import jax.random as jr
import numpy as np
import pytest

from seajax import ident
from seajax.ident._select import free_run_error

jax.config.update("jax_enable_x64", True)


def _record(n, key, nonlinear):
    """x+ = 0.9 x + 0.5 g(u), y = x + noise, g = tanh(2u) (nonlinear) or 2u."""
    u = np.asarray(ident.random_steps(n, key=key, min_hold=5, max_hold=20, low=-1.5, high=1.5))
    g = np.tanh(2 * u[:, 0]) if nonlinear else 2 * u[:, 0]
    x, y = 0.0, np.empty(n)
    for k in range(n):
        y[k] = x
        x = 0.9 * x + 0.5 * g[k]
    y = y + 1e-3 * np.asarray(jr.normal(jr.fold_in(key, 1), (n,)))
    return ident.IOData(u, y[:, None], 0.1)


@pytest.fixture(scope="module")
def blocks():
    d = _record(900, jr.PRNGKey(0), nonlinear=True)
    return d.slice(0, 600), d.slice(600, 750), d.slice(750, 900)


@pytest.mark.slow
def test_learns_a_static_input_nonlinearity_the_linear_model_misses(blocks):
    tr, va, te = blocks
    lin = ident.n4sid(tr, 1, stable=True, detrend=True)
    fit = ident.neural_ss(tr, va, key=jr.PRNGKey(1), n_x=1, hidden=8, epochs=200)
    e_lin, e_nn = free_run_error(lin, te, 10), free_run_error(fit.model, te, 10)
    assert e_nn < 0.3 * e_lin, (e_nn, e_lin)
    assert e_nn < 0.05, e_nn
    # early stopping keeps the best validation free run: never worse than the start
    assert float(np.nanmin(fit.val_rmse)) <= float(fit.val_rmse[0]) + 1e-12


@pytest.mark.slow
def test_predict_follows_the_protocol(blocks):
    tr, va, te = blocks
    m = ident.neural_ss(tr, va, key=jr.PRNGKey(1), n_x=1, hidden=4, epochs=5).model
    y = m.predict(te, horizon=None, init_samples=10)
    assert y.shape == (te.n_samples, 1) and np.all(np.isfinite(np.asarray(y)))
    c = ident.compare(m, te, horizon=None, init_samples=10)
    assert "first 10 samples" in c.scores.initial
    with pytest.raises(ValueError, match="must be None"):
        m.predict(te, horizon=1)


def test_bad_arguments_are_named(blocks):
    tr, va, _ = blocks
    with pytest.raises(ValueError, match="`n_x`"):
        ident.neural_ss(tr, va, key=jr.PRNGKey(0), n_x=0)
    with pytest.raises(ValueError, match="`init_samples`"):
        ident.neural_ss(tr, va.slice(0, 5), key=jr.PRNGKey(0), init_samples=10)
    with pytest.raises(ValueError, match="`validation` must be one IOData"):
        ident.neural_ss(tr, [va], key=jr.PRNGKey(0))


@pytest.mark.slow
def test_saved_and_loaded_bit_for_bit(blocks, tmp_path):
    import equinox as eqx

    tr, va, te = blocks
    m = ident.neural_ss(tr, va, key=jr.PRNGKey(1), n_x=2, hidden=4, epochs=5).model
    path = ident.save_models(tmp_path / "m.npz", {"nss": m}, dt=tr.dt)
    back = ident.load_model(path)
    assert type(back) is type(m) and bool(eqx.tree_equal(back, m))
    np.testing.assert_array_equal(np.asarray(m.predict(te, init_samples=10)),
                                  np.asarray(back.predict(te, init_samples=10)))  # fmt: skip


def test_identify_offers_the_family_with_its_structure(blocks):
    tr, va, te = blocks
    d = ident.IOData(np.concatenate([np.asarray(tr.u), np.asarray(va.u)]),
                     np.concatenate([np.asarray(tr.y), np.asarray(va.y)]), tr.dt)  # fmt: skip
    with pytest.raises(ValueError, match="`nss_structure`"):
        ident.identify(d, te, key=jr.PRNGKey(0), models=("nss",), nss_structure="tanks")
    two = ident.IOData(np.asarray(d.u), np.concatenate([np.asarray(d.y)] * 2, axis=1), d.dt)
    with pytest.raises(ValueError, match="one input and one output"):
        ident.identify(two, key=jr.PRNGKey(0), models=("nss",), nss_structure="cascade")
    assert "nss" in ident.FAMILIES and "nss" not in ident.MODEL_FAMILIES


@pytest.mark.slow
def test_the_full_form_learns_the_input_nonlinearity_and_reports_its_orders(blocks):
    from seajax.ident._select import nss_orders, select_nss

    tr, va, te = blocks
    m, errors = select_nss(tr, va, key=jr.PRNGKey(0), structure="full", n_starts=1,
                           init_samples=10)  # fmt: skip
    assert isinstance(m, ident.MedianEnsemble) and len(m.members) == 3  # all three n_x
    assert {e.nonlinear for e in m.members} == {"all"} and set(errors) == {
        (2, 0), (3, 0), (4, 0), "median"}
    o = nss_orders(m)
    assert o["structure"] == "full" and o["members"] == 3 and o["n_x"] == 4
    assert sorted(o["member_n_x"]) == [2, 3, 4]
    lin = ident.n4sid(tr, 1, stable=True, detrend=True)
    e_lin, e_ens = free_run_error(lin, te, 10), free_run_error(m, te, 10)
    assert e_ens < 0.3 * e_lin, (e_ens, e_lin)  # the static input nonlinearity, learnt


def test_the_output_form_is_linear_in_the_input(blocks):
    """`nonlinear="outputs"`: the network sees only C x, so a step is affine in the input
    with the linear part's B, and the network's first layer has one column per output."""
    tr, va, _ = blocks
    m = ident.neural_ss(tr, va, key=jr.PRNGKey(2), n_x=2, hidden=4, epochs=3,
                        nonlinear="outputs").model  # fmt: skip
    assert m.nonlinear == "outputs" and m.params.W1.shape == (4, 1)
    x = np.array([0.3, -0.7])
    u1, u2 = np.array([0.4]), np.array([-1.1])
    d = np.asarray(m.step(x, u1) - m.step(x, u2))
    np.testing.assert_allclose(d, np.asarray(m.params.B @ (u1 - u2)), rtol=1e-12, atol=1e-14)
    full = ident.neural_ss(tr, va, key=jr.PRNGKey(2), n_x=2, hidden=4, epochs=1).model
    assert full.nonlinear == "all" and full.params.W1.shape == (4, 3)
    with pytest.raises(ValueError, match="`nonlinear` must be one of"):
        ident.neural_ss(tr, va, key=jr.PRNGKey(0), nonlinear="inputs")


def test_median_ensemble_is_the_median_of_its_members(blocks, tmp_path):
    import dataclasses

    import equinox as eqx

    tr, va, te = blocks
    ms = tuple(ident.neural_ss(tr, va, key=jr.PRNGKey(k), n_x=n, hidden=3, epochs=2,
                               nonlinear="outputs").model for k, n in ((0, 1), (1, 2), (2, 2)))
    ens = ident.MedianEnsemble(ms)
    runs = np.stack([np.asarray(m.predict(te, init_samples=10)) for m in ms])
    np.testing.assert_allclose(np.asarray(ens.predict(te, init_samples=10)),
                               np.median(runs, axis=0), rtol=1e-14, atol=0)  # fmt: skip
    c = ident.compare(ens, te, horizon=None, init_samples=10)
    assert "first 10 samples" in c.scores.initial
    with pytest.raises(ValueError, match="each member has its own state"):
        ens.predict(te, x0=np.zeros(2))
    with pytest.raises(ValueError, match="non-empty tuple"):
        ident.MedianEnsemble(())
    other = dataclasses.replace(ms[0], dt=0.5)
    with pytest.raises(ValueError, match="one sample time"):
        ident.MedianEnsemble((ms[0], other))
    path = ident.save_models(tmp_path / "e.npz", {"nss": ens}, dt=tr.dt)
    back = ident.load_model(path)
    assert type(back) is ident.MedianEnsemble and bool(eqx.tree_equal(back, ens))
    np.testing.assert_array_equal(np.asarray(back.predict(te, init_samples=10)),
                                  np.asarray(ens.predict(te, init_samples=10)))  # fmt: skip


def test_a_file_written_before_the_output_form_loads_as_the_full_form(blocks, tmp_path):
    """Files of this format written before `NeuralSSModel.nonlinear` existed lack the
    field; they load with its default (the network on the state and the input)."""
    import json

    tr, va, te = blocks
    m = ident.neural_ss(tr, va, key=jr.PRNGKey(1), n_x=2, hidden=4, epochs=2).model
    path = ident.save_models(tmp_path / "m.npz", {"nss": m}, dt=tr.dt)
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays["__meta__"]))
    del meta["models"]["nss"]["fields"]["nonlinear"]
    arrays["__meta__"] = np.asarray(json.dumps(meta))
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    back = ident.load_model(old)
    assert back.nonlinear == "all"
    np.testing.assert_array_equal(np.asarray(back.predict(te, init_samples=10)),
                                  np.asarray(m.predict(te, init_samples=10)))  # fmt: skip


def test_cli_nss_structure_needs_the_family(tmp_path, capsys):
    from seajax import cli

    f = tmp_path / "r.csv"
    f.write_text("u,y\n" + "\n".join(f"{k % 3},{k % 5}" for k in range(50)) + "\n")
    rc = cli.main(["identify", str(f), "--inputs", "u", "--outputs", "y", "--ts", "1",
                   "--model", "arx", "--nss-structure", "cascade"])  # fmt: skip
    assert rc == 2 and "--nss-structure needs" in capsys.readouterr().err
