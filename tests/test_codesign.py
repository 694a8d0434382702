"""Co-design: gradients vs finite differences, constraint satisfaction of the optimum,
Pareto dominance against brute force, the paper's trials, the stepper check."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import seajax
from seajax._design.safety import CONSTRAINTS

# a short task keeps the compile and run small: 20 mm in 0.6 s, 0.8 s on a 4 ms grid
TASK = seajax.codesign_task(stroke=0.02, duration=0.6, horizon=0.8, dt=4e-3)
EVAL = jax.jit(seajax.evaluate_design)


@pytest.fixture(scope="module")
def front():
    # one compiled vmapped run: two stiffnesses x (the default cap, an infeasible 1 N cap)
    return seajax.pareto_sweep(
        TASK, jnp.array([30e3, 150e3]), jnp.array([160.0, 1.0]), n_steps=20, learning_rate=0.1
    )


@pytest.fixture(scope="module")
def optimum(front):
    z = front.z[2]
    return z, EVAL(TASK, z)


@pytest.mark.slow
def test_cost_gradient_matches_finite_difference():
    z = TASK.z0()
    g = jax.jit(jax.grad(lambda z: seajax.evaluate_design(TASK, z).cost))(z)
    for i in (0, 6):  # stiffness, the integral weight
        h = 1e-5
        e = jnp.zeros(8).at[i].set(h)
        fd = (EVAL(TASK, z + e).cost - EVAL(TASK, z - e).cost) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-7)


@pytest.mark.slow
def test_optimum_is_better_and_inside_the_envelope(optimum, front):
    z, ev = optimum
    base = EVAL(TASK, TASK.z0(stiffness=150e3))
    assert bool(front.ok[2]) and bool(ev.ok)
    assert float(front.ise[2]) == pytest.approx(float(ev.ise), rel=1e-9)
    assert float(ev.ise) < 0.5 * float(base.ise)
    # independent check of the constraints on a fresh exact closed loop of the design
    p, Q, R = TASK.design(z)
    ctrl = seajax.sea_lqr(p, Q, R, include_rotor=True)
    res = seajax.closed_loop(p, ctrl, TASK.scenario, TASK.ts, include_rotor=True)
    x, u = np.asarray(res.x), np.asarray(res.u)
    lim = TASK.limits
    assert 4 * float(p.k) * np.abs(x[:, 0] - x[:, 2]).max() <= float(lim.max_interaction_force)
    assert np.abs(x[:, 0] - x[:, 2]).max() <= float(lim.max_deflection)
    assert np.abs(x[:, 1]).max() / float(p.screw_ratio) <= float(p.speed_limit)
    assert np.abs(u).max() <= float(seajax.stall_force(p))
    assert float(p.stroke_min) <= x[:, 0].min() and x[:, 0].max() <= float(p.stroke_max)
    assert float(p.k) == pytest.approx(150e3) and 2e-3 <= float(p.lead) <= 16e-3
    assert np.max(np.linalg.eigvals(np.asarray(ctrl.design.A_cl)).real) < 0


def test_pareto_nondominated_against_brute_force():
    front = seajax.ParetoFront(
        stiffness=jnp.array([10.0, 20.0, 20.0, 30.0, 40.0]),
        cap=jnp.zeros(5),
        lead=jnp.zeros(5),
        z=jnp.zeros((5, 8)),
        ise=jnp.array([3.0, 2.0, 2.5, 1.0, 1.0]),
        peak_force=jnp.array([5.0, 5.0, 4.0, 6.0, 7.0]),
        ok=jnp.array([True, True, True, True, False]),
        margins=jnp.zeros((5, 8)),
    )
    nd = front.nondominated
    F = np.stack(
        [np.asarray(front.stiffness), np.asarray(front.ise), np.asarray(front.peak_force)], 1
    )
    ok = np.asarray(front.ok)
    brute = [
        bool(ok[i])
        and not any(ok[j] and np.all(F[j] <= F[i]) and np.any(F[j] < F[i]) for j in range(5))
        for i in range(5)
    ]
    assert list(nd) == brute == [True, True, True, True, False]


def test_pareto_sweep_flags_infeasible_caps(front):
    np.testing.assert_allclose(np.asarray(front.stiffness), [30e3, 30e3, 150e3, 150e3], rtol=1e-12)
    ok = np.asarray(front.ok)
    # a 1 N cap is below the forearm's weight: infeasible, flagged, never on the front
    assert ok[0] and ok[2] and not ok[1] and not ok[3]
    assert list(front.nondominated[[1, 3]]) == [False, False]
    assert np.all(np.asarray(front.margins)[[1, 3], CONSTRAINTS.index("interaction_force")] < 0)


@pytest.mark.slow
def test_paper_trials_speed_flags():
    tr = seajax.paper_trials(TASK)
    speed = np.asarray(tr.margins)[:, CONSTRAINTS.index("speed")]
    # independent: peak motor speed of the baseline LQI at each trial's stiffness
    for i in (0, 1):  # 50 N/mm at 150 and 350 rpm
        p = TASK.params.replace(k=float(tr.stiffness[i]))
        z = TASK.z0(stiffness=float(tr.stiffness[i]))
        _, Q, R = TASK.design(z)
        res = seajax.closed_loop(
            p,
            seajax.sea_lqr(p, Q, R, include_rotor=True),
            TASK.scenario,
            TASK.ts,
            include_rotor=True,
        )
        w = np.abs(np.asarray(res.x[:, 1])).max() / float(p.screw_ratio)
        assert speed[i] == pytest.approx(
            1 - w / (float(tr.speed_rpm[i]) * 2 * np.pi / 60), abs=1e-9
        )


@pytest.mark.slow
def test_pso_codesign_returns_a_flagged_design():
    res = seajax.pso_codesign(TASK, key=jax.random.key(0), n_particles=4, n_iters=3)
    ev = EVAL(TASK, res.z)
    assert float(res.evaluation.cost) == pytest.approx(float(ev.cost), rel=1e-12)
    assert bool(res.ok) == bool(ev.ok)
    assert np.all(np.diff(np.asarray(res.history)) <= 0)  # best-so-far never worsens


@pytest.mark.slow
def test_check_on_stepper_agrees_with_linear_prediction(optimum):
    z, lin = optimum
    stp = seajax.check_on_stepper(TASK, z, rtol=1e-6, atol=1e-9)
    # detent torque and current dynamics are not in the design model: same order of ISE
    assert 0.2 < float(stp.ise) / float(lin.ise) < 5.0
    assert float(stp.peak_force) == pytest.approx(float(lin.peak_force), rel=0.1)


def test_forearm_load_follows_the_task_params():
    heavy = TASK.params.replace(forearm_mass=3.2)
    moved = eqx.tree_at(lambda t: t.params, TASK, heavy)
    made = seajax.codesign_task(stroke=0.02, duration=0.6, horizon=0.8, dt=4e-3, forearm_mass=3.2)
    a, b, c = EVAL(TASK, TASK.z0()), EVAL(moved, TASK.z0()), EVAL(made, TASK.z0())
    assert float(b.peak_force) > float(a.peak_force)  # the heavier arm loads the springs more
    assert float(b.cost) == float(c.cost)


def test_errors():
    with pytest.raises(ValueError, match="`horizon` must be a multiple"):
        seajax.codesign_task(horizon=0.5, duration=1.0)
    with pytest.raises(ValueError, match="`k_range` must be"):
        seajax.codesign_task(k_range=(5.0, 1.0))
    with pytest.raises(ValueError, match="`n_steps` must be a positive int"):
        seajax.optimise_codesign(TASK, TASK.z0(), n_steps=0)
    with pytest.raises(ValueError, match="`model` must be"):
        seajax.paper_trials(TASK, model="rigid")


def test_pareto_figure_is_a_matplotlib_figure():
    from matplotlib.figure import Figure

    n = 3
    front = seajax.ParetoFront(
        stiffness=jnp.array([10e3, 50e3, 200e3]), cap=jnp.zeros(n), lead=jnp.zeros(n),
        z=jnp.zeros((n, 8)), ise=jnp.array([3e-7, 2e-7, 1e-7]),
        peak_force=jnp.array([30.0, 31.0, 35.0]), ok=jnp.array([True, False, True]),
        margins=jnp.zeros((n, 8)),
    )  # fmt: skip
    fig = seajax.pareto_figure(front, chosen=(50e3, 2e-7, 31.0))
    assert isinstance(fig, Figure) and len(fig.axes) == 3  # two panels and a colour bar
    xs = fig.axes[0].collections[1].get_offsets()[:, 0]  # the safe designs, in N/mm
    np.testing.assert_allclose(np.asarray(xs), [10.0, 200.0])
