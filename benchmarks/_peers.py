"""The peers of the benchmarks, run in a clean interpreter without JAX.

    python benchmarks/_peers.py pso_control ITERS     # pyswarms + python-control
    python benchmarks/_peers.py pso_numpy ITERS       # pyswarms + batched NumPy/SciPy
    python benchmarks/_peers.py lqr_control N         # looping control.lqr (LQI)
    python benchmarks/_peers.py lqr_scipy N           # looping SciPy CARE + gain
    python benchmarks/_peers.py fitness_control N     # N single fitness evaluations

Each prints one JSON line `{"time": s, "per_eval": s, "best": ..., "blas": [...]}`
(`blas`: the BLAS/OpenMP libraries the peer process loaded, with version, kernel and
thread count, from threadpoolctl). `best_peer_time` runs a peer in a fresh subprocess
with OpenBLAS/MKL limited to one thread and with their default threading, both with
every BLAS/OpenMP override of the environment (`OPENBLAS_*`, `MKL_*`, `OMP_*`,
`GOTO_*`, `BLIS_*`) removed, and, when the environment sets any, once more as it is set;
it keeps the fastest: on a 2-core machine the default BLAS threading makes these tiny
LAPACK calls several times slower when anything else runs (measured: 43 ms vs 13 ms per
fitness evaluation), and a process that has started JAX's thread pool slows them too.
Timing peers this way gives them their best conditions. Every result records those
conditions (`conditions()` formats them): the BLAS in use, the overrides, each
variant's time, the machine's load average before and after, and the CPU the rest of
the machine used during the peer's runs (`others_busy_cores`, from `/proc/stat`; quiet
below `OTHERS_BUSY_MAX` = 0.25 cores).

The task is `docs/pso_lqr_task.md`; this file needs only NumPy, SciPy,
python-control and pyswarms.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

N_PARTICLES = 10
OPTS = {"c1": 1.5, "c2": 1.5, "w": 0.7}


def plant():
    """The task's LQI model, inputs and grid (docs/pso_lqr_task.md)."""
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
    return A, Aa, Ba, Bw, t, w


A4, AA, BA, BW, T, W = plant()
C_INT = np.array([[0.0, 0, 1, 0]])


def control_fitness(X):
    """pyswarms objective with python-control: `lqr` + `forced_response` per particle."""
    import control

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
    import scipy.linalg as sl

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


def designs(n, seed=0):
    """The LQR benchmark's designs: `(q, r_w)` uniform in [1, 100]^2."""
    rng = np.random.default_rng(seed)
    return rng.uniform(1, 100, n), rng.uniform(1, 100, n)


def blas_info() -> list[dict]:
    """The BLAS/OpenMP libraries loaded in this process (threadpoolctl), or a note."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return [{"note": "threadpoolctl not installed"}]
    keys = ("internal_api", "version", "architecture", "num_threads", "threading_layer")
    return [
        {k: d.get(k) for k in keys} | {"library": Path(d.get("filepath", "")).name}
        for d in threadpool_info()
    ]


def run(kind: str, size: int) -> dict:
    out = _run(kind, size)
    out["blas"] = blas_info()
    return out


def _run(kind: str, size: int) -> dict:
    if kind in ("pso_control", "pso_numpy"):
        from pyswarms.single import GlobalBestPSO

        fitness = control_fitness if kind == "pso_control" else numpy_fitness
        fitness(np.array([[3.0, 10.0]]))  # warm imports
        np.random.seed(0)
        opt = GlobalBestPSO(N_PARTICLES, 2, OPTS, bounds=(np.ones(2), 100 * np.ones(2)))
        t0 = time.perf_counter()
        best, _ = opt.optimize(fitness, size, verbose=False)
        dt = time.perf_counter() - t0
        return dict(time=dt, per_eval=dt / (N_PARTICLES * size), best=float(best))
    if kind == "fitness_control":
        X = np.column_stack(designs(size))
        control_fitness(X[:1])
        t0 = time.perf_counter()
        vals = control_fitness(X)
        dt = time.perf_counter() - t0
        return dict(time=dt, per_eval=dt / size, best=float(np.min(vals)))
    if kind in ("lqr_control", "lqr_scipy"):
        import control
        import scipy.linalg as sl

        q, r = designs(size)

        def one(qi, ri):
            if kind == "lqr_control":
                control.lqr(A4, BA[:4], qi * np.eye(5), [[ri * 1e-6]], integral_action=C_INT)
            else:
                Rm = np.array([[ri * 1e-6]])
                X = sl.solve_continuous_are(AA, BA, qi * np.eye(5), Rm)
                np.linalg.solve(Rm, BA.T @ X)

        one(q[0], r[0])
        t0 = time.perf_counter()
        for qi, ri in zip(q, r):
            one(qi, ri)
        dt = time.perf_counter() - t0
        return dict(time=dt, per_eval=dt / size, best=None)
    raise SystemExit(f"unknown peer {kind!r}")


_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")
_OVERRIDE_PREFIXES = ("OPENBLAS_", "MKL_", "OMP_", "GOTO_", "BLIS_")


def overrides(env=None) -> dict:
    """The BLAS/OpenMP settings of the environment (`OPENBLAS_*`, `MKL_*`, ...)."""
    env = os.environ if env is None else env
    return {k: v for k, v in sorted(env.items()) if k.startswith(_OVERRIDE_PREFIXES)}


def near_idle(load_1min: float) -> bool:
    """Whether a 1-minute load average counts as a quiet machine: below half the cores.

    (The load average lags by about a minute: right after a benchmark of seajax's own it
    is still near 1 on an idle machine. `best_peer_time` therefore also measures what
    the other processes did *during* the peer's run, `others_busy_cores`.)"""
    return load_1min < 0.5 * (os.cpu_count() or 1)


OTHERS_BUSY_MAX = 0.25
"""Most CPU (in cores) that the rest of the machine may use during a peer's run for the
run to count as quiet."""


# Linux's interface (procfs), not a file of any machine
_PROC_STAT = os.path.join(os.sep, "proc", "stat")


def _busy_seconds() -> float | None:
    """CPU seconds every core of the machine has been busy since boot (procfs `stat`)."""
    try:
        with open(_PROC_STAT) as f:
            fields = [float(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0.0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def best_peer_time(kind: str, size: int, *, timeout: float = 900) -> dict:
    """Run peer `kind` on `size` in fresh interpreters (module doc); the fastest variant.

    Returns the peer's dict plus `blas_threads` (the fastest variant: "1", "default" or
    "as set"), `times` (every variant's time), `env_overrides` (the environment's
    BLAS/OpenMP settings), `load_before` / `load_after` (1, 5, 15-minute load averages
    around all the variants), `others_busy_cores` (CPU the rest of the machine used
    during the runs, in cores: all cores' busy time less the peers' own, from
    `/proc/stat`; `None` where that is missing) and `near_idle` (`others_busy_cores`
    below `OTHERS_BUSY_MAX`, else the load average before the runs).
    """
    found = overrides()
    clean = {k: v for k, v in os.environ.items() if k not in found}
    variants = {"1": dict(clean, **{k: "1" for k in _THREAD_VARS}), "default": clean}
    if found:
        variants["as set"] = dict(os.environ)
    load_before = os.getloadavg()
    busy0, own0, t0 = _busy_seconds(), _children_cpu(), time.perf_counter()
    results = {}
    for label, env in variants.items():
        out = subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), kind, str(size)],
            capture_output=True, text=True, timeout=timeout, env=env, check=True,
        )  # fmt: skip
        results[label] = json.loads(out.stdout.strip().splitlines()[-1])
    load_after = os.getloadavg()
    busy1, own1, wall = _busy_seconds(), _children_cpu(), time.perf_counter() - t0
    others = None if busy0 is None or busy1 is None else max(
        0.0, ((busy1 - busy0) - (own1 - own0)) / wall
    )  # fmt: skip
    label = min(results, key=lambda k: results[k]["time"])
    return dict(
        results[label],
        blas_threads=label,
        times={k: v["time"] for k, v in results.items()},
        time_1_thread=results["1"]["time"],
        time_default=results["default"]["time"],
        env_overrides=found,
        load_before=list(load_before),
        load_after=list(load_after),
        others_busy_cores=others,
        near_idle=(others < OTHERS_BUSY_MAX) if others is not None else near_idle(load_before[0]),
    )


def conditions(r: dict) -> str:
    """One line on how a `best_peer_time` result was measured (for tables and notes)."""
    libs = [b for b in r.get("blas", []) if "internal_api" in b]
    blas = ", ".join(
        f"{b['internal_api']} {b.get('version') or ''} {b.get('architecture') or ''}".strip()
        + f" ({b.get('num_threads')} threads in the run kept)"
        for b in libs
    ) or "BLAS not identified"
    times = "; ".join(f"{k}: {v:.3g} s" for k, v in r.get("times", {}).items())
    env = r.get("env_overrides") or {}
    env_txt = ("overrides " + ", ".join(f"{k}={v}" for k, v in env.items())
               + " (timed with and without)") if env else "no BLAS override in the environment"
    lb, la = r.get("load_before", [float("nan")])[0], r.get("load_after", [float("nan")])[0]
    quiet = "quiet" if r.get("near_idle") else "NOT quiet: the ratio is not a result"
    others = r.get("others_busy_cores")
    others_txt = "" if others is None else f"; the rest of the machine used {others:.2f} cores"
    return (f"{blas}; BLAS threads {times} (fastest kept: {r.get('blas_threads')}); "
            f"{env_txt}; load average {lb:.2f} before, {la:.2f} after{others_txt} during "
            f"the peer's runs ({quiet})")


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1], int(sys.argv[2]))))
