"""The task cost on the stepper drive: seajax's lock-step fitness against the vmapped
adaptive diffrax paths and a SciPy `solve_ivp` loop, in the same run, with its accuracy
against a tight adaptive reference (rtol 1e-10)."""

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import scipy.integrate

import seajax
from seajax._control.controller import TRACKED_OUTPUT

N = 1000
# a design inside the envelope (log-diagonal), and designs of the paper's box
SAFE = [0.12991606, 0.69978968, 0.85834138, 2.21606206, 5.78726766, 2.76402865]


def _task(par="paper"):
    return seajax.pso_lqr_task(plant="stepper", parametrisation=par)


def _timed(fn, *args, rounds=3):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best


def _numpy_field(p):
    """The torque-mode stepper field in NumPy (the same equations as `stepper_field`)."""
    P = {k: float(np.asarray(getattr(p, k))) for k in (
        "resistance", "inductance", "torque_constant", "rated_current", "supply_voltage",
        "rotor_inertia", "m1", "efficiency", "rotor_friction", "detent_torque", "k", "c1",
        "c2", "speed_limit", "stroke_min", "stroke_max", "stop_stiffness", "stop_damping")}
    nr, rho, m_out = p.n_r, float(p.screw_ratio), float(p.m_out)
    kp = 2 * np.pi * 1000.0 * P["inductance"]
    j_eff = P["rotor_inertia"] + P["m1"] * rho**2 / P["efficiency"]

    def f(t, x, f_cmd, f_load):
        ia, ib, th, om, x2, v2, _ = x
        s, c = np.sin(nr * th), np.cos(nr * th)
        ea, eb = -P["torque_constant"] * om * s, P["torque_constant"] * om * c
        tmax = P["torque_constant"] * P["rated_current"]
        tc = np.clip(rho * f_cmd / P["efficiency"], -tmax, tmax)
        over = (om * np.sign(tc) - 0.95 * P["speed_limit"]) / (0.05 * P["speed_limit"])
        tc *= np.clip(1 - over, 0, 1)
        amp = tc / P["torque_constant"]
        iar, ibr = -amp * s, amp * c
        diar, dibr = -amp * nr * om * c, -amp * nr * om * s
        va = np.clip(P["resistance"] * iar + ea + P["inductance"] * diar + kp * (iar - ia),
                     -P["supply_voltage"], P["supply_voltage"])
        vb = np.clip(P["resistance"] * ibr + eb + P["inductance"] * dibr + kp * (ibr - ib),
                     -P["supply_voltage"], P["supply_voltage"])
        torque = P["torque_constant"] * (-ia * s + ib * c)
        detent = -P["detent_torque"] * np.sin(4 * nr * th)
        x1, v1 = rho * th, rho * om
        spring = 4 * P["k"] * (x1 - x2) + 2 * P["c1"] * (v1 - v2)
        hi, lo = x1 - P["stroke_max"], P["stroke_min"] - x1
        stop = (max(P["stop_stiffness"] * lo - P["stop_damping"] * v1, 0) if lo > 0 else 0) - (
            max(P["stop_stiffness"] * hi + P["stop_damping"] * v1, 0) if hi > 0 else 0)
        f_ext = spring - stop
        dom = (torque + detent - P["rotor_friction"] * om - rho * f_ext / P["efficiency"]) / j_eff
        dv2 = (spring - P["c2"] * v2 + f_load) / m_out
        return [(va - P["resistance"] * ia - ea) / P["inductance"],
                (vb - P["resistance"] * ib - eb) / P["inductance"], om, dom, v2, dv2, 0.0]

    return f


def _scipy_cost(task, K, rtol=1e-6, atol=1e-9):
    """The sampled loop with `solve_ivp` (RK45) between samples, in a Python loop."""
    p = task.params
    f = _numpy_field(p)
    K = np.asarray(K)[0]
    dt, n = float(task.design.dt), task.design.n_samples
    ts = np.arange(n) * dt
    load = np.asarray(jax.vmap(task.scenario.resolve(p).load)(jnp.asarray(ts)))
    lim = float(task.force_limit)
    rho = float(p.screw_ratio)
    z = np.asarray(seajax.stepper_initial_state(p), dtype=float)
    xi, cost = 0.0, 0.0
    for k in range(n):
        x = np.array([rho * z[2], rho * z[3], z[4], z[5]])
        u = float(np.clip(-K @ np.concatenate([x, [xi]]), -lim, lim))
        e = x[2] - 0.02
        cost += dt * (e * e + float(task.design.effort_weight) * u * u)
        if k == n - 1:
            break
        lk, lk1 = load[k], load[k + 1]
        z = scipy.integrate.solve_ivp(
            lambda t, zz: f(t, zz, u, lk + (lk1 - lk) * (t - ts[k]) / dt), (ts[k], ts[k + 1]),
            z, rtol=rtol, atol=atol).y[:, -1]
        xi += dt * e
    return cost


def test_bench_stepper_fitness(benchmark):
    task = _task()
    P = jr.uniform(jr.PRNGKey(0), (N, 2), minval=1.0, maxval=100.0)
    fit = eqx.filter_jit(lambda t, P: t.fitness_batch(P))
    compile_s, _ = _timed(fit, task, P, rounds=1)
    res = benchmark.pedantic(lambda: jax.block_until_ready(fit(task, P)), rounds=3, iterations=1)
    seajax_s = benchmark.stats.stats.median
    # peer 1: the baseline, jax.vmap of closed_loop(model="stepper"), rtol 1e-6
    sol = task.design.gains_batch(P[:64])
    ts = task.ts

    def cont(K):
        ctrl = seajax.StateFeedback(K=K, k_r=jnp.zeros(1), C_int=TRACKED_OUTPUT)
        r = seajax.closed_loop(task.params, ctrl, task.scenario, ts, model="stepper",
                               rtol=1e-6, atol=1e-9)
        return task.cost_of(r)

    c1, t1 = _timed(eqx.filter_jit(jax.vmap(cont)), sol.K, rounds=1)
    # peer 2: vmapped adaptive diffrax on the same sampled loop, rtol 1e-6
    c2, t2 = _timed(eqx.filter_jit(lambda t, K: jax.vmap(
        lambda k: t.cost_of(t.simulate(k, method="diffrax", rtol=1e-6, atol=1e-9)))(K)),
        task, sol.K[:16], rounds=1)
    # peer 3: SciPy solve_ivp between the samples, two designs
    t0 = time.perf_counter()
    sci = [_scipy_cost(task, sol.K[i]) for i in range(2)]
    t3 = (time.perf_counter() - t0) / 2
    # accuracy: the safe design and four of the paper's box against rtol 1e-10
    logd = _task("log_diag")
    checks = [(logd, logd.design.gain(jnp.array(SAFE)).K)] + [
        (task, sol.K[i]) for i in range(4)]
    errs = []
    for t, K in checks:
        ref = float(t.cost_of(eqx.filter_jit(
            lambda t, K: t.simulate(K, method="diffrax", rtol=1e-10, atol=1e-13))(t, K)))
        fast = float(eqx.filter_jit(lambda t, K: t.evaluate_gains(K[None])[0])(t, K)[0])
        errs.append(abs(fast - ref) / ref)
    sci_err = max(abs(s - float(res[i])) / s for i, s in enumerate(sci))
    rate = N / seajax_s
    benchmark.extra_info.update(
        peer=f"jax.vmap(closed_loop(model='stepper')), 64 designs, rtol 1e-6: {64 / t1:.0f} "
        f"evals/s (compile {c1:.1f} s); vmapped diffrax on the sampled loop, rtol 1e-6: "
        f"{16 / t2:.1f} evals/s; SciPy solve_ivp RK45 loop between samples: {1 / t3:.2f} "
        f"evals/s",
        ratio=rate / (64 / t1),
        compile_s=compile_s,
        device=jax.devices()[0].platform,
        dtype=str(res.dtype),
        notes=f"{rate:,.0f} evaluations/s ({N} designs of the paper's box, 1 s horizon, "
        f"1000 samples x 10 RK4 sub-steps); ratio against peer 1; against the rtol 1e-10 "
        f"reference: max relative error {max(errs):.1e} (the safe design {errs[0]:.1e}); "
        f"SciPy peer agrees to {sci_err:.1e}",
    )
    assert np.all(np.isfinite(np.asarray(res)))
