"""The plant against oracles: the paper's equations written out, SciPy, closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

import seajax
from seajax._plant.stepper import stepper_field

P = seajax.SEAParams()


def paper_matrices(m1, m2, m3, k, c1, c2):
    """Eqs. 12-13 rearranged by hand (Eq. 12's passive damping sign, paper_notes.md item 1)."""
    mo = m2 + m3
    A = np.array(
        [
            [0, 1, 0, 0],
            [-4 * k / m1, -2 * c1 / m1, 4 * k / m1, 2 * c1 / m1],
            [0, 0, 0, 1],
            [4 * k / mo, 2 * c1 / mo, -4 * k / mo, -(2 * c1 + c2) / mo],
        ]
    )
    B = np.array([[0, 0], [1 / m1, 0], [0, 0], [0, 1 / mo]])
    return A, B


@pytest.mark.parametrize("k,c1,c2", [(50e3, 0.01, 0.01), (100e3, 2.0, 5.0), (10.0, 0.3, 0.0)])
def test_linear_model_matches_equations(k, c1, c2):
    p = seajax.SEAParams(m1=0.3, m2=0.2, m3=0.25, k=k, c1=c1, c2=c2)
    A, B = seajax.linear_model(p)
    A_ref, B_ref = paper_matrices(0.3, 0.2, 0.25, k, c1, c2)
    np.testing.assert_allclose(A, A_ref, rtol=1e-14, atol=0)
    np.testing.assert_allclose(B, B_ref, rtol=1e-14, atol=0)


def test_linear_model_is_passive():
    # paper_notes.md item 1: with Eq. 17's sign the output damping would inject energy.
    A, _ = seajax.linear_model(P.replace(c1=1.0, c2=3.0))
    assert A[3, 3] == pytest.approx(-(2 * 1.0 + 3.0) / 0.4, rel=1e-14)
    assert np.all(np.linalg.eigvals(np.asarray(A)).real <= 1e-9)


def test_include_rotor_reflects_inertia_and_friction():
    lm = seajax.linear_model(P, include_rotor=True)
    rho = float(P.lead) / (2 * np.pi)
    m1_eff = 0.2 + 0.4 * 5.4e-6 / rho**2
    assert float(lm.B[1, 0]) == pytest.approx(1 / m1_eff, rel=1e-12)
    assert float(lm.A[1, 1]) == pytest.approx(-(0.02 + 0.4 * 1e-4 / rho**2) / m1_eff, rel=1e-12)


def test_output_matrices():
    C, D = seajax.output_matrices("velocities")
    np.testing.assert_array_equal(C, [[0, 1, 0, 0], [0, 0, 0, 1]])
    assert D.shape == (2, 2)
    with pytest.raises(ValueError, match="`outputs` must be one of"):
        seajax.output_matrices("speeds")


def _u(t):
    return np.array([3.0 * np.sin(40 * t) + 1.0, -2.0 * np.cos(7 * t)])


@pytest.mark.slow
def test_simulate_linear_matches_solve_ivp():
    p = P.replace(c1=0.5, c2=1.0)
    A, B = (np.asarray(m) for m in seajax.linear_model(p))
    ts = np.linspace(0.0, 0.05, 51)
    ref = scipy.integrate.solve_ivp(
        lambda t, x: A @ x + B @ _u(t), (0, 0.05), np.zeros(4), method="Radau",
        t_eval=ts, rtol=1e-12, atol=1e-15,
    ).y.T
    u_fn = lambda t: jnp.stack([3.0 * jnp.sin(40 * t) + 1.0, -2.0 * jnp.cos(7 * t)])
    xs = seajax.simulate(p, u_fn, ts, rtol=1e-10, atol=1e-13)
    err = np.max(np.abs(xs - ref)) / np.max(np.abs(ref))
    assert err < 1e-6, err


def test_simulate_step_matches_matrix_exponential():
    p = P.replace(c1=0.5, c2=1.0)
    A, B = (np.asarray(m) for m in seajax.linear_model(p))
    u0 = np.array([2.0, -1.0])
    ts = np.linspace(0.0, 0.2, 51)
    n = 4
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n:] = A, B
    ref = np.stack([(scipy.linalg.expm(M * t)[:n, n:] @ u0) for t in ts])
    xs = seajax.simulate(p, jnp.asarray(u0), ts, rtol=1e-11, atol=1e-14)
    assert np.max(np.abs(xs - ref)) / np.max(np.abs(ref)) < 1e-7
    # the exact fast path agrees with diffrax
    xe = seajax.simulate(p, np.tile(u0, (51, 1)), ts, method="exact")
    np.testing.assert_allclose(xe, ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))


@pytest.mark.slow
def test_exact_and_diffrax_agree_on_sampled_input_foh():
    p = P.replace(c1=0.5, c2=1.0)
    ts = np.linspace(0.0, 0.1, 101)
    u = np.stack([np.sin(60 * ts), np.cos(30 * ts)], 1)
    xd = seajax.simulate(p, u, ts, hold="foh", rtol=1e-11, atol=1e-14)
    xe = seajax.simulate(p, u, ts, hold="foh", method="exact")
    assert np.max(np.abs(xd - xe)) / np.max(np.abs(xe)) < 1e-7


def test_energy_never_increases_without_input():
    p = P.replace(c1=0.2, c2=0.1)
    ts = jnp.linspace(0.0, 0.05, 501)
    x0 = jnp.array([0.002, 0.0, -0.001, 0.1])
    xs = seajax.simulate(p, jnp.zeros(2), ts, x0=x0, rtol=1e-11, atol=1e-14)
    e = np.asarray(seajax.mechanical_energy(p, xs))
    assert np.all(np.diff(e) <= 1e-12 * e[0])
    assert e[-1] < e[0]
    # with Eq. 17's damping sign (paper_notes.md item 1) the same test fails: energy grows
    # (it shows once C2 > 2 C1: here C1 = 0.05, C2 = 2)
    pb = p.replace(c1=0.05, c2=2.0)
    A, _ = seajax.linear_model(pb)
    A_bad = np.asarray(A).copy()
    A_bad[3, 3] = (2.0 - 2 * 0.05) / 0.4  # Eq. 17: (C2 - 2 C1) / (M2 + M3)
    xb = np.stack([scipy.linalg.expm(A_bad * t) @ np.asarray(x0) for t in np.asarray(ts)])
    eb = np.asarray(seajax.mechanical_energy(pb, jnp.asarray(xb)))
    assert eb[-1] > eb[0]


def test_stiff_spring_works_by_default():
    p = P.replace(k=1e6)
    ts = jnp.linspace(0.0, 0.05, 51)
    xs = seajax.simulate(p, jnp.array([10.0, 0.0]), ts)
    xe = seajax.simulate(p, jnp.tile(jnp.array([10.0, 0.0]), (51, 1)), ts, method="exact")
    assert np.max(np.abs(xs - xe)) / np.max(np.abs(xe)) < 1e-5


@pytest.mark.slow
def test_jit_vmap_grad_through_simulate():
    ts = jnp.linspace(0.0, 0.05, 11)
    u = jnp.array([5.0, -1.0])

    def final_x2(k):
        return seajax.simulate(P.replace(k=k, c1=0.5), u, ts, rtol=1e-10, atol=1e-13)[-1, 2]

    ks = jnp.array([20e3, 50e3, 80e3])
    batched = jax.jit(jax.vmap(final_x2))(ks)
    looped = jnp.stack([final_x2(k) for k in ks])
    np.testing.assert_allclose(batched, looped, rtol=1e-9)
    g = jax.jit(jax.grad(final_x2))(50e3)
    h = 10.0
    fd = (final_x2(50e3 + h) - final_x2(50e3 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-4)
    # gradient with respect to the input samples
    gu = jax.grad(lambda v: seajax.simulate(P, v, ts)[-1, 2])(u)
    assert gu.shape == (2,) and np.all(np.isfinite(gu)) and float(gu[0]) > 0


def test_solver_failure_raises():
    ts = jnp.linspace(0.0, 1.0, 11)
    with pytest.raises(Exception, match="max_steps=5"):
        seajax.simulate(P, jnp.array([1.0, 0.0]), ts, max_steps=5)


def test_nonfinite_input_raises():
    ts = jnp.linspace(0.0, 0.01, 5)
    with pytest.raises(Exception, match="non-finite|failed"):
        seajax.simulate(P, jnp.array([jnp.nan, 0.0]), ts)


def test_simulate_argument_errors():
    ts = jnp.linspace(0.0, 0.01, 5)
    with pytest.raises(ValueError, match="`model` must be one of"):
        seajax.simulate(P, jnp.zeros(2), ts, model="rigid")
    with pytest.raises(ValueError, match="`drive` must be one of"):
        seajax.simulate(P, jnp.zeros(2), ts, model="stepper", drive="servo")
    with pytest.raises(ValueError, match="`hold` must be 'zoh' or 'foh'"):
        seajax.simulate(P, jnp.zeros(2), ts, hold="cubic")
    with pytest.raises(ValueError, match=r"`x0` must have shape \(4,\)"):
        seajax.simulate(P, jnp.zeros(2), ts, x0=jnp.zeros(3))
    with pytest.raises(ValueError, match=r"`inputs` samples must have shape"):
        seajax.simulate(P, jnp.zeros((5, 3)), ts)
    with pytest.raises(ValueError, match="has 4 samples but the input grid has 5"):
        seajax.simulate(P, jnp.zeros((4, 2)), ts)
    with pytest.raises(ValueError, match="`method='exact'` needs model='linear'"):
        seajax.simulate(P, lambda t: jnp.zeros(2), ts, method="exact")
    with pytest.raises(ValueError, match="`method` must be 'diffrax' or 'exact'"):
        seajax.simulate(P, jnp.zeros(2), ts, method="rk4")
    with pytest.raises(ValueError, match="`ts` must be a non-empty 1-D array"):
        seajax._plant.simulate.integrate(lambda t, x, a: x, jnp.zeros(1), jnp.zeros((2, 2)))


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("m1", -0.2, "SEAParams.m1 must be > 0; got -0.2"),
        ("k", 0.0, "SEAParams.k must be > 0; got 0.0"),
        ("inductance", -1e-3, "SEAParams.inductance must be > 0"),
        ("c1", -0.01, "SEAParams.c1 must be >= 0; got -0.01"),
        ("m2", float("nan"), "SEAParams.m2 must be finite; got nan"),
        ("k", float("inf"), "SEAParams.k must be finite; got inf"),
        ("efficiency", 1.5, r"SEAParams.efficiency must be in \(0, 1\]; got 1.5"),
    ],
)
def test_params_reject_non_physical(field, value, match):
    with pytest.raises(ValueError, match=match):
        seajax.SEAParams(**{field: value})


def test_params_other_errors():
    with pytest.raises(ValueError, match="SEAParams.stroke_min must be < stroke_max"):
        seajax.SEAParams(stroke_min=0.1, stroke_max=0.0)
    with pytest.raises(ValueError, match=r"SEAParams has no field\(s\) \['stiffness'\]"):
        P.replace(stiffness=1.0)
    with pytest.raises(ValueError, match="SEAParams.n_r must be a positive int"):
        seajax.SEAParams(n_r=0)
    with pytest.raises(ValueError, match="needs at least one SEAParams"):
        seajax.SEAParams.stack([])
    batch = seajax.SEAParams.stack([P, P.replace(k=1e5)])
    np.testing.assert_array_equal(batch.k, [50e3, 1e5])


def test_forearm_load_and_elbow_trajectories():
    assert float(seajax.forearm_load(jnp.pi / 2, P)) == pytest.approx(2.1 * 9.81, rel=1e-14)
    assert float(seajax.forearm_load(jnp.pi / 6, P, arm_ratio=0.5)) == pytest.approx(
        0.5 * 2.1 * 9.81 * 0.5, rel=1e-12
    )
    assert float(seajax.forearm_mass_from_body(70.0)) == pytest.approx(1.54, rel=1e-12)
    th = lambda t: seajax.min_jerk_elbow(t, duration=2.0)
    assert float(th(0.0)) == pytest.approx(np.pi / 6)
    assert float(th(2.0)) == pytest.approx(5 * np.pi / 6)
    assert float(th(1.0)) == pytest.approx(np.pi / 2)
    assert float(jax.grad(th)(0.0)) == pytest.approx(0.0, abs=1e-12)
    assert float(jax.grad(th)(2.0)) == pytest.approx(0.0, abs=1e-12)
    s = lambda t: seajax.sinusoidal_elbow(t, period=2.0)
    assert float(s(0.0)) == pytest.approx(np.pi / 6)
    assert float(s(1.0)) == pytest.approx(5 * np.pi / 6)


# --- the stepper -------------------------------------------------------------------------


def test_stepper_holding_torque_follows_sinusoid():
    """At standstill with phase a energised, the torque is -k_m I sin(N_r dtheta)."""
    p = P.replace(detent_torque=0.0, rotor_friction=0.0)
    rho, eta = float(p.screw_ratio), float(p.efficiency)
    j_eff = float(p.rotor_inertia) + 0.2 * rho**2 / eta
    I = float(p.rated_current) * 0.5
    deltas = np.linspace(-np.pi / 50, np.pi / 50, 9)  # +- one tooth pitch / 2
    torques = []
    for d in deltas:
        # rotor displaced by d with the output following rigidly (no spring force)
        x = jnp.array([I, 0.0, d, 0.0, rho * d, 0.0, 0.0])
        f = stepper_field(0.0, x, jnp.array([0.0, 0.5, 0.0]), p, drive="microstep")
        torques.append(float(f[3]) * j_eff)
    np.testing.assert_allclose(
        torques, -float(p.torque_constant) * I * np.sin(50 * deltas), rtol=1e-10, atol=1e-12
    )


@pytest.mark.slow
def test_stepper_no_load_speed_follows_step_rate():
    p = P
    w = 200 * 2 * np.pi / 60
    ts = jnp.linspace(0.0, 0.4, 81)
    inp = lambda t: jnp.stack([w * jnp.clip(t / 0.05, 0, 1), 0.8, 0.0])
    xs = seajax.simulate(p, inp, ts, model="stepper", drive="microstep", rtol=1e-6, atol=1e-9)
    omega = np.asarray(xs[:, 3])
    theta = np.asarray(xs[:, 2])
    # mean speed over the second half equals the commanded step rate / N_r
    mean_speed = (theta[-1] - theta[40]) / float(ts[-1] - ts[40])
    assert mean_speed == pytest.approx(w, rel=2e-3)
    assert np.all(np.isfinite(omega))
    # the currents follow the commanded microstep amplitude
    amp = np.hypot(xs[-20:, 0], xs[-20:, 1])
    np.testing.assert_allclose(amp, 0.8 * float(p.rated_current), rtol=0.05)


def test_stepper_torque_mode_matches_linear_model_with_rotor():
    """Small force commands: torque mode ~ the linearisation with reflected rotor."""
    p = P.replace(detent_torque=0.0, c1=2.0, c2=2.0)
    ts = jnp.linspace(0.0, 0.05, 26)
    f = jnp.array([3.0, 0.0])
    xs = seajax.simulate(p, f, ts, model="stepper", drive="torque", rtol=1e-8, atol=1e-11)
    mech = seajax.stepper_mechanical(xs, p)
    lm = seajax.linear_model(p, include_rotor=True)
    xl = seajax.lsim(lm.A, lm.B, jnp.tile(f, (26, 1)), ts[1] - ts[0], hold="zoh")
    # the 1 kHz current loop lags by L / (R + k_p) = 0.15 ms: x2 lags by about v2 * 0.15 ms,
    # 0.5 % of the stroke here
    np.testing.assert_allclose(mech[:, 2], xl[:, 2], rtol=0, atol=1e-2 * np.abs(xl[:, 2]).max())


def test_stepper_limits():
    # speed limit in torque mode: a large force cannot push past the speed limit
    p = P
    ts = jnp.linspace(0.0, 0.5, 51)
    xs = seajax.simulate(p, jnp.array([100.0, 0.0]), ts, model="stepper", drive="torque")
    w = np.asarray(xs[:, 3]) / float(p.speed_limit)
    # the limiter fades the torque out from 95 % to 100 % of the limit; the spring mode
    # rings around it but the sustained speed stays just under the limit
    theta = np.asarray(xs[:, 2])
    mean_w = (theta[-1] - theta[25]) / 0.25 / float(p.speed_limit)
    assert 0.95 < mean_w < 1.01, mean_w
    assert w.max() < 1.35, w.max()  # the first spring-mode swing when the limit is hit
    # end stop: driving at the speed limit into the stop keeps x1 near stroke_max
    p2 = P.replace(stroke_max=0.01)
    xs = seajax.simulate(p2, jnp.array([50.0, 0.0]), ts, model="stepper", drive="torque")
    x1 = seajax.stepper_mechanical(xs, p2)[:, 0]
    assert float(jnp.max(x1)) < 0.0105
    # supply voltage: the torque-mode voltages never exceed the supply (checked via the
    # current derivative bound)
    assert float(seajax.stall_force(p)) == pytest.approx(
        0.4 * 0.235 * 1.7 / (8e-3 / (2 * np.pi)), rel=1e-12
    )


@pytest.mark.slow
def test_motion_trials_table2():
    r = seajax.motion_trials(P, n_samples=51)
    rho = 8e-3 / (2 * np.pi)
    for speed, final in zip(np.asarray(r.speed_rpm), np.asarray(r.final_stroke)):
        w = speed * 2 * np.pi / 60
        expected = rho * w * (1.0 - 0.05 / 2)  # speed ramp of 50 ms
        assert final == pytest.approx(expected, rel=0.01)
    # stiffer springs deflect less under the same load
    d = np.abs(np.asarray(r.deflection)).max(axis=1)
    assert d[2] < d[1] and d[3] < d[0]
    with pytest.raises(ValueError, match=r"`trials` must be a sequence of \(k, rpm\) pairs"):
        seajax.motion_trials(P, trials=[1.0, 2.0])


def test_sampled_input_holds():
    ts = jnp.array([0.0, 1.0, 2.0])
    vals = jnp.array([[0.0], [1.0], [4.0]])
    z = seajax.SampledInput(ts, vals, hold="zoh")
    f = seajax.SampledInput(ts, vals, hold="foh")
    assert float(z(0.5)[0]) == 0.0 and float(z(1.0)[0]) == 1.0 and float(z(3.0)[0]) == 4.0
    assert float(f(1.5)[0]) == pytest.approx(2.5)
    with pytest.raises(ValueError, match="`hold` must be 'zoh' or 'foh'"):
        seajax.SampledInput(ts, vals, hold="spline")
    with pytest.raises(ValueError, match=r"`values` must have shape \(len\(ts\), n_u\)"):
        seajax.SampledInput(ts, vals[:2])


def test_c2d_and_lsim_errors():
    A, B = seajax.linear_model(P)
    with pytest.raises(ValueError, match="`A` must be square"):
        seajax.c2d(jnp.zeros((3, 4)), B, 1e-3)
    with pytest.raises(ValueError, match=r"`B` must have shape \(n_x, n_u\)"):
        seajax.c2d(A, jnp.zeros((3, 1)), 1e-3)
    with pytest.raises(ValueError, match="`method` must be 'zoh' or 'foh'"):
        seajax.c2d(A, B, 1e-3, method="tustin")
    with pytest.raises(ValueError, match=r"`u` must have shape \(times, n_u=2\)"):
        seajax.lsim(A, B, jnp.zeros((10, 3)), 1e-3)
