"""lqr/dlqr against python-control, reference feed-forward, and the structure checks (Eq. 26)."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import seajax
from seajax import ctrb, dlqr, is_detectable, is_stabilizable, lqr, matrix_rank, obsv

REL = 1e-9


def _rel(a, b):
    return np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b)


def _eig_sorted(e):
    e = np.asarray(e)
    return e[np.lexsort((np.round(e.imag, 8), np.round(e.real, 8)))]


def _sys(seed, n, m):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) / np.sqrt(n)
    B = rng.normal(size=(n, m))
    return A, B


@pytest.mark.parametrize("seed,n,m", [(0, 1, 1), (1, 3, 2), (2, 5, 1), (3, 8, 3)])
@pytest.mark.slow
def test_lqr_matches_python_control(seed, n, m):
    A, B = _sys(seed, n, m)
    Q, R = np.eye(n), 0.5 * np.eye(m)
    N = 0.05 * np.random.default_rng(seed).normal(size=(n, m))
    K, S, E = lqr(A, B, Q, R, N)
    Kc, Sc, Ec = control.lqr(A, B, Q, R, N)
    assert _rel(K, Kc) < REL and _rel(S, Sc) < REL
    np.testing.assert_allclose(_eig_sorted(E), _eig_sorted(Ec), rtol=1e-8, atol=1e-10)


def test_lqr_integral_action_matches_python_control():
    lm = seajax.linear_model(seajax.SEAParams())
    A, B = np.asarray(lm.A), np.asarray(lm.B_control)
    C = np.array([[0.0, 0, 1, 0]])
    Q, R = 3 * np.eye(5), np.array([[1e-5]])
    res = lqr(A, B, Q, R, integral_action=C)
    Kc, Sc, _ = control.lqr(A, B, Q, R, integral_action=C)
    assert res.K.shape == (1, 5)
    assert _rel(res.K, Kc) < REL and _rel(res.S, Sc) < REL
    assert bool(res.ok) and bool(res.stable)
    assert np.all(np.real(res.E) < 0)


@pytest.mark.slow
def test_dlqr_matches_python_control():
    A, B = _sys(4, 4, 2)
    A = 1.1 * A / np.max(np.abs(np.linalg.eigvals(A)))
    Q, R = np.eye(4), np.eye(2)
    K, S, E = dlqr(A, B, Q, R)
    Kc, Sc, Ec = control.dlqr(A, B, Q, R)
    assert _rel(K, Kc) < REL and _rel(S, Sc) < REL
    assert np.all(np.abs(E) < 1)
    C = np.array([[1.0, 0, 0, 0]])
    res = dlqr(A, B, np.eye(5), R, integral_action=C)
    Kc, Sc, _ = control.dlqr(A, B, np.eye(5), R, integral_action=C)
    assert _rel(res.K, Kc) < REL and _rel(res.S, Sc) < REL


def test_lqr_is_jittable_and_eigs_are_lazy():
    A, B = _sys(1, 3, 2)
    f = jax.jit(lambda q: lqr(A, B, q * jnp.eye(3), jnp.eye(2), throw=False))
    res = f(2.0)
    Kc, _, Ec = control.lqr(A, B, 2 * np.eye(3), np.eye(2))
    assert _rel(res.K, Kc) < REL
    np.testing.assert_allclose(_eig_sorted(res.E), _eig_sorted(Ec), rtol=1e-8)


def test_results_index_like_python_controls_tuple():
    """`control.lqr` returns the tuple `(K, S, E)`; `res[0]` etc. must work as on it."""
    A, B = _sys(1, 3, 2)
    Kc, Sc, Ec = control.lqr(A, B, np.eye(3), np.eye(2))
    lm = seajax.linear_model(seajax.SEAParams())
    Q = np.stack([np.eye(4), 3 * np.eye(4)])
    results = [
        lqr(A, B, np.eye(3), np.eye(2)),
        dlqr(0.5 * A, B, np.eye(3), np.eye(2)),
        seajax.lqr_batched(lm.A, lm.B_control, Q, np.array([[1e-6]])),
    ]
    for res in results:
        K, S, E = res
        assert len(res) == 3
        np.testing.assert_array_equal(res[0], K)
        np.testing.assert_array_equal(res[1], S)
        np.testing.assert_array_equal(res[-1], E)
        np.testing.assert_array_equal(res[2], res[-1])
        assert len(res[:2]) == 2 and len(res[::2]) == 2 and len(res[1:]) == 2
        np.testing.assert_array_equal(res[:2][1], S)
        np.testing.assert_array_equal(res[1:][1], E)
        assert [np.shape(x) for x in res] == [np.shape(x) for x in (K, S, E)]
        with pytest.raises(IndexError, match="index out of range: it indexes as \\(K, S, E\\)"):
            res[3]
    assert _rel(results[0][0], Kc) < REL and _rel(results[0][1], Sc) < REL
    np.testing.assert_allclose(_eig_sorted(results[0][2]), _eig_sorted(Ec), rtol=1e-8)
    assert results[2][0].shape == (2, 1, 4) and results[2][-1].shape == (2, 4)


@pytest.mark.slow
def test_lqr_result_and_lqr_batch_ok_mean_the_same():
    """`LQRResult.ok` and `LQRBatch.ok` are both `RiccatiSolution.ok` of their solution."""
    A = np.stack([np.diag([1.0, -1.0]), np.diag([-2.0, -1.0]), np.diag([0.5, -1.0])])
    B = np.stack([np.array([[0.0], [1.0]]), np.ones((2, 1)), np.ones((2, 1))])
    batch = seajax.lqr_batched(A, B, np.eye(2), np.eye(1))
    single = [lqr(a, b, np.eye(2), np.eye(1), throw=False) for a, b in zip(A, B, strict=True)]
    assert np.asarray(batch.ok).tolist() == [bool(r.ok) for r in single] == [False, True, True]
    assert np.asarray(batch.stable).tolist()[1:] == [True, True]
    for r in single + [batch]:
        np.testing.assert_array_equal(r.ok, r.solution.ok)


def test_lqr_shape_errors():
    A, B = _sys(1, 3, 1)
    with pytest.raises(ValueError, match="`Q` must have shape \\(4, 4\\) \\(augmented"):
        lqr(A, B, np.eye(3), np.eye(1), integral_action=np.array([[1.0, 0, 0]]))
    with pytest.raises(ValueError, match="`integral_action` must have shape"):
        lqr(A, B, np.eye(4), np.eye(1), integral_action=np.array([[1.0, 0]]))
    with pytest.raises(ValueError, match="`A` must be a square"):
        lqr(np.ones((2, 3)), B, np.eye(3), np.eye(1))
    with pytest.raises(ValueError, match="`B` must have shape"):
        lqr(A, np.ones((2, 1)), np.eye(3), np.eye(1))
    with pytest.raises(RuntimeError, match="not stabilisable"):
        lqr(np.diag([1.0, -1.0]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))


def test_reference_feedforward_steady_state():
    lm = seajax.linear_model(seajax.SEAParams())
    A, B = np.asarray(lm.A), np.asarray(lm.B_control)
    C = np.array([[0.0, 0, 1, 0]])
    Nx, Nu = seajax.reference_feedforward(A, B, C)
    np.testing.assert_allclose(A @ Nx + B @ Nu, 0, atol=1e-9)
    np.testing.assert_allclose(C @ Nx, [[1.0]], rtol=1e-12)
    # closed loop u = Nu r - K (x - Nx r): the DC gain from r to y is 1 (python-control)
    K = np.asarray(lqr(A, B, np.eye(4), np.array([[1e-6]])).K)
    sys = control.ss(A - B @ K, B @ (Nu + K @ Nx), C, 0)
    np.testing.assert_allclose(control.dcgain(sys), 1.0, rtol=1e-9)
    with pytest.raises(ValueError, match="`C` must have shape"):
        seajax.reference_feedforward(A, B, np.eye(4))


def test_ctrb_obsv_rank_match_python_control():
    A, B = _sys(5, 4, 2)
    C = np.array([[1.0, 0, 0, 0]])
    np.testing.assert_allclose(ctrb(A, B), control.ctrb(A, B), rtol=1e-12)
    np.testing.assert_allclose(obsv(A, C), control.obsv(A, C), rtol=1e-12)
    M = np.random.default_rng(0).normal(size=(5, 3)) @ np.random.default_rng(1).normal(size=(3, 6))
    assert int(matrix_rank(M)) == np.linalg.matrix_rank(M) == 3
    assert int(matrix_rank(M, tol=1e3)) == np.linalg.matrix_rank(M, tol=1e3)
    with pytest.raises(ValueError, match="`M` must be a 2-D array"):
        matrix_rank(np.ones(3))


def test_pbh_tests():
    B = np.array([[0.0], [1.0]])
    assert not is_stabilizable(np.diag([1.0, -1.0]), B)  # unstable mode uncontrollable
    assert is_stabilizable(np.diag([-1.0, 1.0]), B)  # uncontrollable mode is stable
    assert not is_stabilizable(np.diag([1.5, 0.5]), B, discrete=True)
    assert is_stabilizable(np.diag([0.5, 1.5]), B, discrete=True)
    C = np.array([[0.0, 1.0]])
    assert not is_detectable(np.diag([1.0, -1.0]), C)
    assert is_detectable(np.diag([-1.0, 1.0]), C)


def test_sea_controllability_eq26():
    p = seajax.SEAParams()
    rep = seajax.sea_controllability(p)
    lm = seajax.linear_model(p)
    Co = control.ctrb(np.asarray(lm.A), np.asarray(lm.B_control))
    assert int(rep.rank) == np.linalg.matrix_rank(Co) == 4
    assert bool(rep.controllable) and int(rep.scaled_rank) == 4
    np.testing.assert_allclose(rep.singular_values, np.linalg.svd(Co, compute_uv=False), rtol=1e-9)
    assert int(seajax.sea_controllability(p, inputs="both").rank) == 4
    with pytest.raises(ValueError, match="`inputs` must be 'F_m' or 'both'"):
        seajax.sea_controllability(p, inputs="F_load")
