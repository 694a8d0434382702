"""Identification benchmarks: n4sid vs nfoursid, ARMAX vs statsmodels SARIMAX, 3000 LM epochs.

Run: `python -m pytest benchmarks/bench_ident.py --benchmark-enable -q` (a few minutes).

`compile_s` is the first call's time minus the best later run (the jitted NN trainer
is specialised on the epoch count, so its compile cannot be timed apart from a run).
Peak memory is measured with `tracemalloc` (NumPy's allocations are traced; JAX's device
buffers are not, so it is reported for the NumPy parts only: n4sid and nfoursid).
"""

import time
import tracemalloc

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pandas as pd
import pytest
import scipy.linalg
import scipy.optimize
import scipy.signal

import seajax  # noqa: F401, I001  (first: sets the XLA flag)
from seajax import ident

jax.config.update("jax_enable_x64", True)


def _system(n, seed=0):
    rng = np.random.default_rng(seed)
    Ablk = np.array([[0.9, 0, 0, 0], [0, 0.7, 0, 0], [0, 0, 0.5, 0.3], [0, 0, -0.3, 0.5]])
    T = rng.standard_normal((4, 4))
    A = T @ Ablk @ np.linalg.inv(T)
    B, C = rng.standard_normal((4, 2)), rng.standard_normal((2, 4))
    P = scipy.linalg.solve_discrete_are(A.T, C.T, 0.05 * np.eye(4), 0.04 * np.eye(2))
    K = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + 0.04 * np.eye(2))
    u = rng.standard_normal((n, 2))
    e = 0.2 * rng.standard_normal((n, 2))
    # innovation form as one LTI system with inputs [u, e]
    sys = (A, np.hstack([B, K]), C, np.hstack([np.zeros((2, 2)), np.eye(2)]), 1.0)
    _, y, _ = scipy.signal.dlsim(sys, np.hstack([u, e]))
    return u, y, A


def _peak(fn):
    tracemalloc.start()
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, dt, peak / 2**20


@pytest.mark.parametrize("n", [10_000, 100_000])
def test_n4sid_vs_nfoursid(benchmark, n):
    from nfoursid.nfoursid import NFourSID

    u, y, A = _system(n)
    d = ident.IOData(u, y, 1.0)
    s = 8

    def ours():
        return ident.n4sid(d, 4, block_rows=s)

    def peer():
        df = pd.DataFrame(np.hstack([u, y]), columns=["u1", "u2", "y1", "y2"])
        nf = NFourSID(df, output_columns=["y1", "y2"], input_columns=["u1", "u2"], num_block_rows=s)
        nf.subspace_identification()
        return nf.system_identification(rank=4)[0]

    t0 = time.perf_counter()
    m = ours()  # first call includes the JAX compile of the result's methods (none here)
    first_call_s = time.perf_counter() - t0  # compile (if any) + one run
    _, t_ours_mem, mem_ours = _peak(ours)
    try:
        ss_peer, t_peer, mem_peer = _peak(peer)
        peer_error = None
    except MemoryError as err:  # nfoursid takes an SVD of an N x N matrix
        tracemalloc.stop()
        ss_peer, t_peer, mem_peer, peer_error = None, None, None, str(err)[:160]
    benchmark.pedantic(ours, rounds=3, iterations=1)
    t_ours = benchmark.stats.stats.min
    true = np.sort(np.abs(np.linalg.eigvals(A)))
    err_ours = float(np.max(np.abs(np.sort(np.abs(np.asarray(m.poles))) - true)))
    err_peer = (
        None
        if ss_peer is None
        else float(np.max(np.abs(np.sort(np.abs(np.linalg.eigvals(ss_peer.a))) - true)))
    )
    benchmark.extra_info.update(
        ratio=None if t_peer is None else t_peer / t_ours,
        peer="nfoursid 1.x (NFourSID, same block rows and order)",
        compile_s=max(first_call_s - t_ours, 0.0),
        first_call_s=first_call_s,
        device=jax.devices()[0].platform,
        dtype="float64",
        n_samples=n,
        peak_mib_seajax=mem_ours,
        peak_mib_peer=mem_peer,
        peer_s=t_peer,
        peer_error=peer_error,
        pole_modulus_err_seajax=err_ours,
        pole_modulus_err_peer=err_peer,
    )


def test_armax_vs_sarimax(benchmark):
    from statsmodels.tsa.statespace.sarimax import SARIMAX

    rng = np.random.default_rng(1)
    n = 3000
    u = rng.standard_normal(n)
    e = 0.3 * rng.standard_normal(n)
    y = scipy.signal.lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u) + scipy.signal.lfilter(
        [1, 0.5, 0.2], [1, -1.5, 0.7], e
    )
    d = ident.IOData(u, y, 1.0)

    def ours():
        return ident.armax(d, na=2, nb=2, nc=2, nk=1)

    t0 = time.perf_counter()
    m = ours()
    first_call_s = time.perf_counter() - t0  # compile (if any) + one run
    exog = np.stack([y[1 : n - 1], y[: n - 2], u[1 : n - 1], u[: n - 2]], 1)

    def peer():
        return SARIMAX(y[2:], exog=exog, order=(0, 0, 2), trend="n").fit(disp=False)

    t_peer = min(_peak(peer)[1] for _ in range(2))
    res = peer()
    benchmark.pedantic(ours, rounds=3, iterations=1)
    t_ours = benchmark.stats.stats.min
    benchmark.extra_info.update(
        ratio=t_peer / t_ours,
        peer="statsmodels SARIMAX(0,0,2) with exog = lagged y, u (exact MLE)",
        compile_s=max(first_call_s - t_ours, 0.0),
        first_call_s=first_call_s,
        device=jax.devices()[0].platform,
        dtype="float64",
        n_samples=n,
        peer_s=t_peer,
        max_coef_diff=float(
            np.max(
                np.abs(
                    np.concatenate(
                        [
                            -res.params[:2] - np.asarray(m.a[0]),
                            res.params[2:4] - np.asarray(m.b[0, 0]),
                            res.params[4:6] - np.asarray(m.c[0]),
                        ]
                    )
                )
            )
        ),
    )


def _mlp_numpy(theta, X, n_h=15):
    """The 2-15-2 tanh MLP and its Jacobian in NumPy (peer for the LM benchmark)."""
    n_in, n_out = X.shape[1], 2
    i = 0
    W1 = theta[i : i + n_h * n_in].reshape(n_h, n_in)
    i += n_h * n_in  # noqa: E702
    b1 = theta[i : i + n_h]
    i += n_h  # noqa: E702
    W2 = theta[i : i + n_out * n_h].reshape(n_out, n_h)
    i += n_out * n_h  # noqa: E702
    b2 = theta[i : i + n_out]
    H = np.tanh(X @ W1.T + b1)
    return H @ W2.T + b2, H, W1, W2


def test_nn_3000_lm_epochs(benchmark):
    """Static 2-15-2 network, 2800 samples (the SEA set's estimation block), 3000 LM epochs."""
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, (2800, 2))
    y = np.stack([np.tanh(2 * u[:, 0]) * u[:, 1], u[:, 0] ** 2 - 0.5 * u[:, 1]], 1)
    d = ident.IOData(u, y + 0.01 * rng.standard_normal(y.shape), 1e-3)

    def ours():
        f = ident.nn(d, None, key=jr.key(0), structure="static", hidden=15, epochs=3000)
        return jax.block_until_ready(f)

    t0 = time.perf_counter()
    f = ours()
    first_call_s = time.perf_counter() - t0  # compile (if any) + one run
    epochs = int(f.epochs_run)
    benchmark.pedantic(ours, rounds=1, iterations=1)
    t_ours = benchmark.stats.stats.min

    X = (u - u.mean(0)) / u.std(0)
    T = (np.asarray(d.y) - np.asarray(d.y).mean(0)) / np.asarray(d.y).std(0)

    def resid(th):
        return (_mlp_numpy(th, X)[0] - T).ravel()

    def jac(th):
        out, H, W1, W2 = _mlp_numpy(th, X)
        n = X.shape[0]
        dH = 1 - H**2  # (n, 15)
        J = np.zeros((n, 2, th.size))
        for o in range(2):
            g = dH * W2[o]  # (n, 15)
            J[:, o, :30] = (g[:, :, None] * X[:, None, :]).reshape(n, 30)
            J[:, o, 30:45] = g
            J[:, o, 45 + 15 * o : 60 + 15 * o] = H
            J[:, o, 75 + o] = 1.0
        return J.reshape(2 * n, -1)

    th0 = 0.3 * rng.standard_normal(77)

    def peer():
        return scipy.optimize.least_squares(
            resid, th0, jac=jac, method="lm", max_nfev=500, ftol=1e-15, xtol=1e-15, gtol=1e-15
        )

    t0 = time.perf_counter()
    r = peer()
    t_peer = time.perf_counter() - t0
    # per epoch: MINPACK counts residual evaluations (500 here, scaled), each with about one
    # Jacobian; a seajax LM epoch is one Jacobian plus >= 1 residual evaluations
    benchmark.extra_info.update(
        ratio=(t_peer / max(r.nfev, 1)) / (t_ours / max(epochs, 1)),
        peer="scipy least_squares(method='lm', MINPACK, analytic NumPy Jacobian), per epoch",
        compile_s=max(first_call_s - t_ours, 0.0),
        first_call_s=first_call_s,
        device=jax.devices()[0].platform,
        dtype="float64",
        epochs_seajax=epochs,
        seajax_s=t_ours,
        peer_nfev=int(r.nfev),
        peer_s=t_peer,
        final_mse_seajax=float(np.asarray(f.train_loss)[epochs - 1]),
        final_mse_peer=float(np.mean(r.fun**2)),
    )
    assert jnp.isfinite(f.train_loss[epochs - 1])
