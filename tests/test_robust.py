"""Robust tuning over patients on the drive: objectives, the nominal start, safety flags."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from seajax._tune.robust import aggregate, holdout_summary, tune_robust
from tests.helpers import assert_close

jax.config.update("jax_enable_x64", True)


def test_aggregates_by_hand():
    c = jnp.array([[1.0, 10.0], [4.0, 2.0], [3.0, 6.0], [2.0, 8.0]])  # 4 patients, 2 designs
    assert_close(np.asarray(aggregate(c, "mean")), np.array([2.5, 6.5]), rtol=1e-15, atol=0)
    assert_close(np.asarray(aggregate(c, "worst")), np.array([4.0, 10.0]), rtol=0, atol=0)
    # CVaR at 0.5: the mean of the worst two
    assert_close(np.asarray(aggregate(c, "cvar", 0.5)), np.array([3.5, 9.0]), rtol=1e-15, atol=0)
    # alpha = 1 is the mean, alpha <= 1/n the worst case
    assert_close(np.asarray(aggregate(c, "cvar", 1.0)), np.asarray(aggregate(c, "mean")),
                 rtol=1e-15, atol=0)
    assert_close(np.asarray(aggregate(c, "cvar", 0.1)), np.asarray(aggregate(c, "worst")),
                 rtol=0, atol=0)
    with pytest.raises(ValueError, match="`mode`"):
        aggregate(c, "median")
    with pytest.raises(ValueError, match="`alpha`"):
        aggregate(c, "cvar", 0.0)


@pytest.mark.slow
def test_robust_never_worse_than_nominal_on_its_objective():
    r = tune_robust(key=jr.PRNGKey(3), n_train=3, n_holdout=3, mode="worst", n_particles=6,
                    n_iters=4)
    # the robust swarm starts from the nominal optimum: never worse on its own objective
    # when the nominal is feasible for the training patients
    if bool(r.robust_feasible):
        assert float(r.train_robust) <= float(r.train_nominal) * (1 + 1e-12) or not np.all(
            np.isfinite(np.asarray(r.holdout_nominal)))
    assert np.all(np.isfinite(np.asarray(r.holdout_robust)))
    h = holdout_summary(r)
    assert h["n_holdout"] == 3 and 0 <= h["safe_robust"] <= 3


def test_tune_robust_bad_input():
    with pytest.raises(ValueError, match="`mode`"):
        tune_robust(key=jr.PRNGKey(0), mode="median")
    with pytest.raises(ValueError, match="`n_train`"):
        tune_robust(key=jr.PRNGKey(0), n_train=0)
