"""The exact (no time stepping) closed-loop cost against simulation, SciPy and python-control."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
import scipy.signal as ss
from _oracles import pso_task_reference

import seajax
from seajax._linalg.batched import bmm as _bmm
from seajax._linalg.batched import sweep_inverse as _sweep_inverse
from seajax._linalg.config import FENCED_FROM
from seajax._linalg.expm import hold_blocks_batched

DT = 1e-3


def _plant(seed=0, n=4, m=1, nw=2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) * 3.0
    B = rng.normal(size=(n, m))
    Bw = rng.normal(size=(n, nw))
    K = np.asarray(control.lqr(A, B, np.eye(n), np.eye(m))[0])
    C = rng.normal(size=(1, n))
    D = rng.normal(size=(1, nw))
    return A, B, Bw, K, C, D


def _signal():
    return (
        seajax.step_signal(jnp.array([0.5, -0.2]))
        + seajax.ramp_signal(jnp.array([0.3, 0.0]), jnp.array([0.1, 0.0]))
        + seajax.sine_signal(jnp.array([0.0, 1.5]), 7.0, 0.4)
    )


def _w_closed_form(t):
    return np.stack([0.5 + 0.1 + 0.3 * t, -0.2 + 1.5 * np.sin(7.0 * t + 0.4)], axis=1)


def test_signals_match_closed_forms():
    t = np.linspace(0.0, 2.0, 9)
    np.testing.assert_allclose(np.asarray(_signal()(t)), _w_closed_form(t), rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
@pytest.mark.slow
def test_exact_cost_matches_scan_simulation(hold):
    A, B, Bw, K, C, D = _plant()
    n_s = 400
    t = np.arange(n_s) * DT
    w = _w_closed_form(t)
    x0 = np.array([0.1, -0.2, 0.0, 0.3])
    Ru = np.array([[0.01]])
    J = seajax.exact_cost(
        A, B, Bw, K, _signal(), dt=DT, n_samples=n_s, C=C, D=D, R_u=Ru, x0=x0, hold=hold
    )
    X = np.asarray(seajax.lsim(A - B @ K, Bw, w, DT, x0=x0, hold=hold))  # lax.scan oracle
    e = X @ C.T + w @ D.T
    u = -X @ K.T
    J_ref = DT * (np.sum(e**2) + 0.01 * np.sum(u**2))
    np.testing.assert_allclose(float(J), J_ref, rtol=1e-10)


def test_exact_cost_matches_scipy_lsim_and_exact_hold():
    A, B, Bw, K, C, D = _plant(seed=1)
    n_s = 300
    t = np.arange(n_s) * DT
    w = _w_closed_form(t)
    sys = ss.StateSpace(A - B @ K, Bw, C, D)
    _, y, _ = ss.lsim(sys, w, t)  # scipy: linear interpolation between samples (FOH)
    J = seajax.exact_cost(A, B, Bw, K, _signal(), dt=DT, n_samples=n_s, C=C, D=D)
    np.testing.assert_allclose(float(J), DT * np.sum(y**2), rtol=1e-9)
    # hold="exact": the continuous signal itself; oracle: the joint expm at each sample
    sig = _signal()
    n, ne = 4, sig.S.shape[0]
    Mc = np.zeros((n + ne, n + ne))
    Mc[:n, :n] = A - B @ K
    Mc[:n, n:] = Bw @ np.asarray(sig.H)
    Mc[n:, n:] = np.asarray(sig.S)
    z0 = np.concatenate([np.zeros(n), np.asarray(sig.xi0)])
    Z = np.stack([sl.expm(Mc * tk) @ z0 for tk in t])
    e = Z[:, :n] @ C.T + Z[:, n:] @ np.asarray(sig.H).T @ D.T
    Jx = seajax.exact_cost(A, B, Bw, K, sig, dt=DT, n_samples=n_s, C=C, D=D, hold="exact")
    np.testing.assert_allclose(float(Jx), DT * np.sum(e**2), rtol=1e-9)


def test_stein_sum_and_quadratic_match_explicit_sums():
    rng = np.random.default_rng(3)
    F = rng.normal(size=(5, 5)) / 2.0
    M = rng.normal(size=(5, 5))
    M = M @ M.T
    z0 = rng.normal(size=5)
    for n in (1, 2, 7, 64, 101):
        S = sum(np.linalg.matrix_power(F.T, k) @ M @ np.linalg.matrix_power(F, k) for k in range(n))
        np.testing.assert_allclose(np.asarray(seajax.stein_sum(F, M, n)), S, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(
            float(seajax.stein_quadratic(F, M, z0, n)), z0 @ S @ z0, rtol=1e-10
        )


TABLE = {
    (1, 1): "8.7645e-05",
    (1, 100): "8.4838e-04",
    (100, 1): "9.1931e-05",
    (3, 10): "8.5469e-05",
}


@pytest.mark.parametrize("q,rw", list(TABLE))
@pytest.mark.slow
def test_exact_cost_matches_forced_response_and_task_table(q, rw):
    ref, (Aa, Ba, Bw, K) = pso_task_reference(q, rw)
    sig = seajax.step_signal(jnp.array([0.02, 0.0])) + seajax.sine_signal(
        jnp.array([0.0, 2.1 * 9.81]), 2 * np.pi / 3, np.pi / 6
    )
    kw = dict(dt=1e-3, n_samples=1001, C=np.array([[0, 0, 1, 0, 0.0]]), D=np.array([[-1.0, 0]]))
    J = seajax.exact_cost(Aa, Ba, Bw, K, sig, R_u=1e-9, **kw)
    np.testing.assert_allclose(float(J), ref, rtol=1e-8)
    assert f"{float(J):.4e}" == TABLE[(q, rw)]  # the task file's 5 significant digits
    Jb = seajax.exact_cost_batched(Aa, Ba, Bw, K, sig, R_u=1e-9, **kw)
    np.testing.assert_allclose(float(Jb[0]), ref, rtol=1e-8)


@pytest.mark.slow
def test_batched_kernels_against_scipy():
    rng = np.random.default_rng(5)
    S = rng.normal(size=(6, 6))
    S = S @ S.T + np.eye(6)
    S[3:, 3:] *= -1  # quasi-definite pattern after symmetrising
    S = (S + S.T) / 2
    Si, logdet = _sweep_inverse(jnp.asarray(S)[:, :, None])
    np.testing.assert_allclose(np.asarray(Si[:, :, 0]), np.linalg.inv(S), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(float(logdet[0]), np.linalg.slogdet(S)[1], rtol=1e-12)
    X = rng.normal(size=(5, 5, 3)) * np.array([0.1, 3.0, 40.0])
    Y = rng.normal(size=(5, 2, 3))
    E, F1, F2 = hold_blocks_batched(jnp.asarray(X), jnp.asarray(Y), jnp.ones(3))
    for p in range(3):
        Ad, B0, B1 = seajax.c2d(X[:, :, p], Y[:, :, p], 1.0, method="foh")
        np.testing.assert_allclose(np.asarray(E[:, :, p]), np.asarray(Ad), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(F1[:, :, p] - F2[:, :, p]), np.asarray(B0), rtol=1e-9, atol=1e-12
        )
        np.testing.assert_allclose(np.asarray(F2[:, :, p]), np.asarray(B1), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 5, 7, 10])
@pytest.mark.slow
def test_sweep_inverse_even_and_odd_sizes(n):
    """2x2 pivot blocks and a last 1x1 block: inverse, log|det|, exact symmetry."""
    rng = np.random.default_rng(n)
    M = rng.normal(size=(4, n, n))
    S = M @ np.swapaxes(M, 1, 2) + n * np.eye(n)
    S[:, n // 2 :, n // 2 :] *= -1  # quasi-definite: [[P, B'], [B, -N]]
    S[:, : n // 2, n // 2 :] *= 0.3
    S[:, n // 2 :, : n // 2] *= 0.3
    Si, logdet = _sweep_inverse(jnp.asarray(np.moveaxis(S, 0, -1)))
    Si = np.moveaxis(np.asarray(Si), -1, 0)
    np.testing.assert_allclose(Si, np.linalg.inv(S), rtol=1e-10, atol=1e-13)
    np.testing.assert_array_equal(Si, np.swapaxes(Si, 1, 2))
    np.testing.assert_allclose(np.asarray(logdet), np.linalg.slogdet(S)[1], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("P", [6, FENCED_FROM])
def test_batched_product_matches_einsum_under_jit_and_vmap(P):
    """`_bmm` (einsum, or fenced multiply-adds for large batches) under jit, vmap and jvp."""
    rng = np.random.default_rng(2)
    X, Y = rng.normal(size=(3, 4, P)), rng.normal(size=(4, 2, P))
    ref = np.einsum("ikp,kjp->ijp", X, Y)
    np.testing.assert_allclose(np.asarray(jax.jit(_bmm)(X, Y)), ref, rtol=1e-13, atol=1e-14)
    Y1 = np.broadcast_to(Y[:, :, :1], Y.shape)  # an operand with one design broadcasts
    np.testing.assert_allclose(
        np.asarray(_bmm(X, Y[:, :, :1])), np.einsum("ikp,kjp->ijp", X, Y1), rtol=1e-13, atol=1e-14
    )
    Xv = rng.normal(size=(5, 3, 4, P))  # outer batch of 5 over X only, then over both
    out = jax.vmap(_bmm, in_axes=(0, None))(Xv, Y)
    np.testing.assert_allclose(
        np.asarray(out), np.einsum("vikp,kjp->vijp", Xv, Y), rtol=1e-13, atol=1e-14
    )
    Yv = rng.normal(size=(5, 4, 2, P))
    out = jax.jit(jax.vmap(_bmm, in_axes=(0, 0)))(Xv, Yv)
    np.testing.assert_allclose(
        np.asarray(out), np.einsum("vikp,vkjp->vijp", Xv, Yv), rtol=1e-13, atol=1e-14
    )
    # and forward-mode through it: d(XY) = dX Y + X dY
    _, dZ = jax.jvp(_bmm, (jnp.asarray(X), jnp.asarray(Y)), (jnp.asarray(X), jnp.zeros_like(Y)))
    np.testing.assert_allclose(np.asarray(dZ), ref, rtol=1e-13, atol=1e-14)


@pytest.mark.slow
def test_care_batched_against_scipy_and_flags_failure():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(6, 4, 4))
    B = rng.normal(size=(6, 4, 2))
    Q = np.stack([np.eye(4) * rng.uniform(0.1, 10) for _ in range(6)])
    R = np.stack([np.eye(2) * rng.uniform(0.1, 10) for _ in range(6)])
    sol = seajax.care_batched(A, B, Q, R)  # batch axis first, as every public batched API
    assert isinstance(sol, seajax.RiccatiSolution) and sol.X.shape == (6, 4, 4)
    for p in range(6):
        Xr = sl.solve_continuous_are(A[p], B[p], Q[p], R[p])
        np.testing.assert_allclose(np.asarray(sol.X[p]), Xr, rtol=1e-9, atol=1e-9 * abs(Xr).max())
        assert np.all(np.linalg.eigvals(A[p] - B[p] @ np.asarray(sol.K[p])).real < 0)
    assert np.asarray(sol.ok).all() and np.asarray(sol.stable).all()
    lap = seajax.care_batched(A, B, Q, R, linsolve="lapack")
    gj = seajax.care_batched(A, B, Q, R, linsolve="gauss_jordan")
    for other in (lap, gj):
        np.testing.assert_allclose(np.asarray(other.X), np.asarray(sol.X), rtol=1e-9, atol=1e-9)
        assert np.asarray(other.ok).all()
    # an unstabilisable design (unstable mode, B = 0) in the batch is flagged, others not
    A2 = np.stack([np.diag([1.0, -1.0]), np.diag([-2.0, -1.0])])
    B2 = np.stack([np.zeros((2, 1)), np.ones((2, 1))])
    st2 = seajax.care_batched(A2, B2, np.eye(2), np.eye(1))
    assert np.asarray(st2.ok).tolist() == [False, True]


@pytest.mark.slow
def test_care_batched_flags_mean_what_care_flags_mean():
    """One result type, one meaning: batched flags equal `vmap(care)`'s on every design."""
    rng = np.random.default_rng(8)
    A = np.concatenate([rng.normal(size=(5, 3, 3)), np.diag([1.0, -1.0, -2.0])[None]])
    B = np.concatenate([rng.normal(size=(5, 3, 1)), np.array([[[0.0], [1.0], [1.0]]])])
    R = np.stack([np.eye(1)] * 5 + [np.eye(1)])
    R[2] = -1.0  # R not positive definite: not ok, r_positive False
    sol = seajax.care_batched(A, B, np.eye(3), R, refine_tol=None)
    ref = jax.vmap(lambda a, b, r: seajax.care(a, b, np.eye(3), r, throw=False))(A, B, R)
    for flag in ("ok", "r_positive"):
        assert np.asarray(getattr(sol, flag)).tolist() == np.asarray(getattr(ref, flag)).tolist()
    assert np.asarray(sol.ok).tolist() == [True, True, False, True, True, False]
    assert sol.iterations.shape == (6,) and int(sol.iterations[0]) > 0
    with pytest.raises(ValueError, match="batch sizes of the arguments differ"):
        seajax.care_batched(A, B[:3], np.eye(3), np.eye(1))


@pytest.mark.slow
def test_exact_cost_is_differentiable():
    A, B, Bw, K, C, D = _plant(seed=2)

    def f(k):
        return seajax.exact_cost(A, B, Bw, k, _signal(), dt=DT, n_samples=200, C=C, D=D)

    g = jax.grad(f)(jnp.asarray(K))
    E = np.zeros_like(K)
    E[0, 1] = 1e-5
    fd = (f(K + E) - f(K - E)) / 2e-5
    np.testing.assert_allclose(float(g[0, 1]), float(fd), rtol=1e-5)


def test_errors():
    A, B, Bw, K, C, D = _plant()
    sig = _signal()
    kw = dict(dt=DT, n_samples=10, C=C)
    with pytest.raises(ValueError, match="`hold` must be one of"):
        seajax.exact_cost(A, B, Bw, K, sig, hold="cubic", **kw)
    with pytest.raises(ValueError, match="`K` must have shape"):
        seajax.exact_cost(A, B, Bw, K.T, sig, **kw)
    with pytest.raises(ValueError, match="`signal` must have n_w = 3"):
        seajax.exact_cost(A, B, np.ones((4, 3)), K, sig, **kw)
    with pytest.raises(ValueError, match="`signal` must be an ExoSignal"):
        seajax.exact_cost(A, B, Bw, K, "step", **kw)
    with pytest.raises(ValueError, match="`n_samples` must be a positive int"):
        seajax.exact_cost(A, B, Bw, K, sig, dt=DT, n_samples=0, C=C)
    with pytest.raises(ValueError, match="`C` must have shape"):
        seajax.exact_cost(A, B, Bw, K, sig, dt=DT, n_samples=10, C=np.ones((1, 3)))
    with pytest.raises(ValueError, match="`A` must be square"):
        seajax.exact_cost(np.ones((4, 3)), B, Bw, K, sig, **kw)
    with pytest.raises(ValueError, match="same number of channels"):
        seajax.step_signal(1.0) + seajax.step_signal(jnp.ones(2))
    with pytest.raises(ValueError, match="`omega` and `phase` must be scalars"):
        seajax.sine_signal(1.0, jnp.ones(2))
    with pytest.raises(ValueError, match="`offset` must have the shape of `slope`"):
        seajax.ramp_signal(jnp.ones(2), jnp.ones(3))
    with pytest.raises(ValueError, match="`hold` must be 'foh' or 'zoh' in the batched path"):
        seajax.exact_cost_batched(A, B, Bw, K, sig, hold="exact", **kw)
    with pytest.raises(ValueError, match="`linsolve` must be one of .* got 'qr'"):
        seajax.care_batched(A, B, np.eye(4), np.eye(1), linsolve="qr")
    with pytest.raises(ValueError, match="`n_terms` must be a non-negative int"):
        seajax.stein_sum(np.eye(2), np.eye(2), -1)
