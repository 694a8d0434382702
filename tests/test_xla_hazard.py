"""Regression test for the jaxlib 0.10 CPU deadlock (see `seajax/_xla.py`).

One jitted function holding two independent batched LAPACK calls (`vmap(solve)` beside
`vmap(inv)`) hangs forever on a 2-core CPU under XLA's concurrency-optimised scheduler.
`import seajax` turns that scheduler off. The check runs in a fresh interpreter (the flag
only counts before the backend starts) under a timeout, so a regression fails instead of
hanging the suite.
"""

import os
import subprocess
import sys

import pytest

from seajax._xla import _map_counts
from tests._cpus import on_all_cpus

SCRIPT = r"""
import os
import seajax  # must come first: it sets XLA_FLAGS before JAX starts its backend
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
assert "--xla_cpu_enable_concurrency_optimized_scheduler=false" in os.environ["XLA_FLAGS"]

@jax.jit
def two_lapack_calls(a, b):
    return jax.vmap(jnp.linalg.solve)(a, b), jax.vmap(jnp.linalg.inv)(a), jax.vmap(
        jax.scipy.linalg.expm)(a * 1e-2)

key = jax.random.PRNGKey(0)
a = jax.random.normal(key, (64, 6, 6)) + 6 * jnp.eye(6)
b = jax.random.normal(key, (64, 6))
for _ in range(5):
    x, inv, e = jax.block_until_ready(two_lapack_calls(a, b))
print("ok", float(jnp.abs(jnp.einsum("bij,bj->bi", a, x) - b).max()))
"""


def _run(env):
    # on every CPU: the deadlock needed XLA's threads running side by side
    return subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                          text=True, timeout=120, preexec_fn=on_all_cpus)


@pytest.mark.slow
def test_import_seajax_sets_flag_and_batched_lapack_calls_finish():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    try:
        out = _run(env)
    except subprocess.TimeoutExpired:
        pytest.fail("batched LAPACK calls side by side hung: the XLA scheduler flag is not set")
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("ok")
    assert float(out.stdout.split()[1]) < 1e-10


def test_user_choice_of_the_flag_is_respected():
    from seajax._xla import ensure_safe_xla_flags

    old = os.environ.get("XLA_FLAGS")
    try:
        os.environ["XLA_FLAGS"] = "--xla_cpu_enable_concurrency_optimized_scheduler=true"
        assert ensure_safe_xla_flags() is True
        assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_concurrency_optimized_scheduler=true"
    finally:
        if old is None:
            os.environ.pop("XLA_FLAGS", None)
        else:
            os.environ["XLA_FLAGS"] = old


def test_warns_when_backend_already_started():
    from seajax._xla import ensure_safe_xla_flags

    old = os.environ.get("XLA_FLAGS")
    try:
        os.environ["XLA_FLAGS"] = ""
        import jax.numpy as jnp

        jnp.zeros(1).block_until_ready()  # the backend is running in this process
        with pytest.warns(RuntimeWarning, match="started before `import seajax`"):
            assert ensure_safe_xla_flags() is False
    finally:
        if old is None:
            os.environ.pop("XLA_FLAGS", None)
        else:
            os.environ["XLA_FLAGS"] = old


MAPS_SCRIPT = r"""
import seajax, jax, jax.numpy as jnp
from seajax._xla import _map_counts, release_compiled_code

fns = []
for i in range(40):  # forty distinct programs of a dozen matrix products each
    def f(x, i=i):
        for k in range(12):
            x = jnp.sin(x) * i + jnp.cos(x * k) @ x
        return x
    fns.append(jax.jit(f))
    fns[-1](jnp.ones((3, 3))).block_until_ready()
held = _map_counts()[0]
assert not release_compiled_code(fraction=1.0)  # far below the cap: nothing happens
assert _map_counts()[0] >= held - 10
assert release_compiled_code(fraction=0.0)
freed = _map_counts()[0]
again = float(fns[0](jnp.ones((3, 3)))[0, 0])  # recompiles, same answer
print(held, freed, again == float(jax.jit(fns[0].__wrapped__)(jnp.ones((3, 3)))[0, 0]))
"""


@pytest.mark.skipif(_map_counts() is None, reason="needs Linux's /proc")
@pytest.mark.slow
def test_release_compiled_code_frees_the_mappings_of_compiled_programs():
    # compiled programs each hold memory mappings until JAX's caches drop them; a process
    # that keeps thousands reaches `vm.max_map_count` and crashes inside XLA's compiler
    out = subprocess.run(
        [sys.executable, "-c", MAPS_SCRIPT], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    held, freed, same = out.stdout.split()
    assert int(held) - int(freed) > 1000, (held, freed)  # the programs' mappings went
    assert same == "True"


def test_fast_compile_flag_only_where_wanted_and_known():
    from seajax._xla import FAST_COMPILE_FLAG, fast_compile_wanted

    name = FAST_COMPILE_FLAG.split("=")[0]
    on = {"SEAJAX_FAST_COMPILE": "1"}
    assert not fast_compile_wanted({}, "0.10.2")  # off by default
    assert not fast_compile_wanted({"SEAJAX_FAST_COMPILE": "0"}, "0.10.2")
    assert fast_compile_wanted(on, "0.10.2")
    assert not fast_compile_wanted({**on, "XLA_FLAGS": f"{name}=true"}, "0.10.2")  # user's
    # XLA aborts on a flag it does not know: none for a jaxlib it was not measured on
    assert not fast_compile_wanted(on, "0.11.0")
    assert not fast_compile_wanted(on, "0.4.30")
    # a default of the caller's (the command line's), which the variable overrides
    assert fast_compile_wanted({}, "0.10.2", default=True)
    assert not fast_compile_wanted({"SEAJAX_FAST_COMPILE": "0"}, "0.10.2", default=True)
    assert not fast_compile_wanted({}, "0.11.0", default=True)


@pytest.mark.parametrize("which", ["fast_compile", "serial_dots"])
def test_an_optional_flag_is_not_added_once_the_backend_runs(monkeypatch, which):
    import jax.numpy as jnp

    from seajax import _xla

    jnp.zeros(1).block_until_ready()  # the backend is running in this process
    monkeypatch.setenv("XLA_FLAGS", "")
    if which == "fast_compile":
        monkeypatch.setenv("SEAJAX_FAST_COMPILE", "1")
        flag, added = _xla.FAST_COMPILE_FLAG, _xla.ensure_fast_compile_flags(default=True)
    else:
        monkeypatch.delenv("SEAJAX_SERIAL_DOTS", raising=False)
        flag, added = _xla.SERIAL_DOTS_FLAG, _xla.ensure_serial_dots_flag()
    assert added is False
    assert flag not in os.environ["XLA_FLAGS"]


def test_serial_dots_flag_by_default_where_known():
    from seajax._xla import SERIAL_DOTS_FLAG, serial_dots_wanted

    name = SERIAL_DOTS_FLAG.split("=")[0]
    assert serial_dots_wanted({}, "0.10.2")  # on by default
    for off in ("0", "off", "no"):
        assert not serial_dots_wanted({"SEAJAX_SERIAL_DOTS": off}, "0.10.2")
    assert serial_dots_wanted({"SEAJAX_SERIAL_DOTS": "1"}, "0.10.2")
    assert not serial_dots_wanted({"XLA_FLAGS": f"{name}=true"}, "0.10.2")  # the user's
    assert not serial_dots_wanted({}, "0.11.0")  # XLA aborts on a flag it does not know


def test_the_command_line_compiles_fast_for_its_compile_bound_commands():
    from seajax.cli import _compile_bound, build_parser

    parse = build_parser().parse_args
    assert _compile_bound(parse(["tune", "--preset", "paper"]))
    assert _compile_bound(parse(["sweep", "--preset", "paper", "--swarms", "2"]))
    assert not _compile_bound(parse(["tune", "--preset", "paper", "--plant", "stepper"]))
    assert not _compile_bound(parse(["tune", "--model", "m.npz"]))
    assert not _compile_bound(parse(["reproduce", "--quick"]))


AGREE_SCRIPT = r"""
import os, sys
import seajax
import equinox as eqx, jax, jax.numpy as jnp, jax.random as jr, numpy as np
jax.config.update("jax_enable_x64", True)
print(seajax._xla.FAST_COMPILE_FLAG in os.environ["XLA_FLAGS"],
      seajax._xla.SERIAL_DOTS_FLAG in os.environ["XLA_FLAGS"])
task = seajax.pso_lqr_task(); lo, hi = task.bounds
P = jr.uniform(jr.PRNGKey(3), (32, lo.shape[0]), minval=lo, maxval=hi)
f = eqx.filter_jit(lambda t, P: t.fitness_batch(P))(task, P)
A = jnp.array([[0.0, 1.0], [-1.0, -0.1]]); B = jnp.array([[0.0], [1.0]])
K = seajax.lqr(A, B, jnp.eye(2), jnp.eye(1)).K
np.save(sys.argv[1], np.concatenate([np.asarray(f), np.asarray(K).ravel()]))
"""


@pytest.mark.slow
@pytest.mark.xla_default  # its subprocesses compare against XLA's default
def test_seajax_flags_and_xla_default_agree(tmp_path):
    """The older fusion emitters (`SEAJAX_FAST_COMPILE=1`), seajax's default (products on
    one thread) and XLA's own default give the same PSO fitness and LQR gain to rounding;
    on a jaxlib not known to have a flag, asking for it passes nothing to XLA (which would
    abort)."""
    import numpy as np

    from seajax._xla import fast_compile_wanted, serial_dots_wanted

    fast_known = fast_compile_wanted({"SEAJAX_FAST_COMPILE": "1"})
    serial_known = serial_dots_wanted({})
    ours = ("XLA_FLAGS", "SEAJAX_FAST_COMPILE", "SEAJAX_SERIAL_DOTS")
    base = {k: v for k, v in os.environ.items() if k not in ours}
    # the suite's shared cache, if any (JAX keys a program by the flags it was compiled
    # with: each configuration compiles its own; the first, the suite's own flags at
    # XLA's default level, is then loaded by the next test instead of compiled again)
    base["SEAJAX_CACHE_DIR"] = "off"  # never the per-user folder
    runs = {"fast": ({"SEAJAX_FAST_COMPILE": "1"}, (fast_known, serial_known)),
            "seajax": ({}, (False, serial_known)),
            "xla": ({"SEAJAX_SERIAL_DOTS": "0"}, (False, False))}  # fmt: skip
    outs = {}
    for name, (extra, flags) in runs.items():
        path = tmp_path / f"{name}.npy"
        out = subprocess.run([sys.executable, "-c", AGREE_SCRIPT, str(path)],
                             env={**base, **extra}, capture_output=True, text=True, timeout=300,
                             preexec_fn=on_all_cpus)  # XLA's default: products on every CPU
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.split()[:2] == [str(f) for f in flags], (name, out.stdout)
        outs[name] = np.load(path)
    default = outs["xla"]
    finite = np.isfinite(default)
    assert finite.sum() > 10
    for name in ("fast", "seajax"):
        assert np.array_equal(np.isfinite(outs[name]), finite), name
        np.testing.assert_allclose(outs[name][finite], default[finite], rtol=1e-9, atol=0,
                                   err_msg=name)


@pytest.mark.slow
def test_reduced_optimisation_of_the_suite_and_xla_default_agree():
    """The test suite compiles with `jax_disable_most_optimizations` (tests/conftest.py):
    its programs give XLA's default results to rounding, for the PSO fitness (Riccati
    solver and exact cost), an LQR gain and a saturated diffrax closed loop."""
    import equinox as eqx
    import jax.numpy as jnp
    import jax.random as jr
    import numpy as np

    import seajax
    from tests.helpers import most_optimizations_disabled

    task = seajax.pso_lqr_task()
    lo, hi = task.bounds
    P = jr.uniform(jr.PRNGKey(3), (32, lo.shape[0]), minval=lo, maxval=hi)
    p = seajax.SEAParams()
    sc = seajax.Scenario(seajax.StepReference(0.02), (seajax.ForearmLoad(duration=0.3),))
    ts = jnp.linspace(0.0, 0.3, 301)

    def results():
        f = eqx.filter_jit(lambda t, P: t.fitness_batch(P))(task, P)
        ctrl = seajax.sea_lqr(p, jnp.eye(5), jnp.array([[1e-6]]))
        y = seajax.closed_loop(p, ctrl, sc, ts, force_limit=12.0).y
        return [np.asarray(a) for a in (f, ctrl.K, y)]

    with most_optimizations_disabled(True):
        reduced = results()
    with most_optimizations_disabled(False):
        default = results()
    f_r, f_d = reduced[0], default[0]
    assert np.array_equal(np.isfinite(f_r), np.isfinite(f_d)) and np.isfinite(f_d).sum() > 10
    ok = np.isfinite(f_d)
    np.testing.assert_allclose(f_r[ok], f_d[ok], rtol=1e-9, atol=0)
    np.testing.assert_allclose(reduced[1], default[1], rtol=1e-9, atol=0)
    # the adaptive closed loop to its solver's tolerance (`closed_loop`'s rtol 1e-8): its
    # step controller accepts or rejects steps on error estimates that rounding moves
    # (measured: 7.9e-10 of a peak 0.39 with XLA's products on one thread)
    scale = np.max(np.abs(default[2]))
    np.testing.assert_allclose(reduced[2], default[2], rtol=0, atol=1e-8 * scale)
