"""LQR benchmarks: batched seajax `lqr` vs looping python-control / SciPy; one closed-loop cost.

Run: `python -m pytest benchmarks/bench_lqr.py --benchmark-enable -q` (a few minutes).

The design is the PSO benchmark's 5-state LQI SEA model (`bench/PSO_LQR_TASK.md`):
`Q = q I_5`, `R = r_w 1e-6`, `(q, r_w)` uniform in [1, 100]^2. For large batches the peers
are timed on a subset (`peer_subset` in `extra_info`) and scaled per design.
"""

import time

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

import seajax  # noqa: I001  (first: sets the XLA flag)

jax.config.update("jax_enable_x64", True)

P = seajax.SEAParams()
_LM = seajax.linear_model(P)
A_AUG, B_AUG = (
    np.asarray(m) for m in seajax.augment_integral(_LM.A, _LM.B_control, np.array([[0.0, 0, 1, 0]]))
)
A_PLANT, B_PLANT = np.asarray(_LM.A), np.asarray(_LM.B_control)
C_INT = np.array([[0.0, 0, 1, 0]])
PEER_MAX = 500


def _designs(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(1, 100, n), rng.uniform(1, 100, n)


def _seajax_batch(newton_steps):
    @jax.jit
    @jax.vmap
    def solve(q, r):
        res = seajax.lqr(
            A_AUG, B_AUG, q * jnp.eye(5), (r * 1e-6)[None, None],
            newton_steps=newton_steps, throw=False,
        )  # fmt: skip
        return res.K, res.S, res.residual, res.ok

    return solve


def _time(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _control_loop(q, r):
    for qi, ri in zip(q, r):
        control.lqr(A_PLANT, B_PLANT, qi * np.eye(5), [[ri * 1e-6]], integral_action=C_INT)


def _scipy_loop(q, r):
    for qi, ri in zip(q, r):
        Rm = np.array([[ri * 1e-6]])
        X = sl.solve_continuous_are(A_AUG, B_AUG, qi * np.eye(5), Rm)
        np.linalg.solve(Rm, B_AUG.T @ X)


@pytest.mark.parametrize("n,newton_steps", [(1, 1), (100, 1), (10_000, 1), (10_000, 0)])
def test_lqr_batch(benchmark, n, newton_steps):
    q, r = _designs(n)
    qj, rj = jnp.asarray(q), jnp.asarray(r)
    solve = _seajax_batch(newton_steps)
    t0 = time.perf_counter()
    K, S, res, ok = jax.block_until_ready(solve(qj, rj))
    compile_s = time.perf_counter() - t0
    assert bool(jnp.all(ok))
    # accuracy against SciPy on a subset
    idx = np.linspace(0, n - 1, min(n, 50)).astype(int)
    rel = max(
        np.linalg.norm(
            np.asarray(S[i])
            - sl.solve_continuous_are(A_AUG, B_AUG, q[i] * np.eye(5), [[r[i] * 1e-6]])
        )
        / np.linalg.norm(np.asarray(S[i]))
        for i in idx
    )
    m = min(n, PEER_MAX)
    t_control = _time(lambda: _control_loop(q[:m], r[:m]), repeat=1 if m > 100 else 3) * n / m
    t_scipy = _time(lambda: _scipy_loop(q[:m], r[:m]), repeat=1 if m > 100 else 3) * n / m
    benchmark.pedantic(lambda: jax.block_until_ready(solve(qj, rj)), rounds=5, iterations=1)
    t_seajax = benchmark.stats.stats.min
    benchmark.extra_info.update(
        ratio=t_control / t_seajax,
        peer="python-control lqr loop (integral_action)",
        ratio_scipy=t_scipy / t_seajax,
        peer_subset=m,
        compile_s=compile_s,
        device=jax.devices()[0].platform,
        dtype="float64",
        designs_per_s=n / t_seajax,
        newton_steps=newton_steps,
        max_relative_residual=float(jnp.max(res)),
        max_rel_err_vs_scipy=float(rel),
    )


def test_closed_loop_cost(benchmark):
    """One PSO-task fitness (LQI design + 1 s closed loop on a 1 ms grid) vs python-control."""
    ts = jnp.linspace(0.0, 1.0, 1001)
    scenario = seajax.Scenario(seajax.StepReference(0.02), (seajax.ForearmLoad(),))

    @jax.jit
    def cost(q, r):
        ctrl = seajax.sea_lqr(P, q * jnp.eye(5), (r * 1e-6)[None, None], throw=False)
        res = seajax.closed_loop(P, ctrl, scenario, ts, method="exact")
        return jnp.sum(res.error**2) * 1e-3 + 1e-9 * jnp.sum(res.u**2) * 1e-3

    t0 = time.perf_counter()
    val = float(cost(1.0, 1.0))
    compile_s = time.perf_counter() - t0
    tn = np.asarray(ts)
    w = np.asarray(scenario.sample(ts))[:, :2].T  # [r, F_load]

    def peer():
        K, _, _ = control.lqr(A_PLANT, B_PLANT, np.eye(5), [[1e-6]], integral_action=C_INT)
        Acl = A_AUG - B_AUG @ K
        Bw = np.hstack([-np.array([[0, 0, 0, 0, 1.0]]).T, np.vstack([_LM.B[:, 1:], [[0.0]]])])
        sys = control.ss(Acl, Bw, np.vstack([np.eye(5), -K]), 0)
        out = control.forced_response(sys, tn, w).outputs
        return np.sum((out[2] - w[0]) ** 2) * 1e-3 + 1e-9 * np.sum(out[5] ** 2) * 1e-3

    ref = peer()
    assert abs(val - ref) < 1e-9 * ref
    t_peer = _time(peer, repeat=5)
    benchmark.pedantic(lambda: float(cost(1.0, 1.0)), rounds=20, iterations=1)
    benchmark.extra_info.update(
        ratio=t_peer / benchmark.stats.stats.min,
        peer="python-control lqr + forced_response",
        compile_s=compile_s,
        device=jax.devices()[0].platform,
        dtype="float64",
        fitness=val,
    )
