"""Continuous-time identification from sampled states (`ident._continuous`), against oracles."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.linalg

from seajax._params import SEAParams
from seajax._plant.discretize import lsim
from seajax._plant.linear import linear_model
from seajax.ident._continuous import identify_state_space, logm_near_identity

DT = 5e-4  # s


def _record(params, key, n=2000):
    """Noise-free states of the linear SEA under random steps of F_m and F_load (N)."""
    lm = linear_model(params)
    u = 5.0 * jnp.repeat(jr.uniform(key, (n // 20 + 1, 2), minval=-1.0, maxval=1.0), 20, 0)[:n]
    return lm, lsim(lm.A, lm.B, u, DT, hold="zoh"), u


def test_logm_matches_scipy():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 5))
    M = scipy.linalg.expm(0.3 * A)  # eigenvalues of 0.3 A well inside the principal strip
    L = np.asarray(logm_near_identity(jnp.asarray(M)))
    np.testing.assert_allclose(L, scipy.linalg.logm(M).real, rtol=0, atol=1e-10)
    np.testing.assert_allclose(L, 0.3 * A, rtol=0, atol=1e-10)


@pytest.mark.slow
def test_recovers_the_sea_model_without_noise():
    lm, x, u = _record(SEAParams(), jr.key(0))
    A, B = identify_state_space(x, u, DT)
    scale = np.linalg.norm(np.concatenate([lm.A, lm.B], 1))
    err = np.linalg.norm(np.concatenate([A - lm.A, B - lm.B], 1)) / scale
    assert err < 1e-6  # relative Frobenius error of [A B]


@pytest.mark.slow
def test_vmaps_over_designs():
    p = SEAParams()
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), p)
    keys = jr.split(jr.key(1), 2)

    def one(params, key):
        _, x, u = _record(params, key, n=600)
        return identify_state_space(x, u, DT)

    A_b, B_b = jax.jit(jax.vmap(one))(batch, keys)
    for i in range(2):  # two records (keys), one design per batch entry
        A_i, B_i = one(p, keys[i])
        # the batched solves round differently: equal to 1e-8 of the norm (measured 3e-10)
        for batched, single in ((A_b[i], A_i), (B_b[i], B_i)):
            err = np.linalg.norm(np.asarray(batched - single)) / np.linalg.norm(single)
            assert err < 1e-8
