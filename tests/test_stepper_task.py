"""The task on the stepper drive: the fast lock-step fitness against the adaptive
reference, the engine against the lock step, Deb's rules, and the loud unsafe best."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import seajax
from seajax._plant.patient import Patient, sample_patients
from seajax._tune.constraints import INFEASIBLE_OFFSET, decode, feasibility_fitness, violation
from seajax._tune.safe import SafetyWarning, tune_on_drive
from seajax._tune.task import StepperTask, pso_lqr_task
from tests.helpers import assert_close

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def task():
    return pso_lqr_task(plant="stepper")


# One jitted function each, shared by the tests: a task's arrays are traced, so tasks of
# one structure and arguments of one shape reuse one compiled program. These programs
# check values at run time (a callback), which JAX's persistent cache never stores: a
# function jitted anew in each call (a `lambda` in a loop) was compiled anew each time.
_fitness_batch = eqx.filter_jit(lambda t, P: t.fitness_batch(P))
_evaluate = eqx.filter_jit(lambda t, p: t.evaluate(p))
_evaluate_batch = eqx.filter_jit(lambda t, P: t.evaluate_batch(P))
_adaptive = eqx.filter_jit(lambda t, k: t.simulate(k, method="diffrax", rtol=1e-10, atol=1e-13))


def _reference_cost(task, K):
    return float(task.cost_of(_adaptive(task, K)))


def test_the_task_on_the_drive(task):
    assert isinstance(task, StepperTask)
    assert task.n_dims == 2 and task.weight_only
    lo, hi = task.bounds
    np.testing.assert_array_equal(lo, [1.0, 1.0])
    np.testing.assert_array_equal(hi, [100.0, 100.0])
    # the gain is designed on the torque-mode linearisation (the reflected rotor)
    lm = seajax.linear_model(seajax.SEAParams(), include_rotor=True)
    np.testing.assert_allclose(task.design.A[:4, :4], lm.A, rtol=1e-15)


# a design inside the envelope on the drive (found by a safe tuning run, log-diagonal)
SAFE_LOG_DIAG = [0.12991606, 0.69978968, 0.85834138, 2.21606206, 5.78726766, 2.76402865]


@pytest.mark.parametrize("par, p", [
    ("paper", [10.0, 10.0]),
    pytest.param("paper", [2.0, 40.0], marks=pytest.mark.slow),
    pytest.param("log_diag", SAFE_LOG_DIAG, marks=pytest.mark.slow),
])
@pytest.mark.slow
def test_fast_fitness_against_the_adaptive_reference(par, p):
    """RK4 in lock step (0.1 ms) against Tsit5 at rtol 1e-10 on the same sampled loop."""
    task = pso_lqr_task(plant="stepper", parametrisation=par)
    J = float(_fitness_batch(task, jnp.array([p]))[0])
    K = task.design.gain(jnp.array(p)).K
    assert_close(J, _reference_cost(task, K), rtol=1e-4, atol=0)


@pytest.mark.slow
def test_the_safe_design_is_safe():
    task = pso_lqr_task(plant="stepper", parametrisation="log_diag")
    J, m, ok = _evaluate(task, jnp.array(SAFE_LOG_DIAG))
    assert bool(ok) and np.all(np.asarray(m) >= 0), np.asarray(m)


@pytest.mark.slow
def test_fast_fitness_accuracy_over_the_safe_region():
    """Designs around a safe one (log-weights +- 0.3 decade): every one inside the
    envelope has its lock-step cost within 1e-4 of the adaptive reference."""
    t = pso_lqr_task(plant="stepper", parametrisation="log_diag")
    P = jnp.array(SAFE_LOG_DIAG) + 0.3 * jr.normal(jr.PRNGKey(7), (12, 6))
    J, m, ok = _evaluate_batch(t, P)
    sol = t.design.gains_batch(P)
    checked = 0
    for i in np.nonzero(np.asarray(ok) & np.all(np.asarray(m) >= 0, axis=1))[0]:
        assert_close(float(J[i]), _reference_cost(t, sol.K[i]), rtol=1e-4, atol=0)
        checked += 1
    assert checked >= 3


@pytest.mark.slow
def test_lockstep_equals_the_engine(task):
    """`evaluate_batch` (lock step, particles last) and `evaluate` (the engine, one
    particle) are the same loop: cost and margins agree to rounding."""
    P = jnp.array([[10.0, 10.0], [3.0, 60.0], [30.0, 20.0]])
    J, m, ok = _evaluate_batch(task, P)
    for i in range(P.shape[0]):
        J1, m1, ok1 = _evaluate(task, P[i])
        assert bool(ok1) == bool(ok[i])
        # the designs differ by the sweep's unpolished gain (~1e-9 relative)
        assert_close(float(J[i]), float(J1), rtol=1e-7, atol=0)
        assert_close(np.asarray(m[i]), np.asarray(m1), rtol=0, atol=1e-6)


@pytest.mark.slow
def test_lockstep_with_a_patient_equals_the_engine():
    patient = Patient.from_body(80.0, 1.8, mas=2.0, catch_velocity=0.2)
    t = pso_lqr_task(plant="stepper", patient=patient)
    assert not t.weight_only
    P = jnp.array([[10.0, 10.0]])
    J, m, _ = _evaluate_batch(t, P)
    J1, m1, _ = _evaluate(t, P[0])
    assert_close(float(J[0]), float(J1), rtol=1e-7, atol=0)
    # the limb changes the dynamics: another cost than the paper's patient
    J0 = _fitness_batch(pso_lqr_task(plant="stepper"), P)
    assert abs(float(J0[0]) - float(J[0])) > 1e-3 * float(J[0])


@pytest.mark.slow
def test_fitness_batch_vmaps_over_patients():
    pats = sample_patients(jr.PRNGKey(0), 3)
    t = pso_lqr_task(plant="stepper")
    P = jnp.array([[10.0, 10.0], [20.0, 5.0]])
    f = eqx.filter_jit(
        lambda t, pats, P: jax.vmap(lambda q: t.with_patient(q).fitness_batch(P))(pats))
    out = f(t, pats, P)
    assert out.shape == (3, 2) and np.all(np.isfinite(out))
    one = _fitness_batch(
        t.with_patient(jax.tree_util.tree_map(lambda x: x[1], pats)), P)
    assert_close(np.asarray(out[1]), np.asarray(one), rtol=1e-12, atol=0)


@pytest.mark.slow
def test_the_fitness_is_differentiable(task):
    g = jax.grad(lambda p: task.fitness(p))(jnp.array([10.0, 10.0]))
    assert g.shape == (2,) and np.all(np.isfinite(g))
    # central differences
    h = 1e-3
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (task.fitness(jnp.array([10.0, 10.0]) + e)
              - task.fitness(jnp.array([10.0, 10.0]) - e)) / (2 * h)
        assert_close(float(g[i]), float(fd), rtol=2e-3, atol=1e-12)


# -- Deb's feasibility rules -------------------------------------------------------------

def test_feasibility_rules_order():
    cost = jnp.array([5.0, 1.0, 2.0, 0.5, jnp.inf])
    v = jnp.array([0.0, 0.0, 0.3, 0.1, 0.0])
    f = feasibility_fitness(cost, v)
    # feasible by cost, then infeasible by violation, a failed design last
    assert list(np.argsort(np.asarray(f))) == [1, 0, 3, 2, 4]
    ok, vv = decode(f)
    np.testing.assert_array_equal(ok, [True, True, False, False, False])
    assert_close(np.asarray(vv[:4]), np.asarray(v[:4]), rtol=1e-12, atol=1e-12)
    assert float(f[2]) >= INFEASIBLE_OFFSET
    assert float(violation(jnp.array([0.2, -0.1, -0.3, jnp.inf]))) == pytest.approx(0.4)
    assert float(violation(jnp.array([0.2, jnp.nan]))) == np.inf


def test_pso_with_feasibility_rules_finds_the_constrained_optimum():
    """min (x - 2)^2 + (y - 1)^2 subject to x + y <= 1: the optimum is (1, 0) on the
    boundary, cost 2 (a closed form: the projection of (2, 1) on the half plane)."""

    def fit(P):
        cost = (P[:, 0] - 2) ** 2 + (P[:, 1] - 1) ** 2
        return feasibility_fitness(cost, jnp.maximum(0.0, P[:, 0] + P[:, 1] - 1))

    res = seajax.pso(fit, jnp.array([-3.0, -3.0]), jnp.array([3.0, 3.0]), key=jr.PRNGKey(0),
                     n_particles=30, n_iters=300, vectorized=True)
    ok, _ = decode(res.best_fitness)
    assert bool(ok)
    assert_close(np.asarray(res.best_position), np.array([1.0, 0.0]), rtol=0, atol=2e-3)
    assert_close(float(res.best_fitness), 2.0, rtol=2e-3, atol=0)


@pytest.mark.slow
def test_an_unsafe_best_is_flagged_loudly():
    """An envelope no design can meet (1 N of interaction force for a 20 mm step under
    the forearm's 20 N): the best is returned flagged, with a SafetyWarning."""
    t = pso_lqr_task(plant="stepper", limits=seajax._design.safety.SafetyLimits(
        max_interaction_force=1.0))
    with pytest.warns(SafetyWarning, match="OUTSIDE the safety envelope"):
        res = tune_on_drive(t, key=jr.PRNGKey(0), n_particles=4, n_iters=2)
    assert res.safe is False
    assert "interaction_force" in res.violations
    with warnings.catch_warnings():
        warnings.simplefilter("error", SafetyWarning)
        t2 = pso_lqr_task(plant="stepper", parametrisation="log_diag")
        # the default envelope, a swarm that holds one safe design: a safe best, no warning
        init = jr.uniform(jr.PRNGKey(1), (6, 6), minval=-2.0, maxval=6.0)
        init = init.at[0].set(jnp.array(SAFE_LOG_DIAG))
        res2 = tune_on_drive(t2, key=jr.PRNGKey(0), n_particles=6, n_iters=3,
                             init_position=init)
    assert res2.safe and res2.violations == ()
    assert res2.cost <= float(t2.fitness(jnp.array(SAFE_LOG_DIAG))) + 1e-15
