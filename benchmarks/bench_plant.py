"""The linear plant for 1 s at 1 kHz output: seajax (vmapped diffrax and the exact path)
against `scipy.integrate.solve_ivp` in a loop, in the same run."""

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

import seajax

TS = np.linspace(0.0, 1.0, 1001)
RTOL, ATOL = 1e-8, 1e-10


def _params(n):
    ks = jnp.linspace(20e3, 100e3, n)
    return jax.vmap(lambda k: seajax.SEAParams(k=k, c1=0.5, c2=0.5))(ks)


def _u(t):
    return jnp.stack([5.0 * jnp.sin(20 * t), 2.0 * jnp.cos(5 * t)])


@jax.jit
def _batched(params):
    return jax.vmap(lambda p: seajax.simulate(p, _u, TS, rtol=RTOL, atol=ATOL))(params)


def _scipy_one(k):
    A, B = (np.asarray(m) for m in seajax.linear_model(seajax.SEAParams(k=k, c1=0.5, c2=0.5)))
    f = lambda t, x: A @ x + B @ np.array([5.0 * np.sin(20 * t), 2.0 * np.cos(5 * t)])
    return scipy.integrate.solve_ivp(f, (0, 1), np.zeros(4), t_eval=TS, rtol=RTOL, atol=ATOL).y


@pytest.mark.parametrize("n", [1, 100, 10_000])
def test_linear_plant_vs_solve_ivp(benchmark, n):
    params = _params(n)
    t0 = time.perf_counter()
    jax.block_until_ready(_batched(params))
    compile_s = time.perf_counter() - t0
    res = benchmark.pedantic(
        lambda: jax.block_until_ready(_batched(params)), rounds=3 if n < 10_000 else 1,
        iterations=1,
    )
    # the peer: solve_ivp (RK45, same tolerances) in a Python loop, timed on a subset
    n_peer = min(n, 20)
    ks = np.linspace(20e3, 100e3, n)[:n_peer]
    t0 = time.perf_counter()
    ref = [_scipy_one(k) for k in ks]
    per_set = (time.perf_counter() - t0) / n_peer
    seajax_s = benchmark.stats.stats.median
    err = float(np.max(np.abs(np.asarray(res[0]).T - ref[0])) / np.max(np.abs(ref[0])))
    benchmark.extra_info.update(
        peer="scipy solve_ivp RK45 loop",
        ratio=per_set * n / seajax_s,
        compile_s=compile_s,
        device=jax.devices()[0].platform,
        dtype=str(res.dtype),
        notes=f"n={n} parameter sets; peer timed on {n_peer} sets and scaled; "
        f"max rel. difference {err:.1e}",
    )
