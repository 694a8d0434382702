"""n4sid against known systems: poles, fit, noise gain, stability enforcement, multi-experiment."""

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from seajax import ident


def _random_system(rng, n=4, m=2, l=2):
    # stable MIMO with known poles 0.9, 0.7, 0.5 +- 0.3j in a random basis
    Ablk = np.array([[0.9, 0, 0, 0], [0, 0.7, 0, 0], [0, 0, 0.5, 0.3], [0, 0, -0.3, 0.5]])
    T = rng.standard_normal((n, n))
    A = T @ Ablk @ np.linalg.inv(T)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((l, n))
    # a valid innovation form: K is the stationary Kalman gain (A - KC stable)
    Q, R = 0.05 * np.eye(n), 0.04 * np.eye(l)
    P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    K = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    assert np.max(np.abs(np.linalg.eigvals(A - K @ C))) < 1
    return A, B, C, K


def _simulate(A, B, C, K, u, e):
    x = np.zeros(A.shape[0])
    ys = np.empty((u.shape[0], C.shape[0]))
    for t in range(u.shape[0]):
        ys[t] = C @ x + e[t]
        x = A @ x + B @ u[t] + K @ e[t]
    return ys


TRUE_POLES = np.sort_complex(np.array([0.9, 0.7, 0.5 + 0.3j, 0.5 - 0.3j]))


@pytest.fixture(scope="module")
def system():
    rng = np.random.default_rng(0)
    A, B, C, K = _random_system(rng)
    u = rng.standard_normal((3000, 2))
    y0 = _simulate(A, B, C, K, u, np.zeros((3000, 2)))
    e = 0.2 * rng.standard_normal((3000, 2))
    yn = _simulate(A, B, C, K, u, e)
    return dict(A=A, B=B, C=C, K=K, u=u, y0=y0, yn=yn, e=e)


def test_noise_free_mimo_recovered(system):
    d = ident.IOData(system["u"], system["y0"], 0.01)
    m = ident.n4sid(d, max_order=8)
    assert m.n_x == 4  # order from the singular-value gap
    assert m.singular_values[4] < 1e-8 * m.singular_values[0]
    np.testing.assert_allclose(np.sort_complex(np.asarray(m.poles)), TRUE_POLES, atol=1e-8)
    c = ident.compare(m, d, horizon=None)
    assert np.all(np.asarray(c.scores.fit) > 99.0)
    assert c.scores.horizon == "free-run" and "estimated" in c.scores.initial
    # same transfer function: Markov parameters C A^k B agree with the truth
    A, B, C = (np.asarray(x) for x in (m.A, m.B, m.C))
    for k in range(6):
        np.testing.assert_allclose(
            C @ np.linalg.matrix_power(A, k) @ B,
            system["C"] @ np.linalg.matrix_power(system["A"], k) @ system["B"],
            atol=1e-7,
        )


def test_noisy_mimo_poles_and_kalman_gain(system):
    d = ident.IOData(system["u"], system["yn"], 0.01)
    m = ident.n4sid(d, 4)
    np.testing.assert_allclose(np.sort_complex(np.asarray(m.poles)), TRUE_POLES, atol=0.03)
    # the innovation covariance is the measurement noise (0.2^2 I), and the one-step
    # predictor with the identified K is nearly optimal: its error covariance matches
    np.testing.assert_allclose(np.asarray(m.noise_cov), 0.04 * np.eye(2), atol=0.006)
    r = np.asarray(d.y - m.predict(d, horizon=1))[50:]
    np.testing.assert_allclose(r.T @ r / r.shape[0], 0.04 * np.eye(2), atol=0.006)
    r0 = np.asarray(d.y - m.predict(d, horizon=None))[50:]  # K ignored: clearly worse
    assert np.trace(r0.T @ r0) / r0.shape[0] > 1.5 * np.trace(r.T @ r) / r.shape[0]
    # k-step predictions lie between the one-step and the free run
    f1, f5, finf = (float(np.mean(ident.compare(m, d, horizon=h).scores.fit)) for h in (1, 5, None))
    assert f1 >= f5 >= finf - 0.5


def test_siso_against_lfilter_truth():
    rng = np.random.default_rng(1)
    u = rng.standard_normal(4000)
    a, b = [1, -1.5, 0.7], [0, 1.0, 0.5]
    y = scipy.signal.lfilter(b, a, u)
    m = ident.n4sid(ident.IOData(u, y, 1.0), 2)
    np.testing.assert_allclose(
        np.sort_complex(np.asarray(m.poles)), np.sort_complex(np.roots(a)), atol=1e-8
    )
    np.testing.assert_allclose(np.asarray(m.simulate(u[:, None]))[:, 0], y, atol=1e-6)


def test_multi_experiment_and_chunking(system):
    d1 = ident.IOData(system["u"][:1500], system["y0"][:1500], 0.01)
    d2 = ident.IOData(system["u"][1500:], system["y0"][1500:], 0.01)
    m = ident.n4sid([d1, d2], 4, chunk=257)
    np.testing.assert_allclose(np.sort_complex(np.asarray(m.poles)), TRUE_POLES, atol=1e-8)


@pytest.mark.slow
def test_stable_enforcement_on_measured_tanks():
    tr, _, te = ident.split(ident.load_cascaded_tanks())
    free = ident.n4sid(tr, 2, detrend=True, block_rows=3)
    forced = ident.n4sid(tr, 2, detrend=True, block_rows=3, stable=True)
    assert np.max(np.abs(np.asarray(free.poles))) > 1.5  # least squares gives an unstable A here
    assert np.max(np.abs(np.asarray(forced.poles))) < 1.0
    assert "stable" in forced.method
    # the stabilised model simulates the held-back block to within 1 V RMS (the level
    # spans 3-10 V); the unstable one diverges
    assert float(ident.compare(forced, te).scores.rmse[0]) < 1.0
    assert float(ident.compare(free, te).scores.rmse[0]) > 1e3


def test_n4sid_errors(system):
    d = ident.IOData(system["u"][:15], system["y0"][:15], 0.01)
    with pytest.raises(ValueError, match="`order` must be a positive int"):
        ident.n4sid(d, 0)
    with pytest.raises(ValueError, match="need at least"):
        ident.n4sid(d, 4)
    with pytest.raises(ValueError, match="`block_rows`"):
        ident.n4sid(ident.IOData(system["u"], system["y0"], 0.01), 8, block_rows=3)
