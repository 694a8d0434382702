"""`lqr_batched` vs python-control, SciPy and `seajax.lqr`; chunking, padding, flags, errors."""

import subprocess
import sys
import textwrap

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

import seajax
from seajax._linalg.solve import lu_inverse, pivots_to_permutation
from tests._cpus import on_all_cpus

P_SEA = seajax.SEAParams()
_LM = seajax.linear_model(P_SEA)
A4, B4 = np.asarray(_LM.A), np.asarray(_LM.B_control)
C_INT = np.array([[0.0, 0.0, 1.0, 0.0]])


def _rel(a, b):
    return np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b)


@pytest.fixture(scope="module")
def sea_batch():
    """37 LQI designs over the PSO box (an odd count: exercises the padding of chunks)."""
    rng = np.random.default_rng(3)
    q, r = rng.uniform(1, 100, 37), rng.uniform(1, 100, 37)
    Q = q[:, None, None] * np.eye(5)
    R = (r * 1e-6)[:, None, None] * np.ones((1, 1))
    res = seajax.lqr_batched(A4, B4, Q, R, integral_action=C_INT, batch_size=8)
    return Q, R, res


@pytest.mark.slow
def test_sea_designs_match_python_control(sea_batch):
    Q, R, res = sea_batch
    assert res.K.shape == (37, 1, 5) and res.S.shape == (37, 5, 5)
    assert bool(jnp.all(res.ok)) and float(jnp.max(res.residual)) < 1e-9
    for i in range(0, 37, 6):
        Kc, Sc, _ = control.lqr(A4, B4, Q[i], R[i], integral_action=C_INT)
        assert _rel(res.K[i], Kc) < 1e-9
        assert _rel(res.S[i], Sc) < 1e-9


@pytest.mark.slow
@pytest.mark.xla_default  # programs of other batch sizes, to 1e-13
def test_chunking_does_not_change_results(sea_batch):
    Q, R, _ = sea_batch  # its result may come from another optimisation level
    res = seajax.lqr_batched(A4, B4, Q, R, integral_action=C_INT, batch_size=8)
    whole = seajax.lqr_batched(A4, B4, Q, R, integral_action=C_INT, batch_size=None)
    np.testing.assert_allclose(np.asarray(whole.K), np.asarray(res.K), rtol=1e-13, atol=0)
    single = seajax.lqr_batched(A4, B4, Q[5], R[5], integral_action=C_INT)
    np.testing.assert_allclose(np.asarray(single.K[0]), np.asarray(res.K[5]), rtol=1e-13)
    # the default ("auto"): 200 designs in three chunks of 67, against one chunk of 200
    # (both of at least FENCED_FROM designs: the same products; the chunks of 8 above use
    # einsum's, which differ in the last bit and after the sign iteration by up to ~1e-11)
    Q2, R2 = np.concatenate([Q] * 5 + [Q[:15]]), np.concatenate([R] * 5 + [R[:15]])
    auto = seajax.lqr_batched(A4, B4, Q2, R2, integral_action=C_INT)
    one = seajax.lqr_batched(A4, B4, Q2, R2, integral_action=C_INT, batch_size=None)
    np.testing.assert_allclose(np.asarray(auto.K), np.asarray(one.K), rtol=1e-13, atol=0)
    np.testing.assert_allclose(np.asarray(auto.K[185:]), np.asarray(res.K[:15]), rtol=1e-10)


@pytest.mark.parametrize("n_x", [4, 5])
def test_auto_chunks_keep_the_sign_iteration_under_the_small_loop_size(n_x):
    """`designs_per_chunk` is the most designs whose sign-iteration loop state fits
    `SMALL_LOOP_BYTES`, counted on the traced loop itself; "auto" splits a device's
    designs into the fewest equal chunks of at most that many, none under 64 designs."""
    from seajax._control.batched import chunk_size
    from seajax._control.riccati.batched import _particle_last, _sign_iteration, designs_per_chunk
    from seajax._linalg.config import SMALL_LOOP_BYTES

    most = designs_per_chunk(n_x)
    assert most == {4: 125, 5: 81}[n_x]

    def carry(P):
        rng = np.random.default_rng(0)
        A, B = rng.normal(size=(P, n_x, n_x)), rng.normal(size=(P, n_x, 1))
        Q, R = np.broadcast_to(np.eye(n_x), (P, n_x, n_x)), np.ones((P, 1, 1))
        jx = jax.make_jaxpr(lambda *a: _sign_iteration(
            *_particle_last(*a), max_iter=40, rtol=1e-11, residual_tol=1e-8,
            inverse_by="sweep"))(A, B, Q, R)  # fmt: skip
        (first,) = [e for e in jx.jaxpr.eqns if e.primitive.name == "while"]
        return sum(v.aval.size * v.aval.dtype.itemsize
                   for v in first.params["body_jaxpr"].jaxpr.outvars)  # fmt: skip

    assert carry(most) <= SMALL_LOOP_BYTES < carry(most + 1)
    # the fewest equal chunks of at most `most`, none under FENCED_FROM (64) designs
    assert [chunk_size(p, "auto", n_x, jnp.float64) for p in (1, most, 100, 130, 10_000)] == [
        1, most, 100, 65,
        -(-10_000 // -(-10_000 // most))]  # fmt: skip
    assert chunk_size(100, None, n_x, jnp.float64) == 100
    assert chunk_size(100, 8, n_x, jnp.float64) == 8


@pytest.mark.slow
def test_random_batched_plants_match_scipy_and_general_lqr():
    rng = np.random.default_rng(11)
    n, m, P = 4, 2, 9
    A = rng.normal(size=(P, n, n)) / 2
    B = rng.normal(size=(P, n, m))
    Q = np.stack([np.diag(rng.uniform(0.1, 10, n)) for _ in range(P)])
    R = np.eye(m) * 0.3  # shared: broadcasts
    res = seajax.lqr_batched(A, B, Q, R, batch_size=4)
    assert bool(jnp.all(res.ok))
    for p in range(P):
        X = sl.solve_continuous_are(A[p], B[p], Q[p], R)
        assert _rel(res.S[p], X) < 1e-9
        Kg, _, _ = seajax.lqr(A[p], B[p], Q[p], R)
        assert _rel(res.K[p], np.asarray(Kg)) < 1e-9
    K, S, E = res  # python-control's unpacking; E the closed-loop eigenvalues
    assert E.shape == (P, n) and np.all(E.real < 0)
    np.testing.assert_allclose(
        np.sort_complex(E[0]), np.sort_complex(np.linalg.eigvals(A[0] - B[0] @ np.asarray(K[0])))
    )


@pytest.mark.slow
def test_failed_design_is_flagged_not_raised():
    A = np.stack([np.diag([1.0, -1.0]), np.diag([-2.0, -1.0])])
    B = np.stack([np.zeros((2, 1)), np.ones((2, 1))])  # first: unstable mode, no input
    res = seajax.lqr_batched(A, B, np.eye(2), np.eye(1))
    assert np.asarray(res.ok).tolist() == [False, True]


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="batch sizes of the arguments differ"):
        seajax.lqr_batched(np.zeros((3, 2, 2)), np.ones((4, 2, 1)), np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match=r"`Q` must have shape \(..., 5, 5\) \(augmented"):
        seajax.lqr_batched(A4, B4, np.eye(4), np.eye(1), integral_action=C_INT)
    with pytest.raises(ValueError, match="`B` must have shape"):
        seajax.lqr_batched(A4, np.ones((3, 1)), np.eye(4), np.eye(1))
    with pytest.raises(ValueError, match="`batch_size` must be a positive int"):
        seajax.lqr_batched(A4, B4, np.eye(4), np.eye(1), batch_size=0)
    with pytest.raises(ValueError, match="`A` must have 2 or 3 dimensions"):
        seajax.lqr_batched(np.zeros((1, 1, 4, 4)), B4, np.eye(4), np.eye(1))


def test_pivots_to_permutation_and_lu_inverse_match_lapack():
    rng = np.random.default_rng(0)
    M = jnp.asarray(rng.normal(size=(50, 7, 7)))
    _, piv, perm = jax.lax.linalg.lu(M)
    assert bool(jnp.all(pivots_to_permutation(piv, 7) == perm))
    X, logdet = lu_inverse(M)
    np.testing.assert_allclose(np.asarray(X), np.linalg.inv(np.asarray(M)), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(logdet), np.linalg.slogdet(np.asarray(M))[1], rtol=1e-12)


@pytest.mark.slow
def test_sharded_over_two_host_devices_equals_one_device():
    """In a fresh interpreter with two CPU devices: the sharded batch equals one device."""
    code = textwrap.dedent(
        """
        import os
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
        import seajax, jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        assert len(jax.devices()) == 2
        lm = seajax.linear_model(seajax.SEAParams())
        rng = np.random.default_rng(0)
        Q = rng.uniform(1, 100, 13)[:, None, None] * np.eye(5)
        R = rng.uniform(1, 100, 13)[:, None, None] * 1e-6 * np.ones((1, 1))
        C = np.array([[0.0, 0, 1, 0]])
        two = seajax.lqr_batched(lm.A, lm.B_control, Q, R, integral_action=C, batch_size=4)
        one = seajax.lqr_batched(lm.A, lm.B_control, Q, R, integral_action=C, batch_size=4,
                                 mesh=jax.sharding.Mesh(np.asarray(jax.devices()[:1]), ("d",)))
        K1, K2 = np.asarray(one.K), np.asarray(two.K)
        print(float(np.max(np.abs(K2 - K1) / np.abs(K1))))
        """
    )
    out = subprocess.run(  # on every CPU: the two devices run side by side
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=240, check=True,
        preexec_fn=on_all_cpus,
    )
    assert float(out.stdout.strip().splitlines()[-1]) < 1e-13


@pytest.mark.slow
def test_auto_linsolve_recovers_designs_the_unpivoted_sweep_fails():
    """Weights spanning eight decades: the sweep fails some designs, "auto" re-solves them."""
    rng = np.random.default_rng(1)
    w = 10 ** rng.uniform(-2, 6, (64, 6))
    Q = w[:, :5, None] * np.eye(5)
    R = (w[:, 5] * 1e-6)[:, None, None] * np.ones((1, 1))
    kw = dict(integral_action=C_INT, batch_size=None)
    sweep = seajax.lqr_batched(A4, B4, Q, R, linsolve="sweep", **kw)
    auto = seajax.lqr_batched(A4, B4, Q, R, linsolve="auto", **kw)
    failed = ~np.asarray(sweep.ok)
    assert failed.any() and bool(jnp.all(auto.ok))
    Aa, Ba = (np.asarray(x) for x in seajax.augment_integral(A4, B4, C_INT))
    for i in np.flatnonzero(failed)[:4]:
        X = sl.solve_continuous_are(Aa, Ba, Q[i], R[i])
        assert _rel(auto.S[i], X) < 1e-6  # ill-conditioned: SciPy agrees to its own accuracy
    with pytest.raises(ValueError, match="`linsolve` must be one of .* got 'qr'"):
        seajax.lqr_batched(A4, B4, Q, R, linsolve="qr", **kw)


@pytest.mark.slow
def test_refine_tol_polishes_designs_above_it():
    """Designs above `refine_tol` are re-solved with a Newton step; `None` keeps the sweep's."""
    rng = np.random.default_rng(4)
    q, r = rng.uniform(1, 3, 12), rng.uniform(60, 100, 12)  # the box's worst-conditioned corner
    Q = q[:, None, None] * np.eye(5)
    R = (r * 1e-6)[:, None, None] * np.ones((1, 1))
    kw = dict(integral_action=C_INT, batch_size=None)
    plain = seajax.lqr_batched(A4, B4, Q, R, refine_tol=None, **kw)
    polished = seajax.lqr_batched(A4, B4, Q, R, refine_tol=1e-14, **kw)
    assert bool(jnp.all(plain.ok)) and bool(jnp.all(polished.ok))
    res_plain, res_pol = np.asarray(plain.residual), np.asarray(polished.residual)
    assert res_plain.min() > 1e-14  # so every design was re-solved
    assert np.all(res_pol <= res_plain) and res_pol.max() < 1e-13
    Aa, Ba = (np.asarray(x) for x in seajax.augment_integral(A4, B4, C_INT))
    for i in range(0, 12, 4):
        X = sl.solve_continuous_are(Aa, Ba, Q[i], R[i])
        assert _rel(polished.S[i], X) < 1e-12
    default = seajax.lqr_batched(A4, B4, Q, R, **kw)  # refine_tol = 1e-10
    assert float(jnp.max(default.residual)) <= 1e-10
    with pytest.raises(ValueError, match="`refine_tol` must be positive or None"):
        seajax.lqr_batched(A4, B4, Q, R, refine_tol=0.0, **kw)
