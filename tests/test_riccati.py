"""care/dare against SciPy, closed forms, finite differences, and the failure paths."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
from hypothesis import given, settings
from hypothesis import strategies as st

import seajax
from seajax import care, dare, solve_continuous_lyapunov, solve_discrete_lyapunov

REL = 1e-9


def _rel(a, b):
    return np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b)


def _random_system(seed, n, m, discrete=False):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) / np.sqrt(n)
    if discrete:
        A = A * 1.2 / max(1e-3, np.max(np.abs(np.linalg.eigvals(A))))  # some unstable modes
    B = rng.normal(size=(n, m))
    M = rng.normal(size=(n, n))
    Q = M @ M.T / n + 0.1 * np.eye(n)
    N = rng.normal(size=(m, m))
    R = N @ N.T / m + 0.1 * np.eye(m)
    S = 0.1 * rng.normal(size=(n, m))
    return A, B, Q, R, S


@functools.cache
def _jitted(which):
    fn = care if which == "care" else dare
    return jax.jit(lambda A, B, Q, R, S: fn(A, B, Q, R, S, throw=False))


# sizes 1-8 states, 1-3 inputs; a few shapes so that compilation stays cheap
SHAPES = [(1, 1), (2, 1), (4, 2), (8, 1), (8, 3)]


@settings(max_examples=20, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), shape=st.sampled_from(SHAPES), cross=st.booleans())
@pytest.mark.slow
def test_care_dare_match_scipy_hypothesis(seed, shape, cross):
    n, m = shape
    A, B, Q, R, S = _random_system(seed, n, m)
    S = S if cross else np.zeros((n, m))
    sol = _jitted("care")(A, B, Q, R, S)
    Xs = sl.solve_continuous_are(A, B, Q, R, s=S)
    assert bool(sol.ok)
    assert _rel(sol.X, Xs) < REL
    assert float(sol.residual) < 1e-10
    Ks = np.linalg.solve(R, B.T @ Xs + S.T)
    assert _rel(sol.K, Ks) < REL
    Ad = A * 1.2 / max(1e-3, np.max(np.abs(np.linalg.eigvals(A))))
    dsol = _jitted("dare")(Ad, B, Q, R, S)
    Xd = sl.solve_discrete_are(Ad, B, Q, R, s=S)
    assert bool(dsol.ok)
    assert _rel(dsol.X, Xd) < REL


def _sea_lqi():
    lm = seajax.linear_model(seajax.SEAParams())
    A, B = seajax.augment_integral(lm.A, lm.B_control, np.array([[0.0, 0, 1, 0]]))
    return A, B


@pytest.mark.slow
def test_vmapped_batch_of_10000_designs():
    A, B = _sea_lqi()
    rng = np.random.default_rng(0)
    q = rng.uniform(1, 100, 10_000)
    r = rng.uniform(1, 100, 10_000)

    @jax.jit
    @jax.vmap
    def solve(q, r):
        return care(A, B, q * jnp.eye(5), (r * 1e-6)[None, None], throw=False)

    sol = solve(q, r)
    assert sol.X.shape == (10_000, 5, 5)
    assert bool(jnp.all(sol.ok))
    assert float(jnp.max(sol.residual)) < 1e-9
    assert seajax.riccati_failures(sol).shape == (0, 1)
    for i in rng.choice(10_000, 8, replace=False):
        Xs = sl.solve_continuous_are(
            np.asarray(A), np.asarray(B), q[i] * np.eye(5), [[r[i] * 1e-6]]
        )
        assert _rel(sol.X[i], Xs) < REL


@pytest.mark.slow
def test_newton_polish_and_linsolve_variants_agree():
    A, B = _sea_lqi()
    Q, R = 100 * np.eye(5), np.array([[1e-6]])
    Xs = sl.solve_continuous_are(np.asarray(A), np.asarray(B), Q, R)
    base = care(A, B, Q, R, newton_steps=0)
    pol = care(A, B, Q, R)  # default: one Newton-Kleinman step
    assert float(pol.residual) < 1e-14
    assert float(pol.residual) <= float(base.residual)
    for s in (base, pol):
        assert _rel(s.X, Xs) < REL
    assert int(base.iterations) <= 12  # determinant scaling: about 8 on the SEA
    A3, B3, Q3, R3, _ = _random_system(7, 2, 1)
    X3 = sl.solve_continuous_are(A3, B3, Q3, R3)
    for ls in ("auto", "gauss_jordan", "lapack"):
        assert _rel(care(A3, B3, Q3, R3, newton_steps=0, linsolve=ls).X, X3) < REL


def test_scalar_closed_forms():
    a, b, q, r = 0.7, 2.0, 3.0, 0.5
    x = r * (a + np.sqrt(a**2 + b**2 * q / r)) / b**2  # 2aX - X^2 b^2/r + q = 0, X > 0
    sol = care([[a]], [[b]], [[q]], [[r]])
    assert abs(float(sol.X[0, 0]) - x) < 1e-12 * x
    assert abs(float(sol.K[0, 0]) - b * x / r) < 1e-12 * b * x / r
    # DARE: X = a^2 X r/(r + b^2 X) + q  ->  b^2 X^2 + (r - a^2 r - q b^2) X - q r = 0
    a = 1.3
    c1, c0 = r - a**2 * r - q * b**2, -q * r
    xd = (-c1 + np.sqrt(c1**2 - 4 * b**2 * c0)) / (2 * b**2)
    dsol = dare([[a]], [[b]], [[q]], [[r]])
    assert abs(float(dsol.X[0, 0]) - xd) < 1e-12 * xd


def _fd_check(fn_jax, fn_np, args, sym, h=1e-6, tol=1e-6):
    grads = jax.grad(fn_jax, argnums=tuple(range(len(args))))(*args)
    for i, (g, a) in enumerate(zip(grads, args)):
        fd = np.zeros_like(a)
        for idx in np.ndindex(a.shape):
            ap, am = [x.copy() for x in args], [x.copy() for x in args]
            if sym[i]:
                j = idx[::-1]
                for arr, sgn in ((ap, 1), (am, -1)):
                    arr[i][idx] += sgn * h / 2
                    arr[i][j] += sgn * h / 2
            else:
                ap[i][idx] += h
                am[i][idx] -= h
            fd[idx] = (fn_np(*ap) - fn_np(*am)) / (2 * h)
        scale = max(1.0, np.abs(fd).max())
        assert np.abs(np.asarray(g) - fd).max() < tol * scale, i


@pytest.mark.slow
def test_care_gradients_match_finite_differences():
    A, B, Q, R, S = _random_system(1, 4, 2)

    def f(A, B, Q, R, S):
        sol = care(A, B, Q, R, S, throw=False)
        return jnp.sum(jnp.sin(sol.K)) + 0.01 * jnp.sum(sol.X**2)

    def f_np(A, B, Q, R, S):
        X = sl.solve_continuous_are(A, B, Q, R, s=S)
        K = np.linalg.solve(R, B.T @ X + S.T)
        return np.sum(np.sin(K)) + 0.01 * np.sum(X**2)

    _fd_check(f, f_np, [A, B, Q, R, S], sym=[False, False, True, True, False])


@pytest.mark.slow
def test_dare_gradients_match_finite_differences():
    A, B, Q, R, S = _random_system(2, 3, 2, discrete=True)

    def f(A, B, Q, R, S):
        sol = dare(A, B, Q, R, S, throw=False)
        return jnp.sum(jnp.sin(sol.K)) + 0.01 * jnp.sum(sol.X**2)

    def f_np(A, B, Q, R, S):
        X = sl.solve_discrete_are(A, B, Q, R, s=S)
        K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A + S.T)
        return np.sum(np.sin(K)) + 0.01 * np.sum(X**2)

    _fd_check(f, f_np, [A, B, Q, R, S], sym=[False, False, True, True, False])


@pytest.mark.slow
def test_vmap_of_grad_matches_finite_differences():
    A, B = _sea_lqi()

    def k0(logq):
        return care(A, B, jnp.exp(logq) * jnp.eye(5), jnp.array([[1e-6]]), throw=False).K[0, 0]

    lq = jnp.array([0.0, 1.0, 2.0])
    g_rev = jax.vmap(jax.grad(k0))(lq)
    h = 1e-5
    k_batch = jax.jit(jax.vmap(k0))
    fd = (k_batch(lq + h) - k_batch(lq - h)) / (2 * h)
    np.testing.assert_allclose(g_rev, fd, rtol=1e-6)


def test_uncontrollable_raises():
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(RuntimeError, match="not stabilisable"):
        care(A, B, np.eye(2), np.eye(1))
    with pytest.raises(RuntimeError, match="not stabilisable"):
        dare(np.diag([1.5, 0.5]), B, np.eye(2), np.eye(1))


def test_undetectable_raises():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])  # double integrator, Q = 0 observes nothing
    B = np.array([[0.0], [1.0]])
    with pytest.raises(RuntimeError, match="not detectable"):
        care(A, B, np.zeros((2, 2)), np.eye(1))
    with pytest.raises(RuntimeError, match="not detectable"):
        dare(np.array([[1.0, 1.0], [0.0, 1.0]]), B, np.zeros((2, 2)), np.eye(1))


def test_r_not_positive_definite_and_shapes_raise():
    A, B = np.eye(2), np.ones((2, 1))
    with pytest.raises(ValueError, match="`R` must be symmetric positive definite"):
        care(A, B, np.eye(2), -np.eye(1))
    with pytest.raises(ValueError, match="`R` must be symmetric positive definite"):
        dare(A, B, np.eye(2), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="`A` must be a square"):
        care(np.ones((2, 3)), B, np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="`B` must have shape"):
        care(A, np.ones((3, 1)), np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="`Q` must have shape"):
        care(A, B, np.eye(3), np.eye(1))
    with pytest.raises(ValueError, match="`R` must have shape"):
        care(A, B, np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="`S` .* must have shape"):
        care(A, B, np.eye(2), np.eye(1), np.ones((2, 2)))
    with pytest.raises(ValueError, match="`linsolve` must be one of"):
        care(A, B, np.eye(2), np.eye(1), linsolve="qr")


def test_no_convergence_raises():
    A, B = _sea_lqi()
    with pytest.raises(RuntimeError, match="no convergence"):
        care(A, B, np.eye(5), np.array([[1e-6]]), max_iter=2)


@pytest.mark.slow
def test_failing_design_inside_vmap_is_flagged():
    def one(a, r):
        return care(jnp.array([[a]]), jnp.array([[1.0]]), jnp.eye(1), r[None, None], throw=False)

    # 0: fine; 1: fine (unstable open loop); 2: R negative -> flagged, not garbage ok
    sol = jax.vmap(one)(jnp.array([-1.0, 1.0, 1.0]), jnp.array([1.0, 1.0, -1.0]))
    assert np.asarray(sol.ok).tolist() == [True, True, False]
    assert not bool(sol.r_positive[2])
    np.testing.assert_allclose(sol.X[1, 0, 0], 1 + np.sqrt(2), rtol=1e-12)

    def unctrl(a):
        return care(jnp.array([[a]]), jnp.array([[0.0]]), jnp.eye(1), jnp.eye(1), throw=False)

    sol = jax.vmap(unctrl)(jnp.array([-1.0, 2.0]))
    assert np.asarray(sol.ok).tolist() == [True, False]
    np.testing.assert_array_equal(seajax.riccati_failures(sol), [[1]])
    with pytest.raises(RuntimeError, match=r"failed for 1 design\(s\) at index \(1,\)"):
        sol.check()


def test_throw_under_jit_raises_at_run_time():
    f = jax.jit(lambda a: care(a, jnp.array([[0.0]]), jnp.eye(1), jnp.eye(1)).X)
    # eqx.EquinoxRuntimeError under eqx.filter_jit, wrapped in JaxRuntimeError under jax.jit
    errors = (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError)
    with pytest.raises(errors, match="the Riccati solve failed"):
        jax.block_until_ready(f(jnp.array([[1.0]])))
    np.testing.assert_allclose(f(jnp.array([[-1.0]]))[0, 0], 0.5, rtol=1e-12)  # -2X + 1 = 0


def test_lyapunov_solvers_match_scipy():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 4)) - 3 * np.eye(4)
    q = rng.normal(size=(4, 4))
    np.testing.assert_allclose(
        solve_continuous_lyapunov(a, q), sl.solve_continuous_lyapunov(a, q), rtol=1e-10, atol=1e-12
    )
    ad = 0.3 * rng.normal(size=(4, 4))
    np.testing.assert_allclose(
        solve_discrete_lyapunov(ad, q), sl.solve_discrete_lyapunov(ad, q), rtol=1e-10, atol=1e-12
    )
    with pytest.raises(ValueError, match="`q` must have shape"):
        solve_continuous_lyapunov(a, np.eye(3))


def _dare_rel_residual(X, A, B, Q, R):
    """The relative DARE residual of `dare`'s doc, in NumPy."""
    M = B.T @ X @ A
    MK = M.T @ np.linalg.solve(R + B.T @ X @ B, M)
    F = A.T @ X @ A - X - MK + Q
    scale = np.linalg.norm(Q) + np.linalg.norm(X) + np.linalg.norm(A.T @ X @ A) + np.linalg.norm(MK)
    return np.linalg.norm(F) / scale


def _ill_conditioned_dare():
    # an unstable mode reached only through a 1e-2 input gain, weights over 20 decades:
    # cond(X) about 7e9
    A = np.array([[1.1, 1.0, 0.0], [0.0, 0.9, 1.0], [0.0, 0.0, 0.5]])
    B = np.array([[1e-2], [0.0], [1.0]])
    Q = np.diag([1.0, 1 / 3e10, 3e10])
    return A, B, Q, np.eye(1)


def test_dare_newton_refinement_on_ill_conditioned_problem():
    A, B, Q, R = _ill_conditioned_dare()
    Xs = sl.solve_discrete_are(A, B, Q, R)
    assert 1e9 < np.linalg.cond(Xs) < 1e11
    res_scipy = _dare_rel_residual(Xs, A, B, Q, R)
    assert res_scipy < 1e-10
    sol = dare(A, B, Q, R)  # throw=True: raised "no convergence" before the refinement
    X = np.asarray(sol.X)
    res = _dare_rel_residual(X, A, B, Q, R)
    assert res < 1e-10 and res <= 10 * res_scipy
    assert float(sol.residual) < 1e-10
    assert bool(sol.ok) and bool(sol.stable)
    assert _rel(X, Xs) < 1e-8  # both backward stable: agree to about cond(X) * eps
    assert np.max(np.abs(np.linalg.eigvals(A - B @ np.asarray(sol.K)))) < 1
    # the Hewer step: the doubling alone stops near 1e-9, one Stein solve reaches ~1e-16
    raw = dare(A, B, Q, R, newton_steps=0, throw=False)
    assert float(sol.residual) < 1e-3 * float(raw.residual)
    assert _rel(sol.X, Xs) < _rel(raw.X, Xs)


@pytest.mark.slow
def test_gauss_jordan_keeps_digits_with_large_pivots():
    # the small solves (`R + B^T X B`, `R^-1`, the doubling's `I + G H`) of badly scaled
    # problems: a swap or a normalisation by differences lost eps * |pivot| relative
    from seajax._control.riccati import _gauss_jordan

    rng = np.random.default_rng(5)
    for m in (1, 2, 3, 4):
        M = rng.normal(size=(20, m, m)) + 3 * np.eye(m)
        M = M * 10.0 ** rng.uniform(-6, 10, size=(20, 1, 1))  # well conditioned, large scale
        rhs = rng.normal(size=(20, m, 2)) * 1e10
        x, logdet = _gauss_jordan(jnp.asarray(M), jnp.asarray(rhs))
        xs = np.linalg.solve(M, rhs)
        err = np.linalg.norm(np.asarray(x) - xs, axis=(1, 2)) / np.linalg.norm(xs, axis=(1, 2))
        assert err.max() < 1e-13 * np.linalg.cond(M).max(), m
        np.testing.assert_allclose(logdet, np.linalg.slogdet(M)[1], rtol=1e-13, atol=1e-12)
    x, _ = _gauss_jordan(jnp.array([[3.6e10 + 1.0]]), jnp.array([[1e10, 2e10]]))
    np.testing.assert_allclose(x, [[1e10 / (3.6e10 + 1.0), 2e10 / (3.6e10 + 1.0)]], rtol=1e-15)


@pytest.mark.xla_default  # a residual bound at the default's rounding level
def test_dare_newton_refinement_with_tiny_r():
    # well-conditioned X (cond about 7) but R = 5e-6: the doubling alone leaves 4e-7
    A = np.array([[0.56129046, 0.30706463], [0.28694661, 0.87801236]])
    B = np.array([[0.56827513], [-1.22121516]])
    Q = np.diag([5.44969529e04, 3.19704013e-03])
    R = np.array([[4.6693644e-06]])
    Xs = sl.solve_discrete_are(A, B, Q, R)
    sol = dare(A, B, Q, R)
    assert float(sol.residual) < 1e-12
    assert _rel(sol.X, Xs) < 1e-10
    K = seajax.dlqr(A, B, Q, R).K
    np.testing.assert_allclose(K, np.linalg.solve(R + B.T @ Xs @ B, B.T @ Xs @ A), rtol=1e-9)


def test_dare_refinement_keeps_gradients_and_vmap():
    A, B, Q, R = _ill_conditioned_dare()
    f = jax.jit(jax.vmap(lambda q: dare(A, B, Q * q, R, throw=False)))
    sol = f(jnp.array([1.0, 2.0]))
    assert np.asarray(sol.ok).tolist() == [True, True]
    assert float(jnp.max(sol.residual)) < 1e-10


def _closed_loop_stable(A, B, K, discrete=False):
    ev = np.linalg.eigvals(np.asarray(A) - np.asarray(B) @ np.asarray(K))
    return bool(np.all(np.abs(ev) < 1)) if discrete else bool(np.all(ev.real < 0))


@pytest.mark.slow
def test_care_stable_flag_is_computed_after_the_newton_polish():
    # one sign step only: the sign iterate fails the subspace certificate, the Newton
    # polish reaches the stabilising solution (residual ~1e-17): `stable` must say so
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    Q, R = np.eye(2), np.eye(1)
    Xs = sl.solve_continuous_are(A, B, Q, R)
    for steps in (3, 6):
        sol = care(A, B, Q, R, max_iter=1, newton_steps=steps, throw=False)
        assert _rel(sol.X, Xs) < 1e-12
        assert _closed_loop_stable(A, B, sol.K)
        assert bool(sol.stable)
        res = seajax.lqr(A, B, Q, R, max_iter=1, newton_steps=steps, throw=False)
        assert bool(res.stable) and bool(res.solution.stable)
    # without polishing the flag describes the sign iterate itself (not certified)
    assert not bool(care(A, B, Q, R, max_iter=1, newton_steps=0, throw=False).stable)


@pytest.mark.slow
def test_stable_flag_agrees_with_eigenvalues_of_returned_gain():
    # over a batch of random designs and truncated iterations, `stable` never claims a
    # stable closed loop that is not (the certificate may only err on the safe side)
    rng = np.random.default_rng(11)
    for discrete in (False, True):
        fn = dare if discrete else care
        for max_iter, steps in ((1, 2), (2, 1), (60, 1)):
            for _ in range(6):
                A, B, Q, R, S = _random_system(int(rng.integers(1 << 30)), 3, 1, discrete)
                sol = fn(A, B, Q, R, max_iter=max_iter, newton_steps=steps, throw=False)
                truth = _closed_loop_stable(A, B, sol.K, discrete)
                if bool(sol.stable):
                    assert truth, (discrete, max_iter, steps)
                if max_iter == 60:
                    assert bool(sol.stable) == truth


@pytest.mark.slow
def test_polished_stable_under_vmap_is_the_per_design_rule():
    # `stable` after polishing: the certificate where it holds, else Lyapunov's test. Under
    # vmap the test runs only when some design of the batch lacks the certificate.
    from seajax._control.riccati._solution import polished_stable

    stable_c = np.array([[-1.0, 2.0], [0.0, -3.0]])
    unstable_c = np.array([[0.5, 1.0], [0.0, -1.0]])
    stable_d, unstable_d = 0.5 * np.eye(2), np.diag([1.5, 0.2])
    for discrete, good, bad in ((False, stable_c, unstable_c), (True, stable_d, unstable_d)):
        Ac = jnp.asarray(np.stack([good, bad, good, bad]))
        cheap = jnp.asarray([False, False, True, True])

        def rule(c, a, discrete=discrete):
            return polished_stable(c, a, discrete, "auto")

        one_by_one = [bool(rule(c, a)) for c, a in zip(cheap, Ac)]
        assert one_by_one == [True, False, True, True]  # the certificate is trusted
        assert jax.vmap(rule)(cheap, Ac).tolist() == one_by_one
        assert jax.jit(jax.vmap(rule))(cheap, Ac).tolist() == one_by_one
        # every design certified: nothing to test, all stable
        assert jax.vmap(rule)(jnp.ones(4, bool), Ac).tolist() == [True] * 4
        # an unbatched certificate, a batched loop; and vmap of vmap
        assert jax.vmap(rule, in_axes=(None, 0))(jnp.asarray(False), Ac).tolist() == [
            True, False, True, False]
        nested = jax.vmap(jax.vmap(rule))(cheap.reshape(2, 2), Ac.reshape(2, 2, 2, 2))
        assert nested.ravel().tolist() == one_by_one
