"""`design_pipeline`: plant -> data -> identification -> LQR -> PSO -> evaluation, one pure
function of `SEAParams`, against the same steps taken one by one."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from helpers import assert_close, assert_rel_close

import seajax

N_SAMPLES, N_ITERS = 600, 8


_one = jax.jit(lambda p, k, noise_std: seajax.design_pipeline(
    p, key=k, n_samples=N_SAMPLES, n_iters=N_ITERS, noise_std=noise_std))  # fmt: skip


def test_noise_free_identification_is_exact_and_the_costs_agree():
    params = seajax.SEAParams()
    res = _one(params, jr.PRNGKey(0), 0.0)
    lm = seajax.linear_model(params)
    # exact data: the least-squares model and its matrix logarithm recover the plant
    assert float(res.model_error) < 1e-8, float(res.model_error)
    # entry-wise to 1e-10 of the matrix's scale (its entries span 1e-1 to 1e6)
    scale = float(np.abs(np.asarray(lm.A)).max())
    assert_close(np.asarray(res.A_id), np.asarray(lm.A), rtol=1e-6, atol=1e-10 * scale)
    # the PSO's weights give the same gain on the identified and the true model, so the
    # three costs are one number (to the model error)
    assert_rel_close(float(res.cost_true), float(res.cost_identified), rtol=1e-5)
    assert_rel_close(float(res.cost_oracle), float(res.cost_true), rtol=1e-5)
    # and that number is the true task's cost of the PSO's best weights
    task = seajax.pso_lqr_task(params)
    assert_rel_close(float(task.fitness(res.best_position)), float(res.cost_oracle), rtol=1e-5)
    lo, hi = task.bounds
    assert np.all(np.asarray(res.best_position) >= np.asarray(lo))
    assert np.all(np.asarray(res.best_position) <= np.asarray(hi))


@pytest.mark.slow
def test_vmap_over_designs_equals_one_by_one_and_noise_shows_as_model_error():
    designs = jax.vmap(lambda k: seajax.SEAParams(k=k))(jnp.array([40e3, 90e3]))
    keys = jr.split(jr.PRNGKey(1), 2)
    run = jax.jit(jax.vmap(lambda p, k: seajax.design_pipeline(
        p, key=k, n_samples=N_SAMPLES, n_iters=N_ITERS, noise_std=1e-6)))  # fmt: skip
    batch = run(designs, keys)
    for i in range(2):
        one = _one(jax.tree_util.tree_map(lambda x: x[i], designs), keys[i], 1e-6)
        assert_close(np.asarray(batch.best_position[i]), np.asarray(one.best_position),
                     rtol=1e-9, atol=0)  # fmt: skip
        assert_rel_close(float(batch.cost_true[i]), float(one.cost_true), rtol=1e-9)
    # measurement noise: an identified model that is close but not exact
    err = np.asarray(batch.model_error)
    assert np.all(err > 1e-8) and np.all(err < 1e-1), err
    assert np.all(np.isfinite(np.asarray(batch.cost_true)))
