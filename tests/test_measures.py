"""Cost measures against hand-computed values, python-control's step_info, and Lyapunov."""

import control
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

import seajax
from seajax import (
    cost_measures,
    effort,
    iae,
    ise,
    ise_lyapunov,
    itae,
    itse,
    step_info,
    weighted_sum,
)
from seajax._control.measures import DEFAULT_WEIGHTS, integrate_samples


def test_integrals_of_simple_signals():
    t = jnp.linspace(0.0, 1.0, 20001)
    e = t  # e(t) = t on [0, 1]
    tol = 1e-8
    assert abs(float(ise(t, e)) - 1 / 3) < tol
    assert abs(float(iae(t, -e)) - 1 / 2) < tol
    assert abs(float(itae(t, e)) - 1 / 3) < tol
    assert abs(float(itse(t, e)) - 1 / 4) < tol
    assert abs(float(effort(t, 2 * e)) - 4 / 3) < tol
    # trapezoid is exact for a linear integrand, rectangle is the plain sum * dt
    t3 = jnp.array([0.0, 0.5, 1.0])
    assert float(integrate_samples(t3, t3)) == 0.5
    assert float(integrate_samples(t3, t3, rule="rectangle")) == 0.75
    with pytest.raises(ValueError, match="`rule` must be 'trapezoid' or 'rectangle'"):
        ise(t3, t3, rule="simpson")
    with pytest.raises(ValueError, match="`t` and `e` must be 1-D of equal length"):
        ise(t3, jnp.ones(4))


@pytest.mark.parametrize(
    "num,den,yfinal",
    [([1.0], [1.0, 0.6, 1.0], None), ([2.0], [1.0, 3.0, 2.0], None), ([-1.0, 1.0], [1, 2, 1], None),
     ([1.0], [1.0, 0.2, 1.0], 1.0), ([-3.0], [1.0, 1.0, 4.0], None)],
)  # fmt: skip
@pytest.mark.slow
def test_step_info_matches_python_control(num, den, yfinal):
    sys = control.tf(num, den)
    T = np.linspace(0, 12, 2401)
    resp = control.step_response(sys, T)
    y = resp.outputs
    ref = control.step_info(y, T, yfinal=yfinal)
    got = step_info(jnp.asarray(T), jnp.asarray(y), yfinal=yfinal).as_dict()
    assert set(got) == set(ref)
    for k, v in ref.items():
        if np.isnan(v):
            assert np.isnan(got[k]), k
        else:
            assert abs(got[k] - v) <= 1e-9 * max(1.0, abs(v)), k


@pytest.mark.slow
def test_steady_state_peak_measures():
    assert float(
        seajax.steady_state_error(jnp.array([0.0, 0.9, 0.98]), jnp.ones(3))
    ) == pytest.approx(0.02)
    assert float(seajax.peak_interaction_force(jnp.array([1.0, -5.0, 3.0]))) == 5.0
    assert float(seajax.peak_deflection(jnp.array([1e-3, -2e-3]))) == 2e-3
    t = jnp.linspace(0, 1, 101)
    y = 1 - jnp.exp(-10 * t)
    assert float(seajax.rise_time(t, y, yfinal=1.0)) == pytest.approx(np.log(9) / 10, abs=0.011)
    assert float(seajax.overshoot(t, y)) == 0.0


@pytest.mark.slow
def test_ise_lyapunov_matches_simulation_and_quadrature():
    p = seajax.SEAParams()
    ctrl = seajax.sea_lqr(p, jnp.diag(jnp.array([1, 1, 1e6, 1, 1e8])), jnp.array([[1e-6]]))
    lm = seajax.linear_model(p)
    Acl, Bw = seajax.closed_loop_matrices(lm.A, lm.B[:, :1], lm.B[:, 1:], ctrl)
    r = 0.02
    s_inf = -np.linalg.solve(np.asarray(Acl), np.asarray(Bw[:, 0]) * r)  # equilibrium
    C = np.array([[0.0, 0, 1, 0, 0]])
    assert abs(float((C @ s_inf)[0]) - r) < 1e-12
    T = 1.0
    exact = float(ise_lyapunov(Acl, C, -s_inf, T=T))
    ts = jnp.linspace(0.0, T, 20001)
    res = seajax.closed_loop(p, ctrl, seajax.Scenario(seajax.StepReference(r)), ts)
    sim = float(ise(ts, res.error))
    assert abs(sim - exact) < 1e-6 * exact
    # independent: P from SciPy's Lyapunov solver, Phi from SciPy's expm
    A = np.asarray(Acl)
    P = sl.solve_continuous_lyapunov(A.T, -C.T @ C)
    Phi = sl.expm(A * T)
    ref = s_inf @ (P - Phi.T @ P @ Phi) @ s_inf
    assert abs(exact - ref) < 1e-9 * ref
    assert abs(float(ise_lyapunov(Acl, C, -s_inf)) - s_inf @ P @ s_inf) < 1e-9 * ref


@pytest.mark.slow
def test_cost_measures_and_weighted_sum():
    p = seajax.SEAParams()
    ts = jnp.linspace(0.0, 1.0, 1001)
    sc = seajax.Scenario(seajax.StepReference(0.02), (seajax.StepLoad(5.0, 0.5),))
    R = jnp.array([[1e-6]])
    c1 = seajax.sea_lqr(p, jnp.diag(jnp.array([1, 1, 1e6, 1, 1e8])), R)
    c2 = seajax.sea_lqr(p, jnp.diag(jnp.array([1, 1, 1e5, 1, 1e7])), R)
    slow = seajax.sea_lqr(p, jnp.eye(5), R)  # does not settle within 1 s
    r1 = seajax.closed_loop(p, c1, sc, ts)
    m1, m2 = cost_measures(r1), cost_measures(seajax.closed_loop(p, c2, sc, ts))
    m_slow = cost_measures(seajax.closed_loop(p, slow, sc, ts))
    assert np.isfinite(float(m1.settling_time)) and np.isnan(float(m_slow.settling_time))
    assert float(weighted_sum(m_slow, m1)) == np.inf
    assert float(m1.ise) == pytest.approx(float(ise(ts, r1.error)), rel=1e-12)
    assert float(m1.peak_force) == pytest.approx(float(jnp.max(jnp.abs(r1.interaction_force))))
    assert float(m1.peak_deflection) == pytest.approx(
        float(jnp.max(jnp.abs(r1.x[:, 0] - r1.x[:, 2])))
    )
    assert float(m1.overshoot) == 0.0  # below its 1 % floor: contributes 0
    expect = sum(w for k, w in DEFAULT_WEIGHTS.items() if k != "overshoot")
    assert float(weighted_sum(m1, m1)) == pytest.approx(expect, rel=1e-12)
    w = {"ise": 1.0}
    assert float(weighted_sum(m2, m1, weights=w)) == pytest.approx(
        float(m2.ise / m1.ise), rel=1e-12
    )
    with pytest.raises(ValueError, match="`weights` has unknown measure"):
        weighted_sum(m1, m1, weights={"cost": 1.0})
