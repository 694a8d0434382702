"""The PSO-LQR benchmark task (shared/bench/PSO_LQR_TASK.md) end to end, against its peers.

Run: `python -m pytest benchmarks/bench_pso.py --benchmark-enable -q` (a few minutes).

- seajax: the whole 10 x 1000 swarm in one compiled loop, fitness `LQRTask.fitness_batch`
  (batched sign-function CARE + exact Stein-sum cost, no time stepping); compile time
  recorded apart from run time.
- peer 1, pyswarms + python-control (`control.lqr` + `control.forced_response` per
  particle): about 50 s for 10 x 1000, so it is timed on 10 x 50 iterations and its time
  per evaluation extrapolated to 10 x 1000 (stated in `extra_info["peer"]`).
- peer 2, a best-effort batched NumPy/SciPy version (pyswarms; per particle SciPy CARE and
  exact FOH discretisation by `scipy.linalg.expm`; the 1000-step recurrence batched over
  the swarm with `einsum`): timed on 10 x 100, extrapolated the same way.
- 10,000-particle throughput of the fitness (chunked `evaluate_points`).
- cold start: a fresh interpreter importing seajax, compiling and running the 10 x 1000
  task, against the peer's import + extrapolated run.
"""

import os
import subprocess
import sys
import time

import control
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.linalg as sl
from pyswarms.single import GlobalBestPSO

import seajax  # noqa: I001  (first: sets the XLA flag before JAX starts)

jax.config.update("jax_enable_x64", True)  # the task is defined in float64

N_PARTICLES, N_ITERS = 10, 1000
PEER_ITERS, NUMPY_ITERS = 50, 100
OPTS = {"c1": 1.5, "c2": 1.5, "w": 0.7}
DEVICE = jax.devices()[0].platform
DTYPE = str(jnp.zeros(()).dtype)


def _plant():
    M1 = M2 = M3 = 0.2
    k, C1, C2 = 50e3, 0.01, 0.01
    mo = M2 + M3
    A = np.array(
        [
            [0, 1, 0, 0],
            [-4 * k / M1, -2 * C1 / M1, 4 * k / M1, 2 * C1 / M1],
            [0, 0, 0, 1],
            [4 * k / mo, 2 * C1 / mo, -4 * k / mo, -(2 * C1 + C2) / mo],
        ]
    )
    Aa = np.zeros((5, 5))
    Aa[:4, :4] = A
    Aa[4, 2] = 1
    Ba = np.array([[0], [1 / M1], [0], [0], [0.0]])
    Bw = np.zeros((5, 2))
    Bw[3, 1] = 1 / mo
    Bw[4, 0] = -1
    t = np.arange(1001) * 1e-3
    w = np.vstack([0.02 * np.ones_like(t), 2.1 * 9.81 * np.sin(np.pi / 6 + 2 * np.pi / 3 * t)])
    return Aa, Ba, Bw, t, w


AA, BA, BW, T, W = _plant()


def control_fitness(X):
    """pyswarms objective with python-control: `lqr` + `forced_response` per particle."""
    out = np.empty(X.shape[0])
    for i, (q, rw) in enumerate(X):
        try:
            K, _, _ = control.lqr(AA, BA, q * np.eye(5), rw * 1e-6)
            sys_ = control.ss(AA - BA @ K, BW, np.vstack([[0, 0, 1, 0, 0], -K]), [[-1, 0], [0, 0]])
            y = control.forced_response(sys_, T, W).outputs
            out[i] = 1e-3 * (np.sum(y[0] ** 2) + 1e-9 * np.sum(y[1] ** 2))
        except Exception:
            out[i] = np.inf
    return out


def numpy_fitness(X):
    """Best-effort batched NumPy/SciPy: SciPy CARE + expm per particle, batched recurrence."""
    P = X.shape[0]
    n = 5
    Ad, B0, B1, K = (
        np.empty((P, n, n)),
        np.empty((P, n, 2)),
        np.empty((P, n, 2)),
        np.empty((P, 1, n)),
    )
    ok = np.ones(P, bool)
    for i, (q, rw) in enumerate(X):
        try:
            R = np.array([[rw * 1e-6]])
            Xr = sl.solve_continuous_are(AA, BA, q * np.eye(n), R)
            K[i] = np.linalg.solve(R, BA.T @ Xr)
            M = np.zeros((n + 4, n + 4))
            M[:n, :n] = (AA - BA @ K[i]) * 1e-3
            M[:n, n : n + 2] = BW * 1e-3
            M[n : n + 2, n + 2 :] = np.eye(2)
            E = sl.expm(M)
            Ad[i], B0[i], B1[i] = E[:n, :n], E[:n, n : n + 2] - E[:n, n + 2 :], E[:n, n + 2 :]
        except Exception:
            ok[i] = False
            Ad[i], B0[i], B1[i], K[i] = np.eye(n), 0, 0, 0
    s = np.zeros((P, n))
    e2 = (s[:, 2] - W[0, 0]) ** 2
    u2 = np.einsum("pij,pj->pi", K, s)[:, 0] ** 2
    Wt = W.T
    for k in range(W.shape[1] - 1):
        s = (
            np.einsum("pij,pj->pi", Ad, s)
            + np.einsum("pij,j->pi", B0, Wt[k])
            + np.einsum("pij,j->pi", B1, Wt[k + 1])
        )
        e2 += (s[:, 2] - Wt[k + 1, 0]) ** 2
        u2 += np.einsum("pij,pj->pi", K, s)[:, 0] ** 2
    J = 1e-3 * (e2 + 1e-9 * u2)
    return np.where(ok & np.isfinite(J), J, np.inf)


def _peer(fitness, iters):
    np.random.seed(0)
    opt = GlobalBestPSO(N_PARTICLES, 2, OPTS, bounds=(np.ones(2), 100 * np.ones(2)))
    t0 = time.perf_counter()
    best, _ = opt.optimize(fitness, iters, verbose=False)
    dt = time.perf_counter() - t0
    per_eval = dt / (N_PARTICLES * iters)
    return dict(
        time=dt,
        per_eval=per_eval,
        extrapolated=per_eval * N_PARTICLES * N_ITERS,
        best=float(best),
        evals_per_s=1.0 / per_eval,
    )


@pytest.fixture(scope="module")
def peers():
    return {
        "control": _peer(control_fitness, PEER_ITERS),
        "numpy": _peer(numpy_fitness, NUMPY_ITERS),
    }


@pytest.fixture(scope="module")
def task():
    return seajax.pso_lqr_task()


def _run(task, key):
    lo, hi = task.bounds
    r = seajax.pso(
        task.fitness_batch,
        lo,
        hi,
        key=key,
        n_particles=N_PARTICLES,
        n_iters=N_ITERS,
        vectorized=True,
    )
    return jax.block_until_ready(r)


def test_bench_pso_paper_task(benchmark, task, peers):
    t0 = time.perf_counter()
    first = _run(task, jr.PRNGKey(0))  # compile + one run
    t_first = time.perf_counter() - t0
    keys = iter(jr.split(jr.PRNGKey(1), 100))
    result = benchmark.pedantic(lambda: _run(task, next(keys)), rounds=5, iterations=1)
    t_run = benchmark.stats.stats.min
    n_ev = N_PARTICLES * N_ITERS
    pc, pn = peers["control"], peers["numpy"]
    benchmark.extra_info.update(
        ratio=pc["extrapolated"] / t_run,
        ratio_numpy=pn["extrapolated"] / t_run,
        peer=(
            f"pyswarms + python-control (lqr + forced_response), timed on {N_PARTICLES}x"
            f"{PEER_ITERS} ({pc['time']:.2f} s, {pc['evals_per_s']:.0f} evals/s) and "
            f"extrapolated to {N_PARTICLES}x{N_ITERS}: {pc['extrapolated']:.1f} s; batched "
            f"NumPy/SciPy timed on {N_PARTICLES}x{NUMPY_ITERS}, extrapolated "
            f"{pn['extrapolated']:.2f} s"
        ),
        compile_s=t_first - t_run,
        run_s=t_run,
        evals_per_s=n_ev / t_run,
        best_fitness=float(result.best_fitness),
        best_fitness_first=float(first.best_fitness),
        peer_best_fitness_50_iters=pc["best"],
        device=DEVICE,
        dtype=DTYPE,
    )
    assert float(result.best_fitness) <= 8.5469e-05  # the ridge value of the task file


def test_bench_fitness_throughput_10k(benchmark, task):
    X = jr.uniform(jr.PRNGKey(2), (10_000, 2), minval=1.0, maxval=100.0)
    f = jax.jit(
        lambda X: seajax.evaluate_points(task.fitness_batch, X, vectorized=True, batch_size=1000)
    )
    t0 = time.perf_counter()
    jax.block_until_ready(f(X))
    t_first = time.perf_counter() - t0
    out = benchmark.pedantic(lambda: jax.block_until_ready(f(X)), rounds=3, iterations=1)
    t_run = benchmark.stats.stats.min
    per_s = X.shape[0] / t_run
    benchmark.extra_info.update(
        ratio=per_s / 200.0,
        peer="python-control lqr + forced_response, ~200 evaluations/s",
        compile_s=t_first - t_run,
        evals_per_s=per_s,
        device=DEVICE,
        dtype=DTYPE,
        n_devices=len(jax.devices()),
    )
    assert bool(jnp.all(jnp.isfinite(out)))


COLD = """
import time; t0 = time.perf_counter()
import seajax, jax
jax.config.update("jax_enable_x64", True)
import jax.random as jr
task = seajax.pso_lqr_task(); lo, hi = task.bounds
r = seajax.pso(task.fitness_batch, lo, hi, key=jr.PRNGKey(0), n_particles=10, n_iters=1000,
               vectorized=True)
r.best_fitness.block_until_ready()
print("COLD", time.perf_counter() - t0, float(r.best_fitness))
"""


def test_bench_cold_start(benchmark, peers):
    def cold():
        out = subprocess.run(
            [sys.executable, "-c", COLD],
            capture_output=True,
            text=True,
            timeout=600,
            env=dict(os.environ),
        )
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("COLD")][0]
        return float(line.split()[1])

    t = benchmark.pedantic(cold, rounds=1, iterations=1)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import control, pyswarms, scipy.linalg"], timeout=120)
    peer_import = time.perf_counter() - t0
    peer_total = peer_import + peers["control"]["extrapolated"]
    benchmark.extra_info.update(
        ratio=peer_total / t,
        seajax_cold_s=t,
        peer_cold_s=peer_total,
        peer=(
            f"pyswarms + python-control: import + run extrapolated from {N_PARTICLES}x{PEER_ITERS}"
        ),
        compile_s=float("nan"),
        device=DEVICE,
        dtype=DTYPE,
    )
