"""Closed loop: the PSO task's reference values, exact vs diffrax vs python-control, stepper."""

import control
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import seajax
from seajax import (
    ForearmLoad,
    Scenario,
    SensorNoise,
    StepLoad,
    StepReference,
    StrokeReference,
    closed_loop,
    sea_lqr,
)

P = seajax.SEAParams()
TS = jnp.linspace(0.0, 1.0, 1001)
TASK = Scenario(StepReference(0.02), (ForearmLoad(),))  # docs/pso_lqr_task.md


def _task_fitness(q, rw):
    ctrl = sea_lqr(P, q * jnp.eye(5), (rw * 1e-6)[None, None], throw=False)
    res = closed_loop(P, ctrl, TASK, TS, method="exact")
    dt = TS[1] - TS[0]
    return jnp.sum(res.error**2) * dt + 1e-9 * jnp.sum(res.u**2) * dt


fitness = jax.jit(jax.vmap(_task_fitness))


@pytest.fixture(scope="module")
def lqi():
    return sea_lqr(P, jnp.eye(5), jnp.array([[1e-6]]))


@pytest.mark.slow
def test_pso_task_reference_values():
    q = jnp.array([1.0, 1.0, 100.0, 3.0])
    rw = jnp.array([1.0, 100.0, 1.0, 10.0])
    ref = np.array([8.7645e-05, 8.4838e-04, 9.1931e-05, 8.5469e-05])  # 5 digits given
    np.testing.assert_allclose(fitness(q, rw), ref, rtol=1e-4)
    # K depends on q / r_w only (paper_notes.md item 14)
    np.testing.assert_allclose(fitness(q * 7.0, rw * 7.0), fitness(q, rw), rtol=1e-8)


@pytest.mark.slow
def test_exact_path_matches_forced_response(lqi):
    sc = Scenario(
        StrokeReference(0.0, 0.03, 0.4),
        (ForearmLoad(profile="min_jerk"), StepLoad(5.0, 0.6)),
        SensorNoise(jnp.array([1e-5, 1e-4, 1e-5, 1e-4]), jr.key(0)),
    )
    res = closed_loop(P, lqi, sc, TS, method="exact")
    lm = seajax.linear_model(P)
    Acl, Bw = seajax.closed_loop_matrices(lm.A, lm.B[:, :1], lm.B[:, 1:], lqi)
    W = np.asarray(sc.sample(TS))
    sysc = control.ss(np.asarray(Acl), np.asarray(Bw), np.eye(5), 0)
    out = control.forced_response(sysc, np.asarray(TS), W.T).outputs.T
    np.testing.assert_allclose(res.x, out[:, :4], rtol=0, atol=1e-9 * np.abs(out).max())
    np.testing.assert_allclose(res.xi[:, 0], out[:, 4], rtol=0, atol=1e-9 * np.abs(out).max())
    u = -(np.asarray(lqi.K) @ (out.T + np.vstack([W[:, 2:].T, 0 * W[:, :1].T])))[0]
    np.testing.assert_allclose(res.u, u, rtol=0, atol=1e-8 * np.abs(u).max())


@pytest.mark.slow
def test_exact_agrees_with_diffrax(lqi):
    sc = Scenario(StepReference(0.02, 0.1), (ForearmLoad(), StepLoad(-3.0, 0.5)))
    ts = jnp.linspace(0.0, 0.8, 401)
    ex = closed_loop(P, lqi, sc, ts, method="exact")
    dx = closed_loop(P, lqi, sc, ts, method="diffrax")
    scale = np.abs(np.asarray(ex.x)).max(axis=0)
    np.testing.assert_allclose(dx.x / scale, ex.x / scale, rtol=0, atol=1e-6)
    np.testing.assert_allclose(dx.u, ex.u, rtol=0, atol=1e-6 * np.abs(ex.u).max())


@pytest.mark.slow
def test_saturation(lqi):
    sc = Scenario(StepReference(0.02), (ForearmLoad(duration=0.3),))
    ts = jnp.linspace(0.0, 0.3, 301)
    sat = closed_loop(P, lqi, sc, ts, force_limit=12.0)  # auto -> diffrax
    free = closed_loop(P, lqi, sc, ts)
    assert float(jnp.max(jnp.abs(sat.u))) <= 12.0 + 1e-12
    assert float(jnp.max(jnp.abs(free.u))) > 15.0
    assert float(jnp.max(jnp.abs(sat.y - free.y))) > 1e-4
    with pytest.raises(
        ValueError, match="`method='exact'` needs model='linear' and force_limit=None"
    ):
        closed_loop(P, lqi, sc, ts, method="exact", force_limit=2.0)
    with pytest.raises(ValueError, match="`force_limit` must be a number, 'stall' or None"):
        closed_loop(P, lqi, sc, ts, force_limit="max")


@pytest.mark.slow
def test_stepper_torque_mode_tracks_like_its_linearisation():
    ctrl = sea_lqr(P, jnp.eye(5), jnp.array([[1e-6]]), include_rotor=True)
    sc = Scenario(StepReference(0.02), (ForearmLoad(duration=0.1),))
    ts = jnp.linspace(0.0, 0.1, 101)
    st = closed_loop(P, ctrl, sc, ts, model="stepper", rtol=1e-6, atol=1e-9)
    lin = closed_loop(P, ctrl, sc, ts, include_rotor=True)
    assert st.state.shape == (101, 7)
    stall = float(seajax._plant.stepper.stall_force(P))
    assert float(jnp.max(jnp.abs(st.u))) <= stall
    # detent torque and the current loop are the only differences: micrometres
    assert float(jnp.max(jnp.abs(st.y - lin.y))) < 2e-5
    assert float(jnp.max(jnp.abs(lin.y))) > 1e-3


@pytest.mark.slow
def test_gradient_of_closed_loop_cost_matches_finite_differences():
    def cost(logq):
        return _task_fitness(jnp.exp(logq), jnp.asarray(1.0))

    g = jax.jit(jax.grad(cost))(jnp.log(30.0))  # off the optimal ridge q/r_w ~ 0.3
    h = 3e-3  # central FD: truncation ~1e-6 here, roundoff grows below
    lq = jnp.log(30.0) + jnp.array([h, -h])
    f = fitness(jnp.exp(lq), jnp.full(2, 1.0))
    np.testing.assert_allclose(g, (f[0] - f[1]) / (2 * h), rtol=1e-5)


@pytest.mark.slow
def test_lqi_rejects_step_load_and_feedforward_tracks():
    ts = jnp.linspace(0.0, 3.0, 3001)
    fast = sea_lqr(P, jnp.diag(jnp.array([1, 1, 1e6, 1, 1e8])), jnp.array([[1e-6]]))
    res = closed_loop(P, fast, Scenario(StepReference(0.02), (StepLoad(10.0, 1.0),)), ts)
    assert abs(float(res.error[-1])) < 1e-6 * 0.02
    assert float(jnp.max(jnp.abs(res.error[1100:1500]))) > 1e-6  # the load did disturb it
    ff = sea_lqr(
        P, jnp.diag(jnp.array([1, 1, 1e6, 1])), jnp.array([[1e-6]]), tracking="feedforward"
    )
    res = closed_loop(P, ff, Scenario(StepReference(0.02), ()), ts)
    assert abs(float(res.error[-1])) < 1e-6 * 0.02
    res = closed_loop(P, ff, Scenario(StepReference(0.02), (StepLoad(10.0, 1.0),)), ts)
    assert abs(float(res.error[-1])) > 1e-5  # feed-forward leaves a load offset


@pytest.mark.slow
def test_exact_path_steps_a_non_uniform_grid_exactly(lqi):
    # a grid that thins out: every step is discretised with its own dt (no uniform-step
    # assumption); the oracle is the same loop on a uniform grid that contains every
    # sample, its inputs linear between the coarse samples (a step load at a sample time)
    fine = jnp.linspace(0.0, 0.6, 601)
    idx = np.r_[0:200, 200:400:4, 400:601:10]
    sc = Scenario(StepReference(0.02), (StepLoad(-4.0, float(fine[200])),))
    coarse = closed_loop(P, lqi, sc, fine[idx], method="exact")
    W = np.asarray(sc.sample(fine[idx], P))
    tf, tc = np.asarray(fine), np.asarray(fine[idx])
    Wf = np.stack([np.interp(tf, tc, W[:, j]) for j in range(6)], axis=1)
    lm = seajax.linear_model(P)
    Acl, Bw = seajax.closed_loop_matrices(lm.A, lm.B[:, :1], lm.B[:, 1:], lqi)
    ref = seajax.lsim(Acl, Bw, Wf, fine[1] - fine[0], hold="foh")[idx]
    scale = np.abs(np.asarray(ref)).max(axis=0)
    np.testing.assert_allclose(np.asarray(coarse.x) / scale[:4], ref[:, :4] / scale[:4], atol=1e-9)


@pytest.mark.slow
def test_forearm_load_takes_the_mass_of_the_simulated_params(lqi):
    sc = Scenario(StepReference(0.02), (ForearmLoad(),))
    heavy = P.replace(forearm_mass=3.5)
    base = closed_loop(P, lqi, sc, TS)
    res = closed_loop(heavy, lqi, sc, TS)
    theta = np.pi / 6 + 2 * np.pi / 3 * np.clip(np.asarray(TS), 0, 1)
    np.testing.assert_allclose(res.d, 3.5 * 9.81 * np.sin(theta), rtol=1e-13)
    np.testing.assert_allclose(base.d, 2.1 * 9.81 * np.sin(theta), rtol=1e-13)
    assert float(jnp.max(jnp.abs(res.y - base.y))) > 1e-6  # the heavier arm moves the loop
    # an explicit mass wins over the params' (the forearm mass enters only the load)
    fixed = closed_loop(heavy, lqi, Scenario(StepReference(0.02), (ForearmLoad(mass=2.1),)), TS)
    np.testing.assert_array_equal(np.asarray(fixed.x), np.asarray(base.x))
    np.testing.assert_allclose(ForearmLoad(g=9.0).resolve(heavy)(0.5), 3.5 * 9.0, rtol=1e-14)
    # the stepper and the held (discrete) paths resolve it too
    dc = seajax.discretize_lqg(P, jnp.eye(5), jnp.array([[1e-6]]), dt=1e-3)
    held = seajax.discrete_closed_loop(heavy, dc, sc, 50, model="linear", method="exact")
    np.testing.assert_allclose(held.loop.d, 3.5 * 9.81 * np.sin(theta[:51]), rtol=1e-13)


def test_noise_is_keyed():
    n1 = SensorNoise(jnp.ones(4), jr.key(1)).sample(TS)
    n2 = SensorNoise(jnp.ones(4), jr.key(1)).sample(TS)
    n3 = SensorNoise(jnp.ones(4), jr.key(2)).sample(TS)
    np.testing.assert_array_equal(n1, n2)
    assert float(jnp.max(jnp.abs(n1 - n3))) > 0.1
    assert abs(float(jnp.std(n1)) - 1.0) < 0.05


def test_scenario_signals():
    np.testing.assert_allclose(StrokeReference(0.0, 0.04, 0.5)(0.25), 0.02, rtol=1e-12)
    np.testing.assert_allclose(StrokeReference(0.0, 0.04, 0.5)(0.9), 0.04, rtol=1e-12)
    np.testing.assert_allclose(ForearmLoad()(0.5), 2.1 * 9.81, rtol=1e-12)  # 90 deg
    np.testing.assert_allclose(ForearmLoad()(0.0), 2.1 * 9.81 * 0.5, rtol=1e-12)  # 30 deg
    np.testing.assert_allclose(ForearmLoad(profile="sinusoidal")(0.5), 2.1 * 9.81, rtol=1e-12)
    assert float(StepLoad(4.0, 0.5)(0.49)) == 0.0 and float(StepLoad(4.0, 0.5)(0.5)) == 4.0
    with pytest.raises(ValueError, match="`profile` must be"):
        ForearmLoad(profile="cubic")


def test_closed_loop_argument_errors(lqi):
    sc = Scenario()
    with pytest.raises(ValueError, match="`model` must be 'linear' or 'stepper'"):
        closed_loop(P, lqi, sc, TS, model="rigid")
    with pytest.raises(ValueError, match="`method` must be 'auto', 'exact', 'diffrax' or 'rk4'"):
        closed_loop(P, lqi, sc, TS, method="euler")
    with pytest.raises(ValueError, match="`ts` must be a 1-D array of at least 2 times"):
        closed_loop(P, lqi, sc, jnp.array([0.0]), method="exact")
    with pytest.raises(ValueError, match="`x0` must have shape \\(4,\\)"):
        closed_loop(P, lqi, sc, TS, x0=jnp.zeros(5))
    with pytest.raises(ValueError, match="`tracking` must be"):
        sea_lqr(P, jnp.eye(5), jnp.eye(1), tracking="pid")
