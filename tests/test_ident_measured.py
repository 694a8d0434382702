"""The identifiers on the two measured records (held-back last 15 %)."""

import numpy as np
import pytest

from seajax import ident


@pytest.fixture(scope="module")
def emps():
    return ident.load_emps()


def test_emps_pd_law_matches_record(emps):
    """The controller vir = kv (kp (qg - qm) - dqm/dt) reproduces the recorded input."""
    q, dt = np.asarray(emps.data.y)[:, 0], emps.data.dt
    v = np.asarray(emps.data.u)[:, 0]
    law = emps.kv * (emps.kp * (emps.qg - q) - np.gradient(q, dt))
    assert np.sqrt(np.mean((law - v) ** 2)) < 0.1 * np.std(v)


@pytest.mark.slow
def test_emps_closed_loop_simulation(emps):
    tr, va, te = ident.split(emps.data)
    m = ident.n4sid(tr, 4, detrend=True)
    qg = emps.qg[tr.n_samples + va.n_samples :]
    q, vir = ident.closed_loop_pd(m, qg, kp=emps.kp, kv=emps.kv, q0=float(te.y[0, 0]))
    y = np.asarray(te.y)[:, 0]
    assert float(ident.fit_percent(y, q)) > 99.0  # measured: 99.9 %
    assert float(ident.rmse(y, q)) < 5e-4  # m (the stroke is 0.25 m)
    # after the start transient (the initial state has the right position but not the
    # velocity), the simulated controller output follows the recorded one
    assert float(ident.fit_percent(np.asarray(te.u)[200:, 0], vir[200:])) > 50.0
    # k-step prediction: 100 ms ahead
    c = ident.compare(m, te, horizon=100, init_samples=50)
    assert c.scores.horizon == "100-step" and float(c.scores.fit[0]) > 99.0
    with pytest.raises(ValueError, match="SISO with D = 0"):
        ident.closed_loop_pd(ident.n4sid(tr, 2, feedthrough=True), qg, kp=1.0, kv=1.0, q0=0.0)


def test_tanks_linear_models_free_run():
    tr, va, te = ident.split(ident.load_cascaded_tanks())
    m = ident.arx(tr, na=4, nb=4, detrend=True)
    c = ident.compare(m, te, horizon=None, init_samples=15)
    assert c.scores.skip == 15 and "first 15 samples" in c.scores.initial
    # about the published linear-ARX level (0.69 V on the benchmark's validation record)
    assert 0.5 < float(c.scores.rmse[0]) < 0.8
