"""`identify` (the CLI's library call) on a small simulated record."""

import jax.random as jr
import numpy as np
import pytest
import scipy.signal

from seajax import ident


@pytest.mark.slow
def test_identify_all_families_on_held_back_block():
    rng = np.random.default_rng(0)
    u = rng.standard_normal(1200)
    y = scipy.signal.lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u) + 0.02 * rng.standard_normal(1200)
    d = ident.IOData(u, y + 3.0, 0.1)  # an offset: detrend=True handles it
    r = ident.identify(d, key=jr.key(0), models=("ss", "arx", "armax"), max_order=4, orders=(2, 3))
    assert set(r.free_run) == {"ss", "arx", "armax"}
    for fam, c in r.free_run.items():
        assert c.scores.horizon == "free-run" and c.scores.n_scored == 180 - 10
        assert float(c.scores.fit[0]) > 95.0, fam
    assert "arx" in r.table() and r.scores()["arx"]["1-step"]["horizon"] == "1-step"
    with pytest.raises(ValueError, match="`models` must be a non-empty subset"):
        ident.identify(d, key=jr.key(0), models=("gp",))


def test_subspace_order_is_chosen_by_the_free_run_on_validation():
    # a second-order system, a slow pole and a weaker fast one: every order is fitted
    # and scored in free run on the validation block, and the best is returned
    from seajax.ident._select import free_run_error, select_n4sid

    rng = np.random.default_rng(1)
    u = rng.standard_normal(1500)
    y = (scipy.signal.lfilter([0, 1.0], [1, -0.98], u)
         + scipy.signal.lfilter([0, 0.3], [1, -0.2], u) + 0.01 * rng.standard_normal(1500))
    d = ident.IOData(u, y, 1.0)
    tr, va = ident.split(d, (0.8, 0.2))
    model, errors = select_n4sid(tr, va, max_order=4, detrend=True, init_samples=10)
    assert set(errors) == {1, 2, 3, 4}
    assert model.n_x == min(errors, key=errors.get)
    assert errors[model.n_x] == free_run_error(model, va, 10) < 0.05
    assert errors[1] > 2 * errors[model.n_x]  # order 1 misses the fast mode


@pytest.mark.slow
def test_the_general_neural_state_space_holds_up_on_the_tanks_for_every_seed():
    """The benchmark's protocol on the shipped estimation record: fit on its first 700
    samples, score in free run on the other 324 as a separate record (the other families
    under it: the command's test below). The general neural state space beats the linear
    models for every seed (measured over seeds 0-13: 0.63-0.84 V; seeds 0 and 1: 0.710,
    0.656 V; the subspace model 0.946 V, the mean 2.44 V): the last block drives the pump
    below every input of the estimation block, and the median of seven fits linear in the
    input holds up there where one fit may not (DESIGN.md, "Identification")."""
    d = ident.load_cascaded_tanks()
    u, y = np.asarray(d.u), np.asarray(d.y)
    est = ident.IOData(u[:700], y[:700], d.dt, source="first 700")
    val = ident.IOData(u[700:], y[700:], d.dt, source="last 324")
    r = ident.identify(est, val, key=jr.key(0), models=("ss", "nss"))
    rmse = {f: c.scores.value("rmse") for f, c in r.free_run.items()}
    assert r.orders["nss"]["structure"] == "general" and rmse["nss"] < rmse["ss"] < 1.0, rmse
    assert r.one_step["nss"].scores.horizon == "free-run"  # no predictor: its free run
    again = ident.identify(est, val, key=jr.key(1), models=("nss",))
    assert again.free_run["nss"].scores.value("rmse") < rmse["ss"], rmse


@pytest.mark.slow
def test_the_cascaded_tanks_through_the_command_reach_the_benchmark(tmp_path):
    """`seajax identify` with every family and the two-tank structure of the neural state
    space, under the benchmark's protocol (fit on the first 700 samples, score in free run
    on the other 324 as a separate record): the best family within 0.30 V, every family
    within 1 V (the benchmark's bar for a usable model) and well below the best constant
    (2.44 V), the subspace model as good as ARX, and the NARX network, chosen among
    structures and starts on the order-selection block, better than the linear models
    (measured at seed 0: nss 0.284 V, NARX 0.584 V, ARMAX 0.922 V, ARX 0.927 V, ss
    0.947 V).

    The command runs as a user runs it: its own process, compiled with XLA's default
    optimisation, not the suite's reduced one (tests/conftest.py). Network training is
    chaotic in the rounding (one nss start stops after 110 epochs at the default and after
    230 at the reduced level), so only this scores what users get; and its programs run
    far longer than they compile (the six nss fits: 31 s against 84 s)."""
    import json
    import os
    import subprocess
    import sys

    d = ident.load_cascaded_tanks()
    u, y = np.asarray(d.u, dtype=float)[:, 0], np.asarray(d.y, dtype=float)[:, 0]
    for name, sl in (("est", slice(0, 700)), ("val", slice(700, None))):
        rows = [f"{a!r},{b!r}" for a, b in zip(u[sl].tolist(), y[sl].tolist())]
        (tmp_path / f"{name}.csv").write_text("u,y\n" + "\n".join(rows) + "\n")
    out = tmp_path / "s.json"
    env = dict(os.environ, JAX_DISABLE_MOST_OPTIMIZATIONS="0")
    run = subprocess.run(
        [sys.executable, "-m", "seajax.cli", "identify", str(tmp_path / "est.csv"),
         "--validate", str(tmp_path / "val.csv"), "--inputs", "u", "--outputs", "y", "--ts",
         str(d.dt), "--model", "ss,arx,armax,nn,nss", "--nss-structure", "cascade",
         "--json", str(out)],
        capture_output=True, text=True, timeout=600, env=env,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    s = json.loads(out.read_text())
    fams = ("ss", "arx", "armax", "nn", "nss")
    rmse = {f: s[f]["free-run"]["outputs"]["y"]["rmse"] for f in fams}
    assert min(rmse.values()) <= 0.30 and rmse["nss"] == min(rmse.values()), rmse
    assert max(rmse.values()) < 1.0, rmse
    constant = float(np.std(y[700 + 10:]))  # the best constant on the scored samples
    assert all(v < 0.75 * constant for v in rmse.values()), (rmse, constant)
    assert rmse["ss"] < 1.05 * rmse["arx"], rmse
    assert rmse["nn"] < 0.75 and rmse["nn"] == min(rmse[f] for f in fams[:4]), rmse
