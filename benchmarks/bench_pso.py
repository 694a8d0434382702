"""The PSO-LQR benchmark task (docs/pso_lqr_task.md) end to end, against its peers.

Run: `python -m pytest benchmarks/bench_pso.py --benchmark-enable -q` (a few minutes).

- seajax: the whole 10 x 1000 swarm in one compiled loop, fitness `LQRTask.fitness_batch`
  (batched sign-function CARE + exact Stein-sum cost, no time stepping); compile time
  recorded apart from run time.
- peer 1, pyswarms + python-control (`control.lqr` + `control.forced_response` per
  particle), timed on 10 x 50 iterations and its time per evaluation extrapolated to
  10 x 1000 (stated in `extra_info["peer"]`).
- peer 2, a best-effort batched NumPy/SciPy version (pyswarms; per particle SciPy CARE and
  exact FOH discretisation by `scipy.linalg.expm`; the 1000-step recurrence batched over
  the swarm with `einsum`): timed on 10 x 100, extrapolated the same way.
  Both peers run in a fresh interpreter without JAX, once with one BLAS thread and once
  with the default threading, and the faster counts (`benchmarks/_peers.py`).
- 10,000-particle throughput of the fitness (chunked `evaluate_points`), on one XLA CPU
  device in this process and, in a subprocess, split over two host devices
  (`--xla_force_host_platform_device_count=2`, `jax.shard_map`).
- cold start: the whole process `seajax tune --preset paper` (interpreter start, import,
  compilation, the 10 x 1000 task), against the peer's import + extrapolated run: the
  faster of two runs with an empty compilation cache, and the fastest of three repeated
  runs with the cache (and the stored program) the first left.
"""

import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import jax.random as jr
import pytest
from _peers import best_peer_time, conditions

import seajax  # noqa: I001  (first: sets the XLA flag before JAX starts)
from seajax._control.riccati.batched import designs_per_chunk

jax.config.update("jax_enable_x64", True)  # the task is defined in float64

N_PARTICLES, N_ITERS = 10, 1000
PEER_ITERS, NUMPY_ITERS = 50, 100
DEVICE = jax.devices()[0].platform
DTYPE = str(jnp.zeros(()).dtype)


def _peer(kind, iters):
    r = best_peer_time(kind, iters)
    return dict(
        r,
        extrapolated=r["per_eval"] * N_PARTICLES * N_ITERS,
        evals_per_s=1.0 / r["per_eval"],
    )


@pytest.fixture(scope="module")
def peers():
    return {"control": _peer("pso_control", PEER_ITERS), "numpy": _peer("pso_numpy", NUMPY_ITERS)}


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
            f"{pn['extrapolated']:.2f} s (peers in a fresh interpreter without JAX, BLAS "
            f"threads {pc['blas_threads']} / {pn['blas_threads']}, the faster of 1 and default)"
        ),
        peer_conditions=conditions(pc),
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


THROUGHPUT = """
import os, sys, time
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=%d"
import seajax, jax, jax.numpy as jnp, jax.random as jr
jax.config.update("jax_enable_x64", True)
task = seajax.pso_lqr_task()
X = jr.uniform(jr.PRNGKey(2), (10_000, 2), minval=1.0, maxval=100.0)
f = jax.jit(lambda X: seajax.evaluate_points(task.fitness_batch, X, vectorized=True))
jax.block_until_ready(f(X))
ts = []
for _ in range(3):
    t0 = time.perf_counter(); out = jax.block_until_ready(f(X)); ts.append(time.perf_counter() - t0)
assert len(jax.devices()) == %d and bool(jnp.all(jnp.isfinite(out)))
print("THROUGHPUT", min(ts))
"""
# `evaluate_points`' default chunks; inside each the task's fitness takes chunks of at most
# `designs_per_chunk(5)` designs, small enough for XLA-CPU to run the CARE loop as one call
# (`LQRTask.fitness_batch`; DESIGN.md, chunks of the batched CARE)
BATCH = designs_per_chunk(5)


def _throughput_subprocess(n_devices):
    code = THROUGHPUT % (n_devices, n_devices)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True
    )
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("THROUGHPUT")][0]
    return float(line.split()[1])


def test_bench_fitness_throughput_10k(benchmark, task, peers):
    X = jr.uniform(jr.PRNGKey(2), (10_000, 2), minval=1.0, maxval=100.0)
    f = jax.jit(
        lambda X: seajax.evaluate_points(task.fitness_batch, X, vectorized=True)
    )
    t0 = time.perf_counter()
    jax.block_until_ready(f(X))
    t_first = time.perf_counter() - t0
    out = benchmark.pedantic(lambda: jax.block_until_ready(f(X)), rounds=3, iterations=1)
    t_run = benchmark.stats.stats.min
    per_s = X.shape[0] / t_run
    t_two = _throughput_subprocess(2)
    peer_rate = peers["control"]["evals_per_s"]
    benchmark.extra_info.update(
        ratio=per_s / peer_rate,
        peer=f"pyswarms + python-control evaluations/s in the same run ({peer_rate:.0f}/s)",
        peer_conditions=conditions(peers["control"]),
        compile_s=t_first - t_run,
        evals_per_s=per_s,
        evals_per_s_two_host_devices=X.shape[0] / t_two,
        device=DEVICE,
        dtype=DTYPE,
        n_devices=len(jax.devices()),
        notes=(
            f"one XLA CPU device: {per_s:,.0f} evaluations/s; split over two host devices "
            f"(shard_map, subprocess): {t_two * 1e3:.0f} ms, {X.shape[0] / t_two:,.0f} "
            f"evaluations/s; evaluate_points' default chunks, the task's chunks of {BATCH}"
        ),
    )
    assert bool(jnp.all(jnp.isfinite(out)))


def test_bench_cold_start(benchmark, peers, tmp_path):
    """Whole process `seajax tune --preset paper`, empty compilation cache (a fresh
    machine), then the same command again with the cache seajax filled (a repeated run)."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}

    def cold(cache="cache"):
        env["SEAJAX_CACHE_DIR"] = str(tmp_path / cache)  # a new name: an empty cache
        out_json = tmp_path / "tune.json"
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-m", "seajax.cli", "tune", "--preset", "paper", "--json",
             str(out_json)],
            capture_output=True, text=True, timeout=600, env=env,
        )  # fmt: skip
        elapsed = time.perf_counter() - t0
        assert out.returncode == 0, out.stderr[-2000:]
        assert json.loads(out_json.read_text())["best_fitness"] <= 8.5469e-05
        return elapsed

    # the fastest of two first runs, each with an empty cache, and of three repeated runs
    # (the peers are quoted at their fastest too)
    t = benchmark.pedantic(cold, rounds=1, iterations=1)
    t = min(t, cold("cache-2"))
    t_repeat = min(cold("cache-2") for _ in range(3))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import control, pyswarms, scipy.linalg"], timeout=120)
    peer_import = time.perf_counter() - t0
    peer_total = peer_import + peers["control"]["extrapolated"]
    benchmark.extra_info.update(
        ratio=peer_total / t,
        ratio_repeated=peer_total / t_repeat,
        seajax_cold_s=t,
        seajax_repeated_s=t_repeat,
        peer_cold_s=peer_total,
        peer=(
            f"pyswarms + python-control: import + run extrapolated from {N_PARTICLES}x{PEER_ITERS}"
            f" ({peer_total:.1f} s)"
        ),
        peer_conditions=conditions(peers["control"]),
        compile_s=float("nan"),
        device=DEVICE,
        dtype=DTYPE,
        notes=(f"empty compilation cache: {t:.2f} s, {peer_total / t:.1f}x; repeated (the "
               f"cache seajax keeps): {t_repeat:.2f} s, {peer_total / t_repeat:.1f}x"),
    )
