"""The particle swarm: pyswarms parity, bounds, determinism, ask/tell, sweeps, checkpoints."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax
import pytest
from pyswarms.backend.handlers import BoundaryHandler
from pyswarms.single import GlobalBestPSO

import seajax
from seajax._tune.swarm import _apply_bounds
from tests._cpus import on_all_cpus


def sphere(x):
    return jnp.sum(x**2)


def rosenbrock(x):
    return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)


def rastrigin(x):
    return 10.0 * x.shape[0] + jnp.sum(x**2 - 10.0 * jnp.cos(2 * jnp.pi * x))


NUMPY = {  # the same functions for pyswarms, row-wise on (n_particles, n_dims)
    "sphere": lambda X: np.sum(X**2, axis=1),
    "rosenbrock": lambda X: np.sum(
        100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1.0 - X[:, :-1]) ** 2, axis=1
    ),
    "rastrigin": lambda X: 10.0 * X.shape[1] + np.sum(X**2 - 10.0 * np.cos(2 * np.pi * X), axis=1),
}


BOX = {sphere: 5.0, rosenbrock: 2.0, rastrigin: 5.12}


@pytest.mark.parametrize("f", [sphere, rosenbrock, rastrigin], ids=lambda f: f.__name__)
@pytest.mark.parametrize("dim", [2, 10])
@pytest.mark.slow
def test_at_least_as_good_as_pyswarms_at_equal_budget(f, dim):
    n_particles, n_iters, n_seeds = 20, 120, 21
    lo, hi = -BOX[f] * np.ones(dim), BOX[f] * np.ones(dim)
    ours = seajax.pso_sweep(
        f, lo, hi, key=jr.PRNGKey(dim), n_seeds=n_seeds, n_particles=n_particles, n_iters=n_iters
    )
    assert int(ours.n_evaluations[0]) == n_particles * n_iters
    theirs = []
    for seed in range(n_seeds):
        np.random.seed(seed)
        opt = GlobalBestPSO(n_particles, dim, {"c1": 1.5, "c2": 1.5, "w": 0.7}, bounds=(lo, hi))
        cost, _ = opt.optimize(NUMPY[f.__name__], n_iters, verbose=False)
        theirs.append(cost)
    # same algorithm, independent random streams: the median best (in decades, the scale
    # on which these errors spread) is no worse than pyswarms' beyond sampling noise
    # (values below 1e-9 are converged to the optimum up to rounding: floored there)
    med_ours = np.median(np.log10(np.asarray(ours.best_fitness) + 1e-9))
    med_theirs = np.median(np.log10(np.asarray(theirs) + 1e-9))
    assert med_ours <= med_theirs + 0.5, (med_ours, med_theirs)


def test_boundary_strategies_match_pyswarms_handlers():
    rng = np.random.default_rng(0)
    lo, hi = np.array([1.0, -2.0, 0.0]), np.array([100.0, 3.0, 0.5])
    X = rng.uniform(-300, 300, size=(50, 3))
    for ours, theirs in [("periodic", "periodic"), ("reflect", "reflective"), ("clip", "nearest")]:
        ref = BoundaryHandler(strategy=theirs)(X.copy(), (lo, hi))
        got = _apply_bounds(jnp.asarray(X), jnp.asarray(lo), jnp.asarray(hi), ours, None)
        np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bounds", ["periodic", "reflect", "clip", "random"])
@pytest.mark.slow
def test_positions_stay_in_bounds_every_iteration(bounds):
    lo, hi = jnp.array([1.0, 1.0]), jnp.array([100.0, 100.0])
    state = seajax.pso_init(lo, hi, key=jr.PRNGKey(1), n_particles=16)
    tell = jax.jit(lambda s, f: seajax.pso_tell(s, f, w=1.3, c1=2.5, c2=2.5, bounds=bounds))
    for _ in range(40):
        X = seajax.pso_ask(state)
        assert bool(jnp.all((X >= lo) & (X <= hi)))
        state = tell(state, jax.vmap(sphere)(X - 30.0))
    assert bool(jnp.all((state.position >= lo) & (state.position <= hi)))


@pytest.mark.slow
def test_determinism_and_ask_tell_equals_pso():
    lo, hi = -5 * jnp.ones(3), 5 * jnp.ones(3)
    a = seajax.pso(rastrigin, lo, hi, key=jr.PRNGKey(7), n_iters=60)
    b = seajax.pso(rastrigin, lo, hi, key=jr.PRNGKey(7), n_iters=60)
    c = seajax.pso(rastrigin, lo, hi, key=jr.PRNGKey(8), n_iters=60)
    assert bool(jnp.all(a.history == b.history)) and bool(
        jnp.all(a.best_position == b.best_position)
    )
    assert not bool(jnp.all(a.state.position == c.state.position))
    # the history is the running best: non-increasing, ending at best_fitness
    assert bool(jnp.all(jnp.diff(a.history) <= 0)) and float(a.history[-1]) == float(a.best_fitness)
    assert float(a.best_fitness) == float(rastrigin(a.best_position))
    state = seajax.pso_init(lo, hi, key=jr.PRNGKey(7), n_particles=10)
    tell = jax.jit(seajax.pso_tell)
    for _ in range(60):
        state = tell(state, jax.vmap(rastrigin)(seajax.pso_ask(state)))
    assert bool(jnp.all(state.position == a.state.position))
    assert float(state.best_fitness) == float(a.best_fitness)


@pytest.mark.slow
def test_non_finite_fitness_counts_as_inf():
    def f(x):  # NaN on half the box
        return jnp.where(x[0] > 0, jnp.nan, jnp.sum((x + 1.0) ** 2))

    r = seajax.pso(f, -3 * jnp.ones(2), 3 * jnp.ones(2), key=jr.PRNGKey(2), n_iters=80)
    assert bool(jnp.isfinite(r.best_fitness)) and float(r.best_position[0]) <= 0
    assert float(r.best_fitness) < 1e-3
    # n_failed counts the non-finite evaluations: the same swarm told step by step
    state, failed = seajax.pso_init(-3 * jnp.ones(2), 3 * jnp.ones(2), key=jr.PRNGKey(2)), 0
    for _ in range(80):
        fx = jax.vmap(f)(seajax.pso_ask(state))
        failed += int(np.sum(~np.isfinite(np.asarray(fx))))
        state = seajax.pso_tell(state, fx)
    assert 0 < failed < r.n_evaluations
    assert int(r.n_failed) == int(state.n_failed) == failed


@pytest.mark.slow
def test_early_stop_schedule_clamp_and_vectorized():
    lo, hi = -5 * jnp.ones(2), 5 * jnp.ones(2)
    r = seajax.pso(sphere, lo, hi, key=jr.PRNGKey(3), n_iters=500, tol=1e-6, patience=10)
    assert bool(r.stopped_early) and int(r.n_iterations) < 500
    assert int(r.n_evaluations) == 10 * int(r.n_iterations)
    assert bool(jnp.all(r.history[int(r.n_iterations) :] == r.best_fitness))
    sched = optax.linear_schedule(0.9, 0.4, 100)
    rs = seajax.pso(
        sphere, lo, hi, key=jr.PRNGKey(3), n_iters=100, w_schedule=sched, velocity_clamp=(-0.5, 0.5)
    )
    assert float(jnp.max(jnp.abs(rs.state.velocity))) <= 0.5
    assert float(rs.best_fitness) < 1e-4
    rv = seajax.pso(
        lambda X: jnp.sum(X**2, axis=1),
        lo,
        hi,
        key=jr.PRNGKey(3),
        n_iters=100,
        vectorized=True,
        batch_size=4,
    )
    rp = seajax.pso(sphere, lo, hi, key=jr.PRNGKey(3), n_iters=100)
    np.testing.assert_allclose(np.asarray(rv.history), np.asarray(rp.history), rtol=1e-12)


def test_checkpoint_resume_is_bit_for_bit(tmp_path):
    lo, hi = -5 * jnp.ones(3), 5 * jnp.ones(3)
    key = jr.PRNGKey(11)
    full = seajax.pso(rastrigin, lo, hi, key=key, n_iters=90)
    path = tmp_path / "run.npz"
    seen = []
    run = dict(key=key, n_iters=90, chunk=25, checkpoint=path, progress=lambda d, b: seen.append(d))
    part = seajax.pso_resumable(rastrigin, lo, hi, stop_after=50, **run)
    assert int(part.n_iterations) == 50 and seen == [25, 50] and path.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]  # atomic write: no temporary left
    done = seajax.pso_resumable(rastrigin, lo, hi, **run)
    assert seen == [25, 50, 75, 90]
    assert bool(jnp.all(done.history == full.history))
    assert bool(jnp.all(done.state.position == full.state.position))
    assert float(done.best_fitness) == float(full.best_fitness)
    with pytest.raises(ValueError, match="has 14 arrays; the template"):
        seajax.load_checkpoint(path, (full.state,))


@pytest.mark.slow
def test_sweep_matches_single_runs_and_large_batches():
    lo, hi = -5 * jnp.ones(2), 5 * jnp.ones(2)
    key = jr.PRNGKey(4)
    sw = seajax.pso_sweep(rastrigin, lo, hi, key=key, n_seeds=3, n_iters=40, seed_batch_size=2)
    for i, k in enumerate(jr.split(key, 3)):
        one = seajax.pso(rastrigin, lo, hi, key=k, n_iters=40)
        np.testing.assert_allclose(float(sw.best_fitness[i]), float(one.best_fitness), rtol=1e-12)
    X = jr.uniform(key, (10_001, 2), minval=-5, maxval=5)
    got = seajax.evaluate_points(rastrigin, X, batch_size=1024)
    np.testing.assert_allclose(np.asarray(got), np.asarray(jax.vmap(rastrigin)(X)), rtol=1e-12)


@pytest.mark.slow
def test_sharded_over_two_host_devices_in_subprocess():
    code = textwrap.dedent("""
        import seajax, jax
        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp, jax.random as jr, numpy as np
        assert len(jax.devices()) == 2, jax.devices()
        f = lambda x: jnp.sum(x**2 - 10 * jnp.cos(2 * jnp.pi * x))
        X = jr.uniform(jr.PRNGKey(0), (1001, 3), minval=-5, maxval=5)
        got = seajax.evaluate_points(f, X, batch_size=128)
        np.testing.assert_allclose(np.asarray(got), np.asarray(jax.vmap(f)(X)), rtol=1e-12)
        sf = seajax.batched_fitness(f, batch_size=8)
        r = seajax.pso(sf, -5 * jnp.ones(3), 5 * jnp.ones(3), key=jr.PRNGKey(1), n_iters=30,
                       n_particles=21, vectorized=True)
        p = seajax.pso(f, -5 * jnp.ones(3), 5 * jnp.ones(3), key=jr.PRNGKey(1), n_iters=30,
                       n_particles=21)
        np.testing.assert_allclose(np.asarray(r.history), np.asarray(p.history), rtol=1e-12)
        print("OK", len(jax.devices()))
    """)
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    out = subprocess.run(  # on every CPU: the two devices run side by side
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300,
        preexec_fn=on_all_cpus,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "OK 2" in out.stdout


def test_errors():
    lo, hi = jnp.zeros(2), jnp.ones(2)
    k = jr.PRNGKey(0)
    with pytest.raises(ValueError, match="`bounds` must be one of"):
        seajax.pso(sphere, lo, hi, key=k, bounds="wrap")
    with pytest.raises(ValueError, match="strictly below `upper`"):
        seajax.pso(sphere, hi, lo, key=k)
    with pytest.raises(ValueError, match="`upper` must have the shape of `lower`"):
        seajax.pso(sphere, lo, jnp.ones(3), key=k)
    with pytest.raises(ValueError, match="`lower` must be a 1-D array"):
        seajax.pso(sphere, jnp.zeros((2, 2)), jnp.ones((2, 2)), key=k)
    with pytest.raises(ValueError, match="`n_particles` must be a positive int"):
        seajax.pso(sphere, lo, hi, key=k, n_particles=0)
    with pytest.raises(ValueError, match="`n_iters` must be a positive int"):
        seajax.pso(sphere, lo, hi, key=k, n_iters=0)
    with pytest.raises(ValueError, match="`velocity_clamp` must be a pair"):
        seajax.pso(sphere, lo, hi, key=k, velocity_clamp=1.0)
    with pytest.raises(ValueError, match="v_min < v_max"):
        seajax.pso(sphere, lo, hi, key=k, velocity_clamp=(1.0, -1.0))
    with pytest.raises(ValueError, match="`patience` must be a positive int"):
        seajax.pso(sphere, lo, hi, key=k, patience=0)
    with pytest.raises(ValueError, match="`tol` must be a non-negative float"):
        seajax.pso(sphere, lo, hi, key=k, tol=-1.0)
    with pytest.raises(ValueError, match="one scalar per particle"):
        seajax.pso(lambda x: x, lo, hi, key=k, n_iters=2)
    with pytest.raises(ValueError, match="`init_position` must have shape"):
        seajax.pso_init(lo, hi, key=k, n_particles=3, init_position=jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match="`init_position` must lie within"):
        seajax.pso_init(lo, hi, key=k, n_particles=2, init_position=2 * jnp.ones((2, 2)))
    state = seajax.pso_init(lo, hi, key=k, n_particles=3)
    with pytest.raises(ValueError, match="`fitness` must have shape"):
        seajax.pso_tell(state, jnp.zeros(4))
    with pytest.raises(ValueError, match="`n_steps` must be a non-negative int"):
        seajax.pso_run(sphere, state, -1)
    with pytest.raises(ValueError, match="`n_seeds` must be a positive int"):
        seajax.pso_sweep(sphere, lo, hi, key=k, n_seeds=0)
    with pytest.raises(ValueError, match="`chunk` must be a positive int"):
        seajax.pso_resumable(sphere, lo, hi, key=k, chunk=0)
