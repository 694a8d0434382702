"""Robust tuning over patients: the robust result is never worse on its own objective."""

import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from seajax._tune.robust import patient_tasks, population_cost, sample_patients, tune_robust

pytestmark = pytest.mark.slow  # the full suite runs these; the fast tier skips them


def test_patients_and_population_cost():
    pts = sample_patients(jr.PRNGKey(0), 5, body_mass=(40.0, 120.0))
    bm = np.asarray(pts.body_mass)
    assert len(pts) == 5 and np.all((bm >= 40) & (bm <= 120))
    np.testing.assert_allclose(pts.forearm_mass, 0.022 * bm, rtol=1e-14)
    tasks = patient_tasks(pts)
    p = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    costs = np.array([float(population_cost(p, tasks, mode=m)) for m in ("mean", "worst")])
    assert costs[1] >= costs[0] > 0
    with pytest.raises(ValueError, match="`mode` must be 'mean' or 'worst'"):
        population_cost(p, tasks, mode="median")
    with pytest.raises(ValueError, match="`n` must be >= 1"):
        sample_patients(jr.PRNGKey(0), 0)


def test_robust_never_worse_than_nominal_on_its_objective():
    r = tune_robust(key=jr.PRNGKey(3), n_train=3, n_holdout=3, mode="worst", n_particles=6,
                    n_iters=8)
    assert float(r.train_robust) <= float(r.train_nominal) * (1 + 1e-12)
    assert np.all(np.isfinite(np.asarray(r.holdout_robust)))
