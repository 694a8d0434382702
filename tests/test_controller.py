"""The controller interface and the one closed-loop engine: loop matrices against hand-formed
ones, the engine against independent integrators (SciPy), user-defined controllers, jit, vmap
and grad through the engine, and the layering of the control package."""

import ast
import pathlib

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.integrate as si
import scipy.linalg as sl

import seajax
from seajax import (
    AbstractContinuousController,
    AbstractController,
    AbstractDiscreteController,
    ControllerMatrices,
    Scenario,
    SensorNoise,
    StepLoad,
    StepReference,
    simulate_closed_loop,
)

P = seajax.SEAParams()
Q0 = jnp.diag(10.0 ** jnp.array([4.0, 0.0, 4.0, 0.0, 6.0]))
R0 = 1e-6 * jnp.eye(1)
LM = seajax.linear_model(P)
NOISE = SensorNoise(jnp.array([1e-5, 1e-4, 1e-5, 1e-4]), jr.key(0))
SC = Scenario(StepReference(0.02, 0.02), (StepLoad(-6.0, 0.15),), NOISE)


@pytest.fixture(scope="module")
def lqi():
    return seajax.sea_lqr(P, Q0, R0)


class PD(AbstractContinuousController):
    """A user's controller: PD on the end-effector position, no state (`n_c = 0`)."""

    kp: jax.Array  # N/m
    kd: jax.Array  # N s/m

    @property
    def n_v(self):
        return 4

    def init(self):
        return jnp.zeros(0)

    def measure(self, x, v):
        return x + v

    def integrator(self, c):
        return c

    def output(self, c, y, r):
        return (self.kp * (r - y[2]) - self.kd * y[3])[None]

    def dynamics(self, c, y, r, u):
        return jnp.zeros(0)

    def linear(self):
        z = jnp.zeros
        return ControllerMatrices(
            A=z((0, 0)), B_y=z((0, 4)), B_r=z((0, 1)), C=z((1, 0)),
            D_y=jnp.array([[0.0, 0.0, -self.kp, -self.kd]]), D_r=jnp.array([[self.kp]]),
            C_y=jnp.eye(4), D_v=jnp.eye(4),
        )  # fmt: skip


class SoftLimitedPD(PD):
    """A nonlinear user's controller (PD through a tanh): no linear form, no exact path."""

    def output(self, c, y, r):
        return 15.0 * jnp.tanh(super().output(c, y, r) / 15.0)

    def linear(self):
        return None


@pytest.mark.slow
def test_every_controller_implements_the_interface(lqi):
    lqg = seajax.sea_lqg(P, Q0, R0)
    dc = seajax.discretize_lqg(P, Q0, R0, dt=1e-3)
    for c in (lqi, lqg):
        assert isinstance(c, AbstractContinuousController) and isinstance(c, AbstractController)
        assert c.linear() is not None
    assert isinstance(dc, AbstractDiscreteController) and isinstance(dc, AbstractController)
    assert lqi.init().shape == (1,) and lqg.init().shape == (5,) and dc.init().shape == (5,)
    with pytest.raises(TypeError, match="`controller` must be an AbstractController"):
        simulate_closed_loop(P, lambda x: x, SC, jnp.linspace(0, 1, 5))


def test_state_feedback_loop_matrices_are_the_augmented_loop(lqi):
    # independent: A_a - B_a K with the integrator augmentation written out by hand
    A, Bu, Bd = (np.asarray(m) for m in (LM.A, LM.B_control, LM.B_disturbance))
    K = np.asarray(lqi.K)
    Aa = np.block([[A, np.zeros((4, 1))], [np.array([[0.0, 0, 1, 0]]), np.zeros((1, 1))]])
    Ba = np.vstack([Bu, [[0.0]]])
    Bw = np.hstack([np.vstack([np.zeros((4, 1)), [[-1.0]]]), np.vstack([Bd, [[0.0]]]),
                    -Ba @ K[:, :4]])  # fmt: skip
    Acl, Bw_ = lqi.linear().close(LM.A, LM.B_control, LM.B_disturbance)
    np.testing.assert_array_equal(np.asarray(Acl), Aa - Ba @ K)
    np.testing.assert_array_equal(np.asarray(Bw_), Bw)


def test_lqg_loop_matrices_are_the_separation_form():
    lqg = seajax.sea_lqg(P, Q0, R0)
    lm = seajax.linear_model(P, include_rotor=True)
    A, Bu, Bd = (np.asarray(m) for m in (lm.A, lm.B_control, lm.B_disturbance))
    K, L, C = np.asarray(lqg.K), np.asarray(lqg.L), np.asarray(lqg.C)
    Kx, Ki, Ci = K[:, :4], K[:, 4:], np.array([[0.0, 0, 1, 0]])
    Acl = np.block([[A, -Bu @ Ki, -Bu @ Kx], [np.zeros((1, 5)), Ci],
                    [L @ C, -Bu @ Ki, A - Bu @ Kx - L @ C]])  # fmt: skip
    Acl_, Bw_ = seajax.lqg_matrices(lm.A, lm.B_control, lm.B_disturbance, lqg)
    np.testing.assert_allclose(np.asarray(Acl_), Acl, rtol=1e-15, atol=1e-15 * np.abs(Acl).max())
    np.testing.assert_array_equal(np.asarray(Bw_)[:, 2:], np.vstack([np.zeros((5, 2)), L]))


def _scipy_loop(A, B, K, Ci, ts, W, limit):
    """The saturated LQI loop integrated by SciPy (DOP853), inputs interpolated linearly."""

    def f(t, s):
        w = np.array([np.interp(t, ts, W[:, j]) for j in range(W.shape[1])])
        x, xi = s[:4], s[4:]
        u = np.clip(-K @ np.concatenate([x + w[2:], xi]), -limit, limit)[0]
        return np.concatenate([A @ x + B[:, 0] * u + B[:, 1] * w[1], Ci @ x - w[0]])

    sol = si.solve_ivp(f, (ts[0], ts[-1]), np.zeros(5), t_eval=ts, method="DOP853",
                       rtol=1e-11, atol=1e-14, max_step=ts[1] - ts[0])  # fmt: skip
    return sol.y.T


@pytest.mark.slow
def test_saturated_loop_matches_scipy(lqi):
    ts = jnp.linspace(0.0, 0.3, 301)
    res = simulate_closed_loop(P, lqi, SC, ts, force_limit=8.0, rtol=1e-11, atol=1e-14)
    W = np.asarray(SC.sample(ts, P))
    ref = _scipy_loop(np.asarray(LM.A), np.asarray(LM.B), np.asarray(lqi.K),
                      np.array([[0.0, 0, 1, 0]]), np.asarray(ts), W, 8.0)  # fmt: skip
    scale = np.abs(ref).max(axis=0)
    assert float(jnp.max(jnp.abs(res.u))) == pytest.approx(8.0)  # it saturated
    np.testing.assert_allclose(np.asarray(res.x) / scale[:4], ref[:, :4] / scale[:4], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(res.u), np.clip(np.asarray(res.u_command), -8, 8))


@pytest.mark.slow
def test_exact_and_diffrax_agree_on_a_non_uniform_grid(lqi):
    ts = jnp.asarray(np.sort(np.concatenate([np.linspace(0, 0.4, 120), [0.0213, 0.1507]])))
    ex = simulate_closed_loop(P, lqi, SC, ts, method="exact")
    dx = simulate_closed_loop(P, lqi, SC, ts, method="diffrax", rtol=1e-11, atol=1e-14)
    scale = np.abs(np.asarray(ex.x)).max(axis=0)
    np.testing.assert_allclose(np.asarray(dx.x) / scale, np.asarray(ex.x) / scale, atol=1e-8)
    traced = jax.jit(lambda t: simulate_closed_loop(P, lqi, SC, t, method="exact").x)
    with pytest.raises(RuntimeError, match="`ts` must be uniformly spaced for method='exact'"):
        traced(ts).block_until_ready()


@pytest.mark.slow
def test_user_controller_linear_and_nonlinear():
    ts = jnp.linspace(0.0, 0.3, 151)
    pd = PD(kp=jnp.asarray(2e3), kd=jnp.asarray(60.0))
    ex = simulate_closed_loop(P, pd, SC, ts)  # auto: exact (linear form)
    dx = simulate_closed_loop(P, pd, SC, ts, method="diffrax", rtol=1e-11, atol=1e-14)
    scale = np.abs(np.asarray(ex.x)).max(axis=0)
    np.testing.assert_allclose(np.asarray(dx.x) / scale, np.asarray(ex.x) / scale, atol=1e-8)
    assert ex.xc.shape == (151, 0) and ex.measured.shape == (151, 4)
    soft = SoftLimitedPD(kp=pd.kp, kd=pd.kd)
    with pytest.raises(ValueError, match="needs a linear controller"):
        simulate_closed_loop(P, soft, SC, ts, method="exact")
    res = simulate_closed_loop(P, soft, SC, ts)  # auto: diffrax
    y, r = np.asarray(res.measured), np.asarray(res.r)
    np.testing.assert_allclose(res.u, 15 * np.tanh((2e3 * (r - y[:, 2]) - 60 * y[:, 3]) / 15),
                               rtol=1e-12, atol=1e-12)  # fmt: skip
    assert float(jnp.max(jnp.abs(res.u))) < 15.0 < float(jnp.max(jnp.abs(ex.u)))


@pytest.mark.slow
def test_discrete_controller_through_the_engine():
    dc = seajax.discretize_lqg(P, Q0, R0, dt=1e-3)
    sc = Scenario(StepReference(0.01, 0.0205), (StepLoad(5.0, 0.0505),))  # between samples
    ts = jnp.arange(101) * dc.dt
    eng = simulate_closed_loop(P, dc, sc, ts, method="exact", include_rotor=True)
    wrap = seajax.discrete_closed_loop(P, dc, sc, 100)
    np.testing.assert_array_equal(np.asarray(eng.x), np.asarray(wrap.loop.x))
    # independent: the design model's recurrence in NumPy (ZOH by SciPy's expm)
    lm = seajax.linear_model(P, include_rotor=True)
    E = sl.expm(np.block([[np.asarray(lm.A), np.asarray(lm.B)], [np.zeros((2, 6))]]) * 1e-3)
    Ad, Bd = E[:4, :4], E[:4, 4:]
    x, xh, xi = np.zeros(4), np.zeros(4), np.zeros(1)
    M, C, K = np.asarray(dc.M), np.asarray(dc.C), np.asarray(dc.K)
    Adc, Bdc, umax = np.asarray(dc.Ad), np.asarray(dc.Bd)[:, 0], float(dc.u_max)
    xs = [x]
    for k in range(100):
        t = k * 1e-3
        r, d = 0.01 * (t >= 0.0205), 5.0 * (t >= 0.0505)
        xp = xh + M @ (C @ x - C @ xh)
        v = (-K @ np.concatenate([xp, xi]))[0]
        u = min(max(v, -umax), umax)
        xi = xi + (1e-3 * (xp[2] - r) if abs(v) <= umax else 0.0)
        xh = Adc @ xp + Bdc * u
        x = Ad @ x + Bd @ np.array([u, d])
        xs.append(x)
    ref = np.array(xs)
    np.testing.assert_allclose(np.asarray(eng.x), ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    with pytest.raises(ValueError, match="sample grid, spaced by `controller.dt`"):
        simulate_closed_loop(P, dc, sc, jnp.linspace(0.0, 0.1, 51))
    # traced controller (its `dt` too): the grid is checked at run time
    jitted = jax.jit(lambda c: seajax.discrete_closed_loop(P, c, sc, 100).loop.x)(dc)
    np.testing.assert_allclose(np.asarray(jitted), ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_noise_and_state_errors(lqi):
    ts = jnp.linspace(0.0, 0.1, 11)
    with pytest.raises(ValueError, match="not both"):
        simulate_closed_loop(P, lqi, SC, ts, sensor_noise=jnp.zeros((11, 4)))
    with pytest.raises(ValueError, match=r"`sensor_noise` must have shape \(11, 4\)"):
        simulate_closed_loop(P, lqi, Scenario(), ts, sensor_noise=jnp.zeros((11, 2)))
    lqg = seajax.sea_lqg(P, Q0, R0)
    with pytest.raises(ValueError, match=r"`scenario.noise.std` must have shape \(2,\)"):
        simulate_closed_loop(P, lqg, SC, ts)
    with pytest.raises(ValueError, match=r"`c0` must have shape \(1,\)"):
        simulate_closed_loop(P, lqi, SC, ts, c0=jnp.zeros(3))
    with pytest.raises(ValueError, match="`substeps` must be a positive int"):
        simulate_closed_loop(P, lqi, SC, ts, substeps=0)
    with pytest.raises(ValueError, match=r"`controller.K` must have shape \(1, 5\)"):
        simulate_closed_loop(P, eqx.tree_at(lambda c: c.K, lqi, jnp.ones((1, 4))), SC, ts)


@pytest.mark.slow
def test_jit_vmap_grad_through_the_engine(lqi):
    ts = jnp.linspace(0.0, 0.4, 201)
    sc = Scenario(StepReference(0.02), (seajax.ForearmLoad(duration=0.4),))

    def ise(p, ctrl):
        return seajax.ise(ts, simulate_closed_loop(p, ctrl, sc, ts, method="exact").error)

    # vmap over params (stiffness and forearm mass) equals the loop over them
    ks, ms = jnp.array([30e3, 50e3, 90e3]), jnp.array([1.2, 2.1, 3.4])
    batch = jax.vmap(lambda k, m: P.replace(k=k, forearm_mass=m))(ks, ms)
    vm = jax.jit(jax.vmap(ise, in_axes=(0, None)))(batch, lqi)
    one = [float(ise(P.replace(k=k, forearm_mass=m), lqi)) for k, m in zip(ks, ms)]
    np.testing.assert_allclose(np.asarray(vm), one, rtol=1e-12)
    # vmap over controller gains (a stack of designs)
    ctrls = [seajax.sea_lqr(P, q * Q0, R0) for q in (0.3, 1.0, 3.0)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *ctrls)
    vg = jax.jit(jax.vmap(lambda c: ise(P, c)))(stacked)
    np.testing.assert_allclose(np.asarray(vg), [float(ise(P, c)) for c in ctrls], rtol=1e-12)
    # grad in a plant parameter (the forearm mass reaches the load) and in the gain,
    # on the exact and on the diffrax path, against central differences

    def by_mass(m, method):
        res = simulate_closed_loop(P.replace(forearm_mass=m), lqi, sc, ts, method=method)
        return seajax.ise(ts, res.error)

    def by_gain(s):
        return ise(P, eqx.tree_at(lambda c: c.K, lqi, s * lqi.K))

    grads = {}
    for name, f, x0, h in (("mass", lambda m: by_mass(m, "exact"), 2.1, 1e-4),
                           ("gain", by_gain, 1.0, 1e-5)):  # fmt: skip
        grads[name] = float(jax.jit(jax.grad(f))(x0))
        fd = float((f(x0 + h) - f(x0 - h)) / (2 * h))
        assert grads[name] == pytest.approx(fd, rel=1e-5)
    g_dfx = float(jax.jit(jax.grad(lambda m: by_mass(m, "diffrax")))(2.1))
    assert g_dfx == pytest.approx(grads["mass"], rel=1e-3)  # to the solver's tolerance


def test_control_imports_no_design_or_tuning_module():
    root = pathlib.Path(seajax.__file__).parent
    for path in sorted((root / "_control").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.lstrip(".").startswith(("_design", "_tune", "_report")), (
                    f"{path.name} imports {node.module}"
                )
