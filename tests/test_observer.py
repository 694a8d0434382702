"""Kalman estimator and LQG: python-control/SciPy agreement, error convergence, both plants."""

import control
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
import scipy.signal as ss

import seajax
from seajax._design.observer import DEFAULT_PROCESS_NOISE, DEFAULT_SENSOR_NOISE

P = seajax.SEAParams()
Q0 = jnp.diag(10.0 ** jnp.array([4.0, 0.0, 4.0, 0.0, 6.0]))
R0 = 1e-6 * jnp.eye(1)
LM = seajax.linear_model(P, include_rotor=True)
C, _ = seajax.output_matrices("deflection")
QN = np.diag(DEFAULT_PROCESS_NOISE)
RN = np.diag(DEFAULT_SENSOR_NOISE)


@pytest.fixture(scope="module")
def lqg():
    return seajax.sea_lqg(P, Q0, R0)


def test_lqe_matches_python_control(lqg):
    L, Pm, E = seajax.lqe(LM.A, LM.B, C, QN, RN)
    Lc, Pc, Ec = control.lqe(np.asarray(LM.A), np.asarray(LM.B), np.asarray(C), QN, RN)
    assert np.max(np.abs(np.asarray(L) - Lc)) <= 1e-7 * np.max(np.abs(Lc))
    assert np.max(np.abs(np.asarray(Pm) - Pc)) <= 1e-7 * np.max(np.abs(Pc))
    assert np.allclose(np.sort_complex(E), np.sort_complex(Ec), rtol=1e-6)
    assert np.allclose(np.asarray(lqg.L), Lc, rtol=1e-7, atol=1e-7 * np.abs(Lc).max())


@pytest.mark.slow
def test_lqe_random_system_matches_scipy():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3)) - 2 * np.eye(3)
    G = rng.normal(size=(3, 2))
    Cr = rng.normal(size=(1, 3))
    Qn, Rn = np.diag([1.0, 0.5]), np.array([[0.1]])
    Pref = sl.solve_continuous_are(A.T, Cr.T, G @ Qn @ G.T, Rn)
    L, Pm, _ = seajax.lqe(A, G, Cr, Qn, Rn)
    assert np.allclose(np.asarray(Pm), Pref, rtol=1e-9, atol=1e-12)
    assert np.allclose(np.asarray(L), Pref @ Cr.T / Rn[0, 0], rtol=1e-9)


@pytest.mark.slow
def test_dlqe_matches_python_control():
    Ad, Bd, _ = seajax.c2d(LM.A, LM.B, 1e-3)
    Qd, Rd = QN * 1e-3, RN / 1e-3
    res = seajax.dlqe(Ad, Bd, C, Qd, Rd)
    Lc, Pc, _ = control.dlqe(np.asarray(Ad), np.asarray(Bd), np.asarray(C), Qd, Rd)
    # This problem is badly conditioned: python-control's (SLICOT's) own DARE residual is
    # 1.5e-8 relative here, seajax's 2e-13 (checked below), so agree to 2e-5 only.
    assert np.max(np.abs(np.asarray(res.L) - Lc)) <= 2e-5 * np.max(np.abs(Lc))
    assert np.max(np.abs(np.asarray(res.P) - Pc)) <= 2e-5 * np.max(np.abs(Pc))
    A, B, X = np.asarray(Ad).T, np.asarray(C).T, np.asarray(res.P)
    G = np.asarray(Bd)
    M = B.T @ X @ A
    F = A.T @ X @ A - X - M.T @ np.linalg.solve(Rd + B.T @ X @ B, M) + G @ Qd @ G.T
    assert np.abs(F).max() <= 1e-11 * np.abs(X).max()
    # filter gain: L = A M (python-control's predictor gain from the update gain)
    assert np.allclose(np.asarray(Ad @ res.M), np.asarray(res.L), rtol=1e-10, atol=1e-14)
    assert np.max(np.abs(np.asarray(res.E))) < 1.0


def test_dlqe_random_system_matches_python_control():
    rng = np.random.default_rng(1)
    A = 0.5 * rng.normal(size=(3, 3))
    G = rng.normal(size=(3, 2))
    Cr = rng.normal(size=(2, 3))
    Qn, Rn = np.diag([1.0, 0.3]), np.diag([0.2, 0.5])
    res = seajax.dlqe(A, G, Cr, Qn, Rn)
    Lc, Pc, _ = control.dlqe(A, G, Cr, Qn, Rn)
    assert np.allclose(np.asarray(res.L), Lc, rtol=1e-9, atol=1e-12)
    assert np.allclose(np.asarray(res.P), Pc, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_error_converges_as_predicted(lqg):
    A_err = np.asarray(LM.A - lqg.L @ C)
    assert np.max(np.linalg.eigvals(A_err).real) < -40.0
    ts = jnp.linspace(0.0, 0.2, 201)
    sc = seajax.Scenario(reference=seajax.StepReference(amplitude=0.01))
    e0 = np.array([2e-3, 0.05, -1e-3, 0.02])
    res = seajax.lqg_closed_loop(P, lqg, sc, ts, x0=jnp.zeros(4), xhat0=jnp.asarray(e0))
    err = np.asarray(res.estimation_error)
    pred = np.stack([sl.expm(A_err * t) @ e0 for t in np.asarray(ts)])
    scale = np.abs(e0).max()
    assert np.max(np.abs(err - pred)) <= 1e-8 * scale
    assert np.abs(err[-1]).max() <= 5e-3 * scale  # decayed: slowest mode exp(-50 t)
    # separation: with a perfect initial estimate (and no noise or unmodelled load) the
    # LQG loop is the state-feedback loop exactly
    exact = seajax.lqg_closed_loop(P, lqg, sc, ts)
    sf = seajax.closed_loop(P, lqg.feedback, sc, ts, include_rotor=True)
    assert np.max(np.abs(np.asarray(exact.loop.x - sf.x))) <= 1e-9 * 0.01


@pytest.mark.slow
def test_lqg_exact_path_matches_scipy_and_diffrax(lqg):
    # oracle: SciPy's FOH `lsim` of the loop formed by hand (separation form), with a
    # load step, sensor noise and an initial estimation error
    ts = np.linspace(0.0, 0.3, 301)
    sc = seajax.Scenario(
        reference=seajax.StepReference(amplitude=0.01, t_step=0.02),
        disturbances=(seajax.StepLoad(magnitude=5.0, t_step=0.1),),
    )
    V = 1e-6 * np.random.default_rng(0).normal(size=(301, 2))
    xh0 = np.array([1e-3, 0.01, -5e-4, 0.0])
    res = seajax.lqg_closed_loop(P, lqg, sc, jnp.asarray(ts), xhat0=xh0, sensor_noise=V)
    A, Bu, Bd = (np.asarray(m) for m in (LM.A, LM.B_control, LM.B_disturbance))
    K, L, Cs = np.asarray(lqg.K), np.asarray(lqg.L), np.asarray(lqg.C)
    Kx, Ki, Ci = K[:, :4], K[:, 4:], np.array([[0.0, 0, 1, 0]])
    Acl = np.block([[A, -Bu @ Ki, -Bu @ Kx], [np.zeros((1, 5)), Ci],
                    [L @ Cs, -Bu @ Ki, A - Bu @ Kx - L @ Cs]])  # fmt: skip
    Bw = np.block([[np.zeros((4, 1)), Bd, np.zeros((4, 2))], [-np.ones((1, 1)), np.zeros((1, 3))],
                   [np.zeros((4, 2)), L]])  # fmt: skip
    W = np.column_stack([np.asarray(res.loop.r), np.asarray(res.loop.d), V])
    _, _, S = ss.lsim((Acl, Bw, np.eye(9), np.zeros((9, 4))), W, ts, X0=np.r_[0, 0, 0, 0, 0, xh0])
    scale = np.abs(S).max(axis=0)
    got = np.column_stack([res.loop.x, res.loop.xi, res.xhat])
    np.testing.assert_allclose(got / scale, S / scale, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.y, S[:, :4] @ Cs.T + V, rtol=0, atol=1e-15)
    # the diffrax path of the same loop, and a non-uniform grid on the exact path (every
    # step discretised with its own dt)
    dx = seajax.lqg_closed_loop(P, lqg, sc, jnp.asarray(ts), method="diffrax", xhat0=xh0,
                                sensor_noise=V, rtol=1e-11, atol=1e-14)  # fmt: skip
    got_dx = np.column_stack([dx.loop.x, dx.loop.xi, dx.xhat])
    np.testing.assert_allclose(got_dx / scale, S / scale, rtol=0, atol=1e-7)
    idx = np.r_[0:100, 100:301:5]
    tn = jnp.asarray(ts[idx])
    nu = seajax.lqg_closed_loop(P, lqg, sc, tn, xhat0=xh0, sensor_noise=V[idx])
    nu_dx = seajax.lqg_closed_loop(P, lqg, sc, tn, method="diffrax", xhat0=xh0,
                                   sensor_noise=V[idx], rtol=1e-11, atol=1e-14)  # fmt: skip
    s2 = np.abs(np.asarray(nu.loop.x)).max(axis=0)
    np.testing.assert_allclose(nu.loop.x / s2, nu_dx.loop.x / s2, rtol=0, atol=1e-7)


@pytest.mark.slow
def test_lqg_on_stepper_plant(lqg):
    ts = jnp.linspace(0.0, 0.6, 301)
    sc = seajax.Scenario(
        reference=seajax.StepReference(amplitude=0.01),
        disturbances=(seajax.StepLoad(magnitude=5.0, t_step=0.3),),
    )
    lin = seajax.lqg_closed_loop(P, lqg, sc, ts)
    stp = seajax.lqg_closed_loop(P, lqg, sc, ts, model="stepper", rtol=1e-6, atol=1e-9)
    x2s, x2l = np.asarray(stp.loop.x[:, 2]), np.asarray(lin.loop.x[:, 2])
    # the stepper has detent torque and current dynamics the model lacks: agree to 15 %
    assert np.max(np.abs(x2s - x2l)) <= 0.15 * 0.01
    # the observer converges on the nonlinear plant too (x1 measured, x2 = y0 - y1)
    pos_err = np.asarray(stp.estimation_error)[-50:, [0, 2]]
    assert np.abs(pos_err).max() < 2e-4
    assert abs(x2s[-1] - 0.01) < 1.5e-3


def test_errors(lqg):
    with pytest.raises(ValueError, match="`C` must have shape"):
        seajax.lqe(LM.A, LM.B, jnp.ones((2, 3)), QN, RN)
    with pytest.raises(ValueError, match="`QN` must have shape"):
        seajax.lqe(LM.A, LM.B, C, np.eye(3), RN)
    with pytest.raises(ValueError, match="`RN` is required"):
        seajax.sea_lqg(P, Q0, R0, sensors="positions")
    with pytest.raises(ValueError, match="`model` must be"):
        seajax.lqg_closed_loop(P, lqg, seajax.Scenario(), jnp.linspace(0, 1, 5), model="rigid")
    with pytest.raises(RuntimeError, match="lqe: estimator design failed"):
        seajax.lqe(LM.A, LM.B, jnp.zeros((1, 4)), QN, np.eye(1))
    ts = jnp.linspace(0, 1, 5)
    with pytest.raises(ValueError, match=r"`xhat0` must have shape \(4,\)"):
        seajax.lqg_closed_loop(P, lqg, seajax.Scenario(), ts, xhat0=jnp.zeros(3))
    with pytest.raises(ValueError, match=r"`sensor_noise` must have shape \(5, 2\)"):
        seajax.lqg_closed_loop(P, lqg, seajax.Scenario(), ts, sensor_noise=jnp.zeros((5, 4)))
    with pytest.raises(ValueError, match="`method='exact'` needs model='linear'"):
        seajax.lqg_closed_loop(P, lqg, seajax.Scenario(), ts, method="exact", force_limit=5.0)


def test_balanced_discretisation_of_badly_scaled_loops():
    # LQG loops carry gains near 1e8 beside unit entries: expm needs more than its 16
    # squarings unless the matrix is balanced first (exact similarity, checked vs SciPy);
    # `c2d` balances before its matrix exponential

    M = np.array([[-3.0, 2.0, 0.5], [-40.0, -6.0, 1.0], [0.0, 5.0, -2.0]])
    D = np.diag([1.0, 1e9, 1e-3])
    A = np.linalg.inv(D) @ M @ D
    B = np.linalg.inv(D) @ np.array([[1.0], [0.5], [2.0]])
    dt = 0.05
    Ad, B0, B1 = seajax.c2d(jnp.asarray(A), jnp.asarray(B), dt, method="foh")
    ref = sl.expm(A * dt)
    assert np.allclose(np.asarray(Ad), ref, rtol=1e-11, atol=1e-13 * np.abs(ref).max())
    _, B0r, B1r = seajax.c2d(jnp.asarray(M), jnp.asarray(D @ B), dt, method="foh")
    assert np.allclose(np.asarray(B0), np.linalg.inv(D) @ np.asarray(B0r), rtol=1e-10)
    assert np.allclose(np.asarray(B1), np.linalg.inv(D) @ np.asarray(B1r), rtol=1e-10)
