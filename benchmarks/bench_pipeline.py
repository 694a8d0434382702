"""The pipeline: a batch of 64 designs in one compiled call against one by one, and the
full `seajax reproduce` run (its goal: at most 3 minutes on 2 CPU cores)."""

import time

import jax
import jax.numpy as jnp
import jax.random as jr

import seajax
from seajax._tune.pipeline import design_pipeline

N = 64
ITERS = 100


def _designs():
    return jax.vmap(lambda k, m: seajax.SEAParams(k=k, m1=m))(
        jnp.linspace(20e3, 150e3, N), jnp.linspace(0.15, 0.3, N)
    )


def test_batch_pipeline_64_designs(benchmark):
    designs, keys = _designs(), jr.split(jr.PRNGKey(0), N)
    batched = jax.jit(jax.vmap(lambda p, k: design_pipeline(p, key=k, n_iters=ITERS)))
    single = jax.jit(lambda p, k: design_pipeline(p, key=k, n_iters=ITERS))
    t0 = time.perf_counter()
    jax.block_until_ready(batched(designs, keys))
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(single(jax.tree_util.tree_map(lambda x: x[0], designs), keys[0]))
    out = benchmark.pedantic(lambda: jax.block_until_ready(batched(designs, keys)), rounds=3,
                             iterations=1)
    t0 = time.perf_counter()
    for i in range(N):
        jax.block_until_ready(single(jax.tree_util.tree_map(lambda x, i=i: x[i], designs),
                                     keys[i]))
    loop_s = time.perf_counter() - t0
    batch_s = benchmark.stats.stats.median
    benchmark.extra_info.update(
        peer="the same pipeline, jitted, one design at a time", ratio=loop_s / batch_s,
        compile_s=compile_s, device=jax.devices()[0].platform, dtype=str(out.cost_true.dtype),
        notes=f"{N} designs, PSO 10x{ITERS} each: {1e3 * batch_s / N:.1f} ms/design batched, "
        f"{1e3 * loop_s / N:.1f} ms/design one by one",
    )


def test_reproduce_full_run(benchmark, tmp_path):
    from seajax._report.pipeline import reproduce

    def run():
        return reproduce(None, tmp_path / "out", quick=False)

    ctx = benchmark.pedantic(run, rounds=1, iterations=1)
    total = benchmark.stats.stats.median
    benchmark.extra_info.update(
        peer="goal: 180 s", ratio=180.0 / total, device=jax.devices()[0].platform,
        dtype="float64",
        notes="full `seajax reproduce` (imports warm, compile included); stages: "
        + ", ".join(f"{k} {v:.0f}s" for k, v in ctx.timings.items()),
    )
