"""Many swarms at once: 1,000 independent 10-particle swarms x 1,000 iterations of the
paper task (10^7 fitness evaluations) by `sweep_swarms`, beside the same swarms run one
after another (`seajax.pso` per seed, one compiled program), in the same run.

The sweep runs in a subprocess with two host devices (both cores of this machine; one
XLA CPU device keeps about 1.5 cores busy); the one-after-another peer is timed on
`N_SEQ` swarms in this process and scaled to 1,000.
"""

import json
import os
import subprocess
import sys
import time

import jax
import jax.random as jr

import seajax
from seajax._tune.options import PSOOptions

N_SWARMS, N_PARTICLES, N_ITERS, N_SEQ = 1000, 10, 1000, 20

SWEEP = """
import json, os, sys
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + " --xla_force_host_platform_device_count=2")
import jax
jax.config.update("jax_enable_x64", True)
import seajax
from seajax._tune.distributed import sweep_swarms
from seajax._tune.options import PSOOptions
task = seajax.pso_lqr_task()
opts = PSOOptions(n_particles=%d, n_iters=%d, vectorized=True)
r = sweep_swarms(task.fitness_batch, *task.bounds, seeds=range(%d), options=opts)
print("SWEEP " + json.dumps(dict(run_s=r.run_s, compile_s=r.compile_s, n_devices=r.n_devices,
      evaluations=r.n_evaluations, best=float(r.best_fitness.min()),
      worst=float(r.best_fitness.max()))))
"""


def test_bench_many_swarms(benchmark):
    task = seajax.pso_lqr_task()
    lo, hi = task.bounds
    opts = PSOOptions(n_particles=N_PARTICLES, n_iters=N_ITERS, vectorized=True)
    one = jax.jit(lambda k: seajax.pso(task.fitness_batch, lo, hi, key=k, options=opts))
    jax.block_until_ready(one(jr.PRNGKey(0)))  # compiled once
    t0 = time.perf_counter()
    for s in range(N_SEQ):
        jax.block_until_ready(one(jr.PRNGKey(s)))
    t_seq = (time.perf_counter() - t0) / N_SEQ * N_SWARMS

    def sweep():
        code = SWEEP % (N_PARTICLES, N_ITERS, N_SWARMS)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=900, check=True, env=dict(os.environ))  # fmt: skip
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("SWEEP ")][0]
        return json.loads(line[len("SWEEP "):])

    r = benchmark.pedantic(sweep, rounds=1, iterations=1)
    benchmark.extra_info.update(
        ratio=t_seq / r["run_s"],
        peer=(f"the same swarms one after another (seajax.pso, one compiled program, one "
              f"device), timed on {N_SEQ} swarms and scaled to {N_SWARMS}: {t_seq:.1f} s"),
        compile_s=r["compile_s"],
        run_s=r["run_s"],
        evals_per_s=r["evaluations"] / r["run_s"],
        device=jax.devices()[0].platform,
        dtype="float64",
        notes=(f"{N_SWARMS} swarms x {N_PARTICLES} particles x {N_ITERS} iterations = "
               f"{r['evaluations']:.3g} evaluations in {r['run_s']:.1f} s on "
               f"{r['n_devices']} host devices (goal: 60 s), {r['evaluations'] / r['run_s']:,.0f}"
               f" evaluations/s; best swarm {r['best']:.6e}, worst {r['worst']:.6e}"),
    )  # fmt: skip
    assert r["evaluations"] == N_SWARMS * N_PARTICLES * N_ITERS
    assert r["worst"] <= 8.5469e-05  # every swarm on the ridge of the task file
