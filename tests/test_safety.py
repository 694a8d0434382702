"""Safety envelope: bandwidth vs python-control and closed forms, report values vs NumPy,
penalties, selection of the best safe design."""

import warnings

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import seajax
from seajax._control.closed_loop import closed_loop_matrices
from seajax._design.safety import CONSTRAINTS, phase_voltage

P = seajax.SEAParams()
Q0 = jnp.diag(10.0 ** jnp.array([4.0, 0.0, 4.0, 0.0, 6.0]))
R0 = 1e-6 * jnp.eye(1)
TS = jnp.linspace(0.0, 1.0, 501)
SC = seajax.Scenario(
    reference=seajax.StrokeReference(end=0.02, duration=0.8),
    disturbances=(seajax.ForearmLoad(profile="min_jerk", duration=0.8),),
)


@pytest.fixture(scope="module")
def loop():
    ctrl = seajax.sea_lqr(P, Q0, R0, include_rotor=True)
    res = seajax.closed_loop(P, ctrl, SC, TS, include_rotor=True)
    lm = seajax.linear_model(P, include_rotor=True)
    Acl, Bw = closed_loop_matrices(lm.A, lm.B_control, lm.B_disturbance, ctrl)
    c = jnp.zeros(5).at[2].set(1.0)
    return ctrl, res, (Acl, Bw[:, 0], c)


@pytest.mark.slow
def test_bandwidth_matches_python_control(loop):
    _, _, (A, b, c) = loop
    bw = float(seajax.bandwidth(A, b, c))
    sys = control.ss(np.asarray(A), np.asarray(b)[:, None], np.asarray(c)[None], 0)
    ref = control.bandwidth(sys) / (2 * np.pi)
    assert abs(bw - ref) <= 1e-9 * ref


def test_bandwidth_first_order_closed_form():
    a = 30.0  # rad/s
    bw = float(seajax.bandwidth(jnp.array([[-a]]), jnp.array([a]), jnp.array([1.0])))
    exact = a * np.sqrt(10**0.3 - 1) / (2 * np.pi)
    assert abs(bw - exact) <= 1e-10 * exact


@pytest.mark.slow
def test_bandwidth_gradient_matches_finite_difference():
    def bw(a):
        A = jnp.array([[0.0, 1.0], [-(a**2), -1.2 * a]])
        return seajax.bandwidth(A, jnp.array([0.0, a**2]), jnp.array([1.0, 0.0]))

    g = float(jax.grad(bw)(20.0))
    h = 1e-5
    fd = float((bw(20.0 + h) - bw(20.0 - h)) / (2 * h))
    assert abs(g - fd) <= 1e-6 * abs(fd)


@pytest.mark.slow
def test_report_values_against_numpy(loop):
    ctrl, res, cl = loop
    rep = seajax.safety_report(res, P, closed_loop=cl)
    x = np.asarray(res.x)
    rho = float(P.screw_ratio)
    defl = x[:, 0] - x[:, 2]
    f_int = 4 * float(P.k) * defl + 2 * float(P.c1) * (x[:, 1] - x[:, 3])  # springs and rods
    assert abs(float(rep.peak_interaction_force) - np.abs(f_int).max()) < 1e-9
    assert abs(float(rep.peak_deflection) - np.abs(defl).max()) < 1e-15
    assert abs(float(rep.peak_speed) - np.abs(x[:, 1]).max() / rho) < 1e-9
    u = np.asarray(res.u)
    # phase voltage by hand: i_q = rho F / (eta k_m), omega = v1 / rho
    iq = rho * u / (float(P.efficiency) * float(P.torque_constant))
    om = x[:, 1] / rho
    V = np.hypot(
        float(P.resistance) * iq + float(P.torque_constant) * om,
        P.n_r * om * float(P.inductance) * iq,
    )
    assert abs(float(rep.peak_voltage) - V.max()) < 1e-9
    assert bool(rep.ok) and rep.violations == []
    # every limit really holds (independent check of the `ok` flag)
    lim = rep.limits
    assert 4 * float(P.k) * np.abs(defl).max() <= float(lim.max_interaction_force)
    assert np.abs(u).max() <= float(seajax.stall_force(P))
    assert np.abs(x[:, 1]).max() / rho <= float(P.speed_limit)
    assert float(P.stroke_min) <= x[:, 0].min() and x[:, 0].max() <= float(P.stroke_max)
    assert bool(np.all(np.linalg.eigvals(np.asarray(cl[0])).real < 0))


def test_tight_limits_are_violated_and_named(loop):
    _, res, cl = loop
    rep = seajax.safety_report(res, P, closed_loop=cl)
    tight = seajax.SafetyLimits(
        max_interaction_force=0.5 * float(rep.peak_interaction_force),
        max_speed=0.5 * float(rep.peak_speed),
        min_bandwidth=2.0 * float(rep.bandwidth),
        max_bandwidth=4.0 * float(rep.bandwidth),
    )
    bad = seajax.safety_report(res, P, limits=tight, closed_loop=cl)
    assert not bool(bad.ok)
    assert set(bad.violations) == {"interaction_force", "speed", "bandwidth"}
    assert float(bad.margins[CONSTRAINTS.index("interaction_force")]) == pytest.approx(
        -1.0, abs=1e-12
    )


def test_penalty_and_barrier(loop):
    _, res, cl = loop
    rep = seajax.safety_report(res, P, closed_loop=cl)
    assert float(seajax.safety_penalty(rep)) == 0.0
    barrier = float(seajax.safety_penalty(rep, kind="barrier"))
    m = np.minimum(np.asarray(rep.margins), 1.0)
    assert barrier == pytest.approx(-np.sum(np.log(m)), rel=1e-12)
    tight = seajax.SafetyLimits(max_interaction_force=0.8 * float(rep.peak_interaction_force))
    bad = seajax.safety_report(res, P, limits=tight, closed_loop=cl)
    assert float(seajax.safety_penalty(bad, weight=3.0)) == pytest.approx(3.0 * 0.25**2, rel=1e-9)
    assert float(seajax.safety_penalty(bad, kind="barrier")) == np.inf


def test_select_safe_never_returns_unsafe_silently(loop):
    _, res, cl = loop
    rep = seajax.safety_report(res, P, closed_loop=cl)
    tight = seajax.SafetyLimits(max_interaction_force=0.5 * float(rep.peak_interaction_force))
    bad = seajax.safety_report(res, P, limits=tight, closed_loop=cl)
    reps = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), bad, rep)
    i, ok = seajax.select_safe(jnp.array([1.0, 2.0]), reps)  # the cheaper one is unsafe
    assert (i, ok) == (1, True)
    both_bad = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), bad)
    with pytest.warns(UserWarning, match="no design satisfies"):
        i, ok = seajax.select_safe(jnp.array([1.0, 2.0]), both_bad)
    assert ok is False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        seajax.select_safe(jnp.array([1.0, 2.0]), reps)


@pytest.mark.slow
def test_saturation_on_the_stepper_is_a_force_violation():
    ctrl = seajax.sea_lqr(P, Q0, R0, include_rotor=True)
    ts = jnp.linspace(0.0, 0.3, 151)
    sc = seajax.Scenario(reference=seajax.StepReference(amplitude=0.02))
    res = seajax.closed_loop(
        P, ctrl, sc, ts, model="stepper", force_limit=15.0, rtol=1e-6, atol=1e-9
    )
    ucmd = jax.vmap(ctrl)(res.x, res.xi, res.r)[:, 0]
    assert float(jnp.max(jnp.abs(res.u))) <= 15.0 + 1e-9
    rep = seajax.safety_report(res, P, limits=seajax.SafetyLimits(max_force=15.0), u_command=ucmd)
    assert "force" in rep.violations


@pytest.mark.slow
def test_is_hurwitz_matches_eigenvalues():
    from seajax._control.structure import is_hurwitz

    rng = np.random.default_rng(0)
    for n in (1, 3, 5, 9):
        for shift in (-3.0, -0.5, 0.5):
            A = rng.normal(size=(n, n)) + shift * np.eye(n)
            truth = bool(np.max(np.linalg.eigvals(A).real) < 0)
            assert bool(is_hurwitz(jnp.asarray(A))) == truth
    assert not bool(jax.jit(is_hurwitz)(jnp.diag(jnp.array([-1.0, 0.0]))))  # a mode at 0


def test_phase_voltage_zero_has_finite_gradient():
    g = jax.grad(lambda f: phase_voltage(P, f, 0.0))(0.0)
    assert np.isfinite(float(g))


def test_errors():
    with pytest.raises(ValueError, match="max_deflection must be > 0"):
        seajax.SafetyLimits(max_deflection=-1.0)
    with pytest.raises(ValueError, match="`kind` must be"):
        seajax.safety_penalty(None, kind="soft")
    with pytest.raises(ValueError, match="`costs` must be 1-D"):
        rep = seajax.safety_report(seajax.closed_loop(P, seajax.sea_lqr(P, Q0, R0), SC, TS[:20]), P)
        seajax.select_safe(jnp.zeros((2, 2)), rep)
