"""`seajax._linalg`: the dense kernels against SciPy/NumPy, and the plain-`jnp` switch."""

import os
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.linalg as sl

import seajax
from seajax._linalg import config
from seajax._linalg.batched import bmm, inverse, sweep_inverse
from seajax._linalg.expm import balance, expm, expm_batched, hold_blocks, hold_blocks_batched
from seajax._linalg.lyapunov import is_stable, stein_quadratic, stein_quadratic_batched
from seajax._linalg.solve import (
    check_linsolve,
    gauss_jordan,
    inv_logdet,
    is_positive_definite,
    lu_inverse,
    pick,
    solve,
)


def _quasi_definite(rng, n, P):
    M = rng.normal(size=(P, n, n))
    S = M @ np.swapaxes(M, 1, 2) + n * np.eye(n)
    S[:, n // 2 :, n // 2 :] *= -1  # [[P, B'], [B, -N]]
    S[:, : n // 2, n // 2 :] *= 0.3
    S[:, n // 2 :, : n // 2] *= 0.3
    return S


def _badly_scaled(rng, n=5):
    D = np.diag(10.0 ** rng.uniform(-6, 6, n))
    return np.linalg.inv(D) @ rng.normal(size=(n, n)) @ D


# ---- the plain-jnp switch ------------------------------------------------------------


@pytest.mark.slow
def test_switch_reads_the_environment_once():
    assert [config._env_flag(v) for v in ("1", "yes", "0", "", None, "off")] == [
        True, True, False, False, False, False,
    ]  # fmt: skip
    code = "from seajax._linalg import config; print(config.plain_jnp_enabled())"
    for value, want in (("1", "True"), ("0", "False")):
        env = dict(os.environ, SEAJAX_PLAIN_JNP=value)
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        assert out.stdout.strip().splitlines()[-1] == want
    with config.plain_jnp():
        assert config.plain_jnp_enabled()
        with config.plain_jnp(False):
            assert not config.plain_jnp_enabled()
        assert config.plain_jnp_enabled()
    assert config.plain_jnp_enabled() == config._env_flag(os.environ.get("SEAJAX_PLAIN_JNP"))


def _both_ways(fn, *args):
    """`fn(*args)` traced with the XLA-CPU tricks and in the plain-`jnp` form."""
    outs = []
    for plain in (False, True):
        with config.plain_jnp(plain):
            outs.append(jax.tree.map(np.asarray, jax.jit(fn)(*args)))
    return outs


@pytest.mark.slow
def test_tricks_and_plain_jnp_agree_kernel_by_kernel():
    rng = np.random.default_rng(0)
    P = config.FENCED_FROM  # fenced from here on
    X, Y = rng.normal(size=(6, 4, P)), rng.normal(size=(4, 3, P))
    fenced, plain = _both_ways(bmm, X, Y)
    np.testing.assert_allclose(fenced, plain, rtol=1e-14, atol=1e-14)
    for n in (5, 10):  # even and odd pivot blocks
        S = np.moveaxis(_quasi_definite(rng, n, P), 0, -1)
        (i1, l1), (i2, l2) = _both_ways(sweep_inverse, S)
        # the same arithmetic, written two ways: equal but for XLA's choice of where to
        # fuse a multiply-add (bit for bit with its MLIR emitters, 1 ulp apart in a few
        # entries with the older ones that seajax selects on jaxlib 0.10, `seajax/_xla.py`):
        # within a few units in the last place of the largest entry
        eps = np.finfo(np.float64).eps
        np.testing.assert_allclose(i1, i2, rtol=0, atol=4 * eps * np.abs(i2).max())
        np.testing.assert_allclose(l1, l2, rtol=0, atol=4 * eps * np.abs(l2).max())
    M = rng.normal(size=(20, 7, 7))
    (x1, d1), (x2, d2) = _both_ways(lu_inverse, M)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(d1, d2)


@pytest.mark.slow
def test_tricks_and_plain_jnp_agree_on_the_pso_fitness():
    """End to end (fenced products, sweep writes, LU permutation): the paper's box agrees to
    rounding (the products round differently in the last bit: 1e-11 after the sign
    iteration); log-diagonal weights over eight decades to their conditioning (~1e-7)."""
    task = seajax.pso_lqr_task()
    fitness = eqx.filter_jit(type(task).fitness_batch)
    n = 2 * config.FENCED_FROM
    for t, lo, hi, rtol in ((task, 1.0, 100.0, 1e-10),
                            (task.with_parametrisation("log_diag"), -2.0, 6.0, 1e-5)):
        P = jr.uniform(jr.PRNGKey(2), (n, t.n_dims), minval=lo, maxval=hi)
        fast, plain = _both_ways(lambda P: fitness(t, P), P)  # noqa: B023
        fin = np.isfinite(fast)
        assert fin.sum() > 0.9 * n and np.array_equal(fin, np.isfinite(plain))
        np.testing.assert_allclose(fast[fin], plain[fin], rtol=rtol)


# ---- solves ----------------------------------------------------------------------------


@pytest.mark.slow
def test_the_linsolve_kernels_agree():
    rng = np.random.default_rng(1)
    M = rng.normal(size=(8, 6, 6)) + 3 * np.eye(6)
    rhs = rng.normal(size=(8, 6, 2))
    ref = np.linalg.solve(M, rhs)
    for ls in ("auto", "lapack", "gauss_jordan"):
        np.testing.assert_allclose(solve(jnp.asarray(M), rhs, ls), ref, rtol=1e-11, atol=1e-12)
        inv, logdet = inv_logdet(jnp.asarray(M), ls)
        np.testing.assert_allclose(inv, np.linalg.inv(M), rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(logdet, np.linalg.slogdet(M)[1], rtol=1e-12)
    assert [pick("auto", n) for n in (1, config.GJ_MAX, config.GJ_MAX + 1)] == [
        "gauss_jordan", "gauss_jordan", "lapack",
    ]  # fmt: skip
    S = _quasi_definite(rng, 6, 5)
    for ls in ("sweep", "lapack", "gauss_jordan"):
        inv, logdet = inverse(jnp.asarray(np.moveaxis(S, 0, -1)), ls)
        inv = np.moveaxis(np.asarray(inv), -1, 0)
        np.testing.assert_allclose(inv, np.linalg.inv(S), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(logdet, np.linalg.slogdet(S)[1], rtol=1e-12)
    x, logdet = gauss_jordan(jnp.array([[2.0, 1.0], [1.0, 3.0]]), jnp.eye(2))
    np.testing.assert_allclose(x, np.linalg.inv([[2.0, 1.0], [1.0, 3.0]]), rtol=1e-15)
    with pytest.raises(ValueError, match="`linsolve` must be one of .* got 'qr'"):
        check_linsolve("qr")
    with pytest.raises(ValueError, match="`linsolve='sweep'` is not available in care"):
        seajax.care(np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(1), linsolve="sweep")


@pytest.mark.slow
def test_positive_definite_test_single_and_batched():
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, 2.0]), [[2, 1, 0], [1, 2, 1], [0, 1, 2.0]]])
    want = [True, False, True]
    assert [bool(is_positive_definite(jnp.asarray(r))) for r in R] == want
    assert np.asarray(is_positive_definite(jnp.asarray(np.moveaxis(R, 0, -1)))).tolist() == want


# ---- the exponential family ----------------------------------------------------------


def test_balance_is_an_exact_similarity_single_and_batched():
    rng = np.random.default_rng(2)
    Xs = np.stack([_badly_scaled(rng) for _ in range(4)])
    d = np.asarray(balance(jnp.asarray(Xs[0]), passes=4))
    assert np.all(np.log2(d) == np.round(np.log2(d)))  # powers of two: exact
    Xb = Xs[0] * d[None, :] / d[:, None]
    assert np.abs(Xb).sum(0).max() < 1e-3 * np.abs(Xs[0]).sum(0).max()
    db = np.asarray(balance(jnp.asarray(np.moveaxis(Xs, 0, -1))))  # (n, P), two passes
    np.testing.assert_array_equal(db[:, 0], np.asarray(balance(jnp.asarray(Xs[0]))))


@pytest.mark.slow
def test_expm_single_batched_and_hold_blocks_against_scipy():
    rng = np.random.default_rng(3)
    Xs = np.stack([_badly_scaled(rng) for _ in range(3)] + [rng.normal(size=(5, 5)) * 8])
    for X in Xs:
        ref = sl.expm(X)
        E = np.asarray(expm(jnp.asarray(X)))
        np.testing.assert_allclose(E, ref, rtol=1e-10, atol=1e-12 * abs(ref).max())
    Eb = np.moveaxis(np.asarray(expm_batched(jnp.asarray(np.moveaxis(Xs, 0, -1)))), -1, 0)
    for X, E in zip(Xs, Eb, strict=True):
        ref = sl.expm(X)
        np.testing.assert_allclose(E, ref, rtol=1e-10, atol=1e-12 * abs(ref).max())
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    M = np.zeros((8, 8))
    M[:4, :4], M[:4, 4:6], M[4:6, 6:] = A * 0.1, B * 0.1, np.eye(2)
    E = sl.expm(M)
    Ad, B0, B1 = hold_blocks(jnp.asarray(A), jnp.asarray(B), 0.1, "foh")
    np.testing.assert_allclose(Ad, E[:4, :4], rtol=1e-12)
    np.testing.assert_allclose(B1, E[:4, 6:], rtol=1e-12)
    np.testing.assert_allclose(B0, E[:4, 4:6] - E[:4, 6:], rtol=1e-12)
    Eb, F1, F2 = hold_blocks_batched(
        jnp.asarray(A * 0.1)[:, :, None], jnp.asarray(B * 0.1)[:, :, None], jnp.ones(1)
    )
    np.testing.assert_allclose(Eb[:, :, 0], Ad, rtol=1e-12)
    np.testing.assert_allclose(F1[:, :, 0] - F2[:, :, 0], B0, rtol=1e-12)


def test_expm_flags_too_many_squarings_instead_of_clipping():
    """A rotation by 3e12 rad needs 42 squarings: NaN, for that design only (not a finite
    wrong matrix, as clipping the squarings at the cap gave)."""
    w = 3e12
    R = np.array([[0.0, w], [-w, 0.0]])
    Xs = np.stack([R, 0.5 * np.array([[0.0, 1.0], [-1.0, 0.0]])], axis=-1)
    E = np.asarray(expm_batched(jnp.asarray(Xs)))
    assert np.all(np.isnan(E[:, :, 0]))
    np.testing.assert_allclose(E[:, :, 1], sl.expm(Xs[:, :, 1]), rtol=1e-14)
    assert np.all(np.isnan(np.asarray(expm(jnp.asarray(R * 1e3)))))


# ---- Lyapunov and Stein ----------------------------------------------------------------


def test_stein_quadratic_batched_matches_single_and_stability_test():
    rng = np.random.default_rng(4)
    F = rng.normal(size=(3, 4, 4)) / 2
    M = rng.normal(size=(3, 4, 4))
    M = M @ np.swapaxes(M, 1, 2)
    z0 = rng.normal(size=(3, 4))
    got = stein_quadratic_batched(*(jnp.asarray(np.moveaxis(x, 0, -1)) for x in (F, M, z0)), 37)
    ref = [float(stein_quadratic(F[p], M[p], z0[p], 37)) for p in range(3)]
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    A = rng.normal(size=(4, 4))
    shift = np.max(np.linalg.eigvals(A).real)
    for c, want in ((shift + 0.5, True), (shift - 0.5, False)):
        Ac = jnp.asarray(A - c * np.eye(4))
        assert bool(is_stable(Ac, discrete=False, linsolve="auto")) == want


def test_sincos_against_numpy_and_plain_jnp(monkeypatch):
    """The vectorisable sine/cosine: a few ulp of NumPy's over the stepper's range of
    electrical angles, exact quadrant picks at the multiples of pi/2, and the plain-jnp
    switch gives jnp.sin/jnp.cos."""
    from seajax._linalg import config
    from seajax._linalg.trig import sincos

    x = np.concatenate([np.linspace(-2e4, 2e4, 400_001), np.arange(-8, 9) * np.pi / 2,
                        [0.0, 1e-300, -1e-12, np.pi / 4]])
    s, c = jax.jit(sincos)(jnp.asarray(x))
    tol = 4e-16 * (1 + np.abs(x) / 1e4)  # the angle's own rounding grows with |x|
    assert np.all(np.abs(np.asarray(s) - np.sin(x)) <= tol)
    assert np.all(np.abs(np.asarray(c) - np.cos(x)) <= tol)
    # the switch, read at trace time; eagerly here, so no compiled cache is cleared
    monkeypatch.setattr(config, "_PLAIN_JNP", True)
    s2, c2 = sincos(jnp.asarray(x))
    np.testing.assert_array_equal(np.asarray(s2), np.asarray(jnp.sin(jnp.asarray(x))))
    np.testing.assert_array_equal(np.asarray(c2), np.asarray(jnp.cos(jnp.asarray(x))))
