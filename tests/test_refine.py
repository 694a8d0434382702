"""Gradient refinement: closed-form minima, finite-difference gradients, the LQR task."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import seajax

A = jnp.array([[3.0, 0.5], [0.5, 1.0]])
XSTAR = jnp.array([0.7, -1.2])


def quad(x):
    d = x - XSTAR
    return d @ A @ d + 2.0


@pytest.mark.parametrize("opt", [None, optax.lbfgs()], ids=["adam", "lbfgs"])
def test_refine_finds_closed_form_minimum(opt):
    r = seajax.refine(
        quad, jnp.zeros(2), optimizer=opt, max_steps=2000, tol=1e-14, gtol=1e-9, patience=20
    )
    np.testing.assert_allclose(np.asarray(r.x), np.asarray(XSTAR), atol=1e-4)
    assert float(r.cost) <= float(r.cost0) and float(r.cost) - 2.0 < 1e-8
    assert bool(r.converged) and not bool(r.failed)
    assert int(r.n_evaluations) >= int(r.n_steps) + 1
    h = np.asarray(r.history)[: int(r.n_steps)]
    assert np.all(np.isfinite(h)) and np.all(np.isnan(np.asarray(r.history)[int(r.n_steps) :]))


def test_refine_box_projection():
    r = seajax.refine(
        quad,
        jnp.zeros(2),
        max_steps=300,
        lower=jnp.array([-1.0, -1.0]),
        upper=jnp.array([0.5, 1.0]),
    )
    assert float(r.x[0]) <= 0.5 and float(r.x[1]) >= -1.0


@pytest.fixture(scope="module")
def task():
    return seajax.pso_lqr_task()


@pytest.mark.slow
def test_task_gradient_matches_finite_differences(task):
    tl = task.with_parametrisation("log_diag")
    x = seajax.bryson_log_weights(task)
    g = np.asarray(eqx.filter_jit(lambda x: jax.grad(tl.fitness)(x))(x))
    f = eqx.filter_jit(tl.fitness)
    for i in (0, 2, 5):
        e = np.zeros(6)
        e[i] = 1e-4
        fd = (float(f(x + e)) - float(f(x - e))) / 2e-4
        np.testing.assert_allclose(g[i], fd, rtol=2e-4, atol=1e-12)
    # K depends on q / r only: the paper-parametrisation gradient is orthogonal to (q, r)
    p = jnp.array([3.0, 10.0])
    gp = np.asarray(jax.grad(task.fitness)(p))
    assert abs(gp @ np.asarray(p)) <= 1e-6 * np.linalg.norm(gp) * np.linalg.norm(p)


@pytest.mark.slow
def test_refinement_lowers_cost_in_far_fewer_evaluations(task):
    """From Bryson's rule in the log-diagonal parametrisation: below the PSO's best (~8.5469e-5,
    10 x 1000 = 10,000 evaluations) in a few hundred evaluations."""
    tl = task.with_parametrisation("log_diag")
    p0 = seajax.bryson_log_weights(task)
    p, r = seajax.refine_lqr(tl, p0, optimizer=optax.adam(0.05), max_steps=150)
    assert float(r.cost) < float(r.cost0) and not bool(r.failed)
    assert float(r.cost) < 8.5469e-05 and int(r.n_evaluations) <= 151
    np.testing.assert_allclose(float(tl.fitness(p)), float(r.cost), rtol=1e-12)
    h = np.asarray(r.history)[: int(r.n_steps)]
    assert h[-1] < h[0]


@pytest.mark.slow
def test_refining_the_pso_best_never_raises_the_cost(task):
    p0 = jnp.array([3.0, 10.0])  # near the ridge; the refined point is never worse
    p, r = seajax.refine_lqr(task, p0, max_steps=40)
    assert float(r.cost) <= float(r.cost0)
    assert float(task.fitness(p)) <= float(task.fitness(p0))


def test_errors(task):
    with pytest.raises(ValueError, match="`x0` must be a 1-D array"):
        seajax.refine(quad, jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match="`max_steps` must be a positive int"):
        seajax.refine(quad, jnp.zeros(2), max_steps=0)
    with pytest.raises(ValueError, match="`patience` must be a positive int"):
        seajax.refine(quad, jnp.zeros(2), patience=0)
    with pytest.raises(ValueError, match="`lower` and `upper` must be given together"):
        seajax.refine(quad, jnp.zeros(2), lower=jnp.zeros(2))
    with pytest.raises(ValueError, match="`cost` must be 'exact' or 'diffrax'"):
        seajax.refine_lqr(task, jnp.ones(2), cost="scan")
    with pytest.raises(ValueError, match=r"`p0` must have shape \(2,\)"):
        seajax.refine_lqr(task, jnp.ones(3))


@pytest.mark.parametrize("opt", [None, optax.lbfgs()], ids=["adam", "lbfgs"])
@pytest.mark.slow
def test_refine_resumable_interrupted_and_resumed_equals_one_run(opt, tmp_path):
    """Chunks + checkpoint + resume give `refine`'s result bit for bit; progress is reported."""
    kw = dict(optimizer=opt, max_steps=120, tol=1e-14, gtol=1e-9, patience=20)
    whole = seajax.refine(quad, jnp.zeros(2), **kw)
    n = int(whole.n_steps)  # 120 for Adam; L-BFGS meets gtol in a few steps
    assert n >= 6
    stop, chunk = n // 2, max(1, n // 6)
    ck = tmp_path / "refine.npz"
    seen = []
    part = seajax.refine_resumable(
        quad, jnp.zeros(2), chunk=chunk, checkpoint=ck, stop_after=stop,
        progress=lambda done, best: seen.append((done, best)), **kw,
    )  # fmt: skip
    assert int(part.n_steps) == stop and ck.exists()
    assert [d for d, _ in seen] == [*range(chunk, stop, chunk), stop]
    resumed = seajax.refine_resumable(quad, jnp.zeros(2), chunk=chunk, checkpoint=ck, **kw)
    for name in ("x", "cost", "history", "n_steps", "n_evaluations", "cost0", "converged"):
        np.testing.assert_array_equal(
            np.asarray(getattr(resumed, name)), np.asarray(getattr(whole, name)), err_msg=name
        )
    with pytest.raises(ValueError, match="`chunk` must be a positive int"):
        seajax.refine_resumable(quad, jnp.zeros(2), chunk=0)


@pytest.mark.slow
@pytest.mark.xla_default  # chunked and whole runs, bit for bit
def test_refine_lqr_with_checkpoint_equals_plain(task, tmp_path):
    p0 = jnp.array([3.0, 10.0])
    kw = dict(max_steps=6, tol=0.0)
    p, r = seajax.refine_lqr(task, p0, **kw)
    ck = tmp_path / "lqr.npz"
    p_part, r_part = seajax.refine_lqr(task, p0, checkpoint=ck, chunk=2, **kw)
    np.testing.assert_array_equal(np.asarray(p_part), np.asarray(p))
    np.testing.assert_array_equal(np.asarray(r_part.history), np.asarray(r.history))


def test_refine_takes_the_checkpoint_options_itself(tmp_path):
    """`refine_resumable` is `refine`: chunked whenever a checkpoint, progress or
    `stop_after` is given, with the one loop's result bit for bit."""
    assert seajax.refine_resumable is seajax.refine
    kw = dict(max_steps=30, tol=1e-14, patience=20)
    whole = seajax.refine(quad, jnp.zeros(2), **kw)
    seen = []
    part = seajax.refine(quad, jnp.zeros(2), chunk=4, stop_after=10,
                         progress=lambda d, b: seen.append(d), **kw)  # fmt: skip
    assert int(part.n_steps) == 10 and seen == [4, 8, 10]
    ck = tmp_path / "r.npz"
    seajax.refine(quad, jnp.zeros(2), chunk=7, checkpoint=ck, stop_after=10, **kw)
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]  # atomic write: no temporary left
    done = seajax.refine(quad, jnp.zeros(2), chunk=7, checkpoint=ck, **kw)
    for name in ("x", "cost", "history", "n_steps", "n_evaluations", "converged", "failed"):
        np.testing.assert_array_equal(
            np.asarray(getattr(done, name)), np.asarray(getattr(whole, name)), err_msg=name
        )
    with pytest.raises(TypeError, match="`progress` must be True, False or a callable"):
        seajax.refine(quad, jnp.zeros(2), progress="yes")
