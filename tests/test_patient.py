"""The patient model: hand-computed cases, the paper's patient, the engine with a limb."""

import math

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import seajax
from seajax._plant.patient import Patient, sample_patients

jax.config.update("jax_enable_x64", True)
DEG = math.pi / 180


def test_from_body_matches_the_worked_example():
    # Winter Table 4.1, 70 kg, 1.75 m (docs/patients.md): L = 0.2555 m, m = 1.54 kg,
    # r_cm = 0.682 L = 0.1743 m, I = m (0.827 L)^2 = 0.0688 kg m^2
    p = Patient.from_body(70.0, 1.75)
    L = 0.146 * 1.75
    np.testing.assert_allclose(p.forearm_mass, 1.54, rtol=1e-12)
    np.testing.assert_allclose(p.com_distance, 0.682 * L, rtol=1e-12)
    np.testing.assert_allclose(p.inertia, 0.0688, rtol=2e-3)
    np.testing.assert_allclose(p.inertia, 1.54 * (0.827 * L) ** 2, rtol=1e-12)
    np.testing.assert_allclose(p.reflected_mass, 1.54 * (0.827 / 0.682) ** 2, rtol=1e-12)


@pytest.mark.parametrize(
    "mas, k, b", [(0.0, 0.65, 0.10), (1.0, 1.54, 0.39), (2.0, 2.43, 0.67), (3.0, 3.32, 0.96)]
)
def test_mas_indexed_stiffness_and_damping(mas, k, b):
    # McCrea et al. 2003 fits for 70 kg, N m/rad and N m s/rad (docs/patients.md)
    p = Patient.from_body(70.0, 1.75, mas=mas)
    np.testing.assert_allclose(p.stiffness, k, atol=0.006)
    np.testing.assert_allclose(p.damping, b, atol=0.006)
    np.testing.assert_allclose(p.catch_gain, 2.1 * mas / 3, rtol=1e-12)


def test_load_puts_the_limb_on_the_output_plate():
    params = seajax.SEAParams()
    p = Patient.from_body(80.0, 1.8, mas=2.0)
    q = p.load(params)
    a = p.com_distance
    np.testing.assert_allclose(q.m3, params.m3 + p.inertia / a**2, rtol=1e-14)
    np.testing.assert_allclose(q.c2, params.c2 + p.damping / a**2, rtol=1e-14)
    np.testing.assert_allclose(q.forearm_mass, p.forearm_mass, rtol=1e-14)
    assert float(q.k) == float(params.k) and float(q.m1) == float(params.m1)


def test_plate_force_by_hand():
    p = Patient(stiffness=2.0, com_distance=0.2, rest_angle=100 * DEG, start_angle=30 * DEG,
                catch_gain=1.5, catch_velocity=0.5, catch_width=1e-3)
    # at rest at the start: the passive torque K (theta_rest - theta_0) pushes toward rest
    np.testing.assert_allclose(p.plate_force(0.0, 0.0), 2.0 * (70 * DEG) / 0.2, rtol=1e-12)
    # 20 mm of plate travel turns the elbow by 0.1 rad
    np.testing.assert_allclose(
        p.plate_force(0.02, 0.0), -2.0 * (30 * DEG + 0.1 - 100 * DEG) / 0.2, rtol=1e-12
    )
    # the catch: zero well below the threshold, G (|w| - w_th) well above, odd
    base = float(p.plate_force(0.0, 0.0))
    np.testing.assert_allclose(float(p.plate_force(0.0, 0.2 * 0.3)) - base, 0.0, atol=1e-12)
    w = 2.0  # rad/s elbow: v2 = 0.4 m/s
    np.testing.assert_allclose(
        float(p.plate_force(0.0, 0.2 * w)) - base, -1.5 * (w - 0.5) / 0.2, rtol=1e-9
    )
    np.testing.assert_allclose(
        float(p.plate_force(0.0, -0.2 * w)) - base, 1.5 * (w - 0.5) / 0.2, rtol=1e-9
    )


@pytest.mark.slow
def test_the_papers_patient_adds_nothing_but_the_weight():
    p = Patient.paper()
    assert float(p.reflected_mass) == 0.0 and float(p.plate_force(0.01, 0.3)) == 0.0
    assert float(p.forearm_mass) == 2.1
    params = seajax.SEAParams()
    K = seajax.sea_lqr(params, jnp.eye(5), jnp.array([[1e-6]]))
    scen = seajax.Scenario(reference=seajax.StepReference(), disturbances=(seajax.ForearmLoad(),))
    ts = jnp.linspace(0, 0.3, 301)
    a = seajax.simulate_closed_loop(params, K, scen, ts, method="diffrax")
    b = seajax.simulate_closed_loop(params, K, scen, ts, method="diffrax", patient=p)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-15)


@pytest.mark.slow
def test_engine_with_a_linear_limb_matches_the_loaded_linear_model():
    """No catch: the limb is linear (inertia, damping, stiffness, a constant passive
    torque); the engine's diffrax run equals the exact run of the hand-loaded model."""
    params = seajax.SEAParams()
    p = Patient.from_body(75.0, 1.7, mas=2.0, catch_gain=0.0)
    ctrl = seajax.sea_lqr(params, jnp.diag(jnp.array([1e3, 1.0, 1e5, 1.0, 1e6])),
                          jnp.array([[1e-4]]))
    ts = jnp.linspace(0, 0.5, 501)
    scen = seajax.Scenario(reference=seajax.StepReference())
    got = seajax.simulate_closed_loop(params, ctrl, scen, ts, method="diffrax", patient=p,
                                      rtol=1e-11, atol=1e-13)
    # by hand: the loaded plant, the stiffness on the v2 row, the offset as a step load
    loaded = p.load(params)
    lm = seajax.linear_model(loaded)
    A = np.asarray(lm.A).copy()
    A[3, 2] -= float(p.reflected_stiffness) / float(loaded.m_out)
    offset = float(p.plate_force(0.0, 0.0))
    Acl, Bw = ctrl.linear().close(jnp.asarray(A), lm.B[:, :1], lm.B[:, 1:])
    W = np.zeros((ts.shape[0], Bw.shape[1]))
    W[:, 0] = 0.02
    W[:, 1] = offset
    S = seajax.lsim(Acl, Bw, jnp.asarray(W), ts[1] - ts[0], x0=jnp.zeros(Acl.shape[0]), hold="foh")
    np.testing.assert_allclose(got.x, S[:, :4], rtol=0, atol=1e-9 * 0.02)


def test_sample_patients_batch_and_seed():
    a = sample_patients(jr.PRNGKey(3), 64)
    b = sample_patients(jr.PRNGKey(3), 64)
    assert a.inertia.shape == (64,)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)
    m = np.asarray(a.forearm_mass)
    assert np.all((m >= 0.022 * 45) & (m <= 0.022 * 120))
    th = np.asarray(a.catch_velocity)
    assert np.all((th >= 5 * DEG) & (th <= 60 * DEG))
    # a batch vmaps: the plate force of every patient at once
    f = jax.vmap(lambda q: q.plate_force(0.01, 0.05))(a)
    assert f.shape == (64,) and np.all(np.isfinite(f))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n=0), "`n`"),
        (dict(n=4, body_mass=(50.0, 40.0)), "`body_mass`"),
        (dict(n=4, mas=(5.0,)), "`mas`"),
        (dict(n=4, spread=-1.0), "`spread`"),
    ],
)
def test_sample_patients_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sample_patients(jr.PRNGKey(0), **kwargs)


@pytest.mark.parametrize("field", ["inertia", "stiffness", "damping", "catch_gain"])
def test_patient_rejects_negative_fields(field):
    with pytest.raises(ValueError, match=f"Patient.{field}"):
        Patient(**{field: -1.0})


def test_exact_path_refuses_a_patient():
    params = seajax.SEAParams()
    ctrl = seajax.sea_lqr(params, jnp.eye(5), jnp.array([[1e-6]]))
    with pytest.raises(ValueError, match="patient"):
        seajax.simulate_closed_loop(params, ctrl, seajax.Scenario(), jnp.linspace(0, 0.1, 11),
                                    method="exact", patient=Patient.paper())
