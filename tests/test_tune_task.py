"""The PSO-LQR benchmark task: reference values, the q/r invariance, fast vs general path."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from _oracles import pso_task_reference

import seajax

TABLE = {(1, 1): 8.7645e-05, (1, 100): 8.4838e-04, (100, 1): 9.1931e-05, (3, 10): 8.5469e-05}


@pytest.fixture(scope="module")
def task():
    return seajax.pso_lqr_task()


@pytest.fixture(scope="module")
def fast(task):
    return eqx.filter_jit(lambda t, P: t.fitness_batch(P))


@pytest.fixture(scope="module")
def general():
    """The general path (seajax.lqr + exact_cost), vmapped; always called on 6 particles."""
    return eqx.filter_jit(lambda t, P: jax.vmap(t.fitness)(P))


@pytest.fixture(scope="module")
def gains():
    return eqx.filter_jit(lambda t, P: jax.vmap(lambda p: t.gain(p).K)(P))


SIX = jnp.array(list(TABLE) + [[30.0, 100.0], [1.5, 5.0]], dtype=float)


@pytest.mark.slow
def test_reference_values_fast_and_general_paths(task, fast, general, gains):
    got_fast = np.asarray(fast(task, SIX))
    got_gen = np.asarray(general(task, SIX))
    Ks = np.asarray(gains(task, SIX))
    for i, (q, rw) in enumerate(TABLE):
        ref, (_, _, _, K) = pso_task_reference(q, rw)
        np.testing.assert_allclose(got_fast[i], ref, rtol=1e-6)
        np.testing.assert_allclose(got_gen[i], ref, rtol=1e-6)
        np.testing.assert_allclose(got_fast[i], TABLE[(q, rw)], rtol=6e-5)  # 5 digits printed
        np.testing.assert_allclose(Ks[i], K, rtol=1e-8)


def test_gain_depends_only_on_the_ratio_q_over_r(task, fast, gains):
    """paper_notes.md item 14: Q = qI, R = rI -> K(q, r) = K(cq, cr)."""
    P = jnp.array([[3.0, 10.0], [0.3, 1.0], [21.0, 70.0], [50.0, 2.0], [5.0, 0.2], [350.0, 14.0]])
    K = np.asarray(gains(task, P))
    np.testing.assert_allclose(K[1:3], np.broadcast_to(K[0], K[1:3].shape), rtol=1e-8)
    np.testing.assert_allclose(K[4:6], np.broadcast_to(K[3], K[4:6].shape), rtol=1e-8)
    f = np.asarray(fast(task, P))
    np.testing.assert_allclose(f[:3], f[0], rtol=1e-9)
    np.testing.assert_allclose(f[3:], f[3], rtol=1e-9)


@pytest.mark.slow
def test_fast_path_agrees_with_general_path_in_both_parametrisations(task, fast, general):
    P = jr.uniform(jr.PRNGKey(0), (6, 2), minval=1.0, maxval=100.0)
    np.testing.assert_allclose(np.asarray(fast(task, P)), np.asarray(general(task, P)), rtol=1e-8)
    tl = task.with_parametrisation("log_diag")
    L = jr.uniform(jr.PRNGKey(1), (6, 6), minval=-2.0, maxval=6.0)
    np.testing.assert_allclose(np.asarray(fast(tl, L)), np.asarray(general(tl, L)), rtol=1e-7)


@pytest.mark.slow
def test_large_log_diag_swarm_has_no_spurious_failures(task, general):
    """The sweep fails some badly scaled designs; `linsolve="auto"` re-solves them."""
    tl = task.with_parametrisation("log_diag")
    L = jr.uniform(jr.PRNGKey(4), (96, 6), minval=-2.0, maxval=6.0)
    sweep = np.asarray(dataclasses.replace(tl, linsolve="sweep").fitness_batch(L))
    auto = np.asarray(tl.fitness_batch(L))
    lost = np.flatnonzero(~np.isfinite(sweep))
    assert lost.size > 0  # the unpivoted sweep alone fails some of these designs
    assert np.isfinite(auto).sum() > np.isfinite(sweep).sum()
    idx = np.resize(lost, 6)
    ref = np.asarray(general(tl, L[jnp.asarray(idx)]))  # seajax.lqr: pivoted, Newton-polished
    fin = np.isfinite(ref)
    assert fin.sum() >= 3
    assert np.all(np.isfinite(auto[idx][fin]))
    np.testing.assert_allclose(auto[idx][fin], ref[fin], rtol=1e-6)


@pytest.mark.slow
def test_small_log_diag_swarm_scores_like_the_general_path(task, fast, general):
    """A swarm below 64 particles, with designs the unpivoted sweep fails: `fitness_batch`
    and `fitness` give `+inf` for the same designs and agree on the others (once, the
    small swarm skipped the repair and scored a design `+inf` that `fitness` solved)."""
    tl = task.with_parametrisation("log_diag")
    L = jr.uniform(jr.PRNGKey(1002), (20, 6), minval=-2.0, maxval=6.0)
    sweep = np.asarray(fast(dataclasses.replace(tl, linsolve="sweep"), L))
    assert (~np.isfinite(sweep)).sum() >= 2  # the sweep alone fails some of them
    got = np.asarray(fast(tl, L))
    idx = np.resize(np.arange(20), (4, 6))  # `general` is compiled for 6 particles
    ref = np.concatenate([np.asarray(general(tl, L[jnp.asarray(i)])) for i in idx])[:20]
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
    assert np.isfinite(ref).all()
    np.testing.assert_allclose(got, ref, rtol=1e-5)


@pytest.mark.slow
def test_diffrax_closed_loop_agrees_with_exact_cost(task):
    K = task.gain(jnp.array([3.0, 10.0])).K
    exact = float(task.cost(K))
    np.testing.assert_allclose(float(task.cost_closed_loop(K, method="exact")), exact, rtol=1e-10)
    np.testing.assert_allclose(float(task.cost_closed_loop(K, method="diffrax")), exact, rtol=1e-6)


def test_failed_design_scores_inf(task, fast, general):
    broken = dataclasses.replace(task, B_u=jnp.zeros_like(task.B_u))  # not stabilisable
    assert np.all(np.asarray(general(broken, SIX)) == np.inf)
    assert np.all(np.asarray(fast(broken, SIX)) == np.inf)


@pytest.mark.slow
def test_paper_pso_reaches_the_ridge_and_beats_default(task, fast):
    lo, hi = task.bounds
    r = seajax.pso(
        lambda P: task.fitness_batch(P),
        lo,
        hi,
        key=jr.PRNGKey(0),
        n_particles=10,
        n_iters=150,
        vectorized=True,
    )
    assert float(r.best_fitness) <= 8.5469e-05
    ratio = float(r.best_position[0] / r.best_position[1])
    assert 0.25 < ratio < 0.36  # the optimum ridge q / r_w ~ 0.30 (task file)
    default = float(task.fitness(jnp.array([1.0, 1.0])))  # Q = I, R = 1e-6: the default LQR
    assert float(r.best_fitness) <= default
    # the improved parametrisation: its box contains the paper's, so it can only do better
    tl = task.with_parametrisation("log_diag")
    best_paper_as_log = jnp.concatenate(
        [jnp.full(5, jnp.log10(r.best_position[0])), jnp.log10(r.best_position[1:])]
    )
    np.testing.assert_allclose(
        float(tl.fitness(best_paper_as_log)), float(r.best_fitness), rtol=1e-9
    )
    lo6, hi6 = tl.bounds
    r6 = seajax.pso(
        lambda P: tl.fitness_batch(P),
        lo6,
        hi6,
        key=jr.PRNGKey(0),
        n_particles=10,
        n_iters=150,
        vectorized=True,
    )
    assert float(r6.best_fitness) < float(r.best_fitness)


def test_bryson_weights(task):
    b = np.asarray(seajax.bryson_log_weights(task))
    # Q_ii = 1 / x_max^2 with x_max = [r, r/0.1, r, r/0.1, 0.1 r], R = 1/(m g)^2 / r_scale
    r, mg = 0.02, 2.1 * 9.81
    expect = -2 * np.log10([r, r / 0.1, r, r / 0.1, 0.1 * r])
    np.testing.assert_allclose(b[:5], expect, rtol=1e-12)
    np.testing.assert_allclose(b[5], -2 * np.log10(mg) + 6, rtol=1e-12)


def test_errors(task):
    with pytest.raises(ValueError, match="`parametrisation` must be one of"):
        seajax.pso_lqr_task(parametrisation="full")
    with pytest.raises(ValueError, match="`parametrisation` must be one of"):
        task.with_parametrisation("full")
    with pytest.raises(ValueError, match="`horizon` must be a positive multiple of `dt`"):
        seajax.pso_lqr_task(horizon=1.0005)
    with pytest.raises(ValueError, match="`linsolve` must be one of .* got 'qr'"):
        seajax.pso_lqr_task(linsolve="qr")
    assert seajax.pso_lqr_task(linsolve="sweep").linsolve == "sweep"
    with pytest.raises(ValueError, match=r"`p` must have shape \(2,\)"):
        task.weights(jnp.ones(3))
    with pytest.raises(ValueError, match=r"`P` must have shape \(n_particles, 2\)"):
        task.fitness_batch(jnp.ones((3, 6)))
    with pytest.raises(ValueError, match=r"`x_max` must have shape \(5,\)"):
        seajax.bryson_log_weights(task, x_max=jnp.ones(4))


@pytest.mark.slow
@pytest.mark.xla_default  # two programs (chunked and whole), bit for bit
@pytest.mark.parametrize("parametrisation", ["paper", "log_diag"])
def test_a_large_swarm_is_scored_in_chunks_with_the_same_values(task, parametrisation):
    """More designs than `designs_per_chunk` are scored in the fewest equal chunks of at
    most that many (`lqr_batched`'s rule; 200 five-state designs: three of 67, the last
    padded), each design bit for bit as in one whole batch (at XLA's default
    optimisation; the suite's reduced one differs in the last bits, up to 1e-6 relative
    for badly scaled log-diagonal weights)."""
    from seajax._control.riccati.batched import designs_per_chunk

    t = task.with_parametrisation(parametrisation)
    lo, hi = t.bounds
    P = jr.uniform(jr.PRNGKey(7), (200, t.n_dims), minval=lo, maxval=hi)
    assert designs_per_chunk(t.A.shape[0]) == 81
    jx = jax.make_jaxpr(t.fitness_batch)(P)
    maps = [e for e in jx.jaxpr.eqns if e.primitive.name == "scan"]
    assert [e.params["length"] for e in maps] == [3], maps  # 3 chunks of 67
    chunked = np.asarray(eqx.filter_jit(lambda t, P: t.fitness_batch(P))(t, P))
    whole = np.asarray(eqx.filter_jit(lambda t, P: t._fitness_of(P))(t, P))  # one batch of 200
    assert np.array_equal(np.isfinite(chunked), np.isfinite(whole))
    assert np.isfinite(chunked).mean() > 0.9
    np.testing.assert_array_equal(chunked, whole)
    small = jax.make_jaxpr(t.fitness_batch)(P[:81])  # up to 81 designs: one batch
    assert not [e for e in small.jaxpr.eqns if e.primitive.name == "scan"]
