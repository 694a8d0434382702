"""Many swarms over processes (`seajax sweep`, `seajax._tune.distributed.sweep_swarms`):
seed order, resume from checkpoints, and two local jax.distributed processes (gloo on
loopback) equal to one process bit for bit, also after one of them is killed."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import jax.random as jr
import numpy as np
import pytest

import seajax
from seajax import cli
from seajax._tune.distributed import sweep_swarms
from seajax._tune.options import PSOOptions
from tests._cpus import on_all_cpus


@pytest.fixture(scope="module")
def task():
    return seajax.pso_lqr_task()


@pytest.mark.slow
def test_swarms_in_seed_order_equal_single_pso_runs_and_resume(task, tmp_path):
    opts = PSOOptions(n_particles=6, n_iters=15, vectorized=True)
    lo, hi = task.bounds
    seeds = [3, 0, 5, 1, 2]
    folder = tmp_path / "ck"
    res = sweep_swarms(task.fitness_batch, lo, hi, seeds=seeds, options=opts, swarm_batch=1,
                       chunk=2, checkpoint=folder)  # fmt: skip
    assert res.chunks == 3 and res.resumed == 0
    n_evals = 0
    for i, s in enumerate(seeds):  # swarm i is the PSO from PRNGKey(seeds[i])
        one = seajax.pso(task.fitness_batch, lo, hi, key=jr.PRNGKey(s), options=opts)
        np.testing.assert_array_equal(res.best_position[i], np.asarray(one.best_position))
        assert res.best_fitness[i] == float(one.best_fitness)
        n_evals += int(one.n_evaluations)
    assert res.n_evaluations == n_evals
    files = sorted((folder / "process-0-of-1").glob("chunk-*.npz"))
    assert [f.name for f in files] == ["chunk-00000.npz", "chunk-00001.npz", "chunk-00002.npz"]
    files[-1].unlink()  # as if killed during the last chunk
    again = sweep_swarms(task.fitness_batch, lo, hi, seeds=seeds, options=opts, swarm_batch=1,
                         chunk=2, checkpoint=folder)  # fmt: skip
    assert again.resumed == 2
    np.testing.assert_array_equal(again.best_fitness, res.best_fitness)
    np.testing.assert_array_equal(again.best_position, res.best_position)
    # another run in the same folder is refused, naming the field that differs
    with pytest.raises(ValueError, match="seeds"):
        sweep_swarms(task.fitness_batch, lo, hi, seeds=[0, 1, 2, 3, 4], options=opts,
                     swarm_batch=1, chunk=2, checkpoint=folder)  # fmt: skip
    with pytest.raises(ValueError, match="swarm_batch"):  # other groups, other programs
        sweep_swarms(task.fitness_batch, lo, hi, seeds=seeds, options=opts, swarm_batch=2,
                     chunk=2, checkpoint=folder)  # fmt: skip


def test_a_checkpoint_records_the_swarm_batch(task, tmp_path):
    """A resume with the default's swarm_batch (`min(50, len(seeds))`) given explicitly
    resumes; another value (other groups, other programs) is refused, naming it."""
    lo, hi = task.bounds
    opts = PSOOptions(n_particles=10, n_iters=2, vectorized=True)
    folder = tmp_path / "ck"
    seeds = range(9)
    sweep_swarms(task.fitness_batch, lo, hi, seeds=seeds, options=opts, chunk=9,
                 checkpoint=folder)  # fmt: skip
    again = sweep_swarms(task.fitness_batch, lo, hi, seeds=seeds, options=opts,
                         swarm_batch=9, chunk=9, checkpoint=folder)  # fmt: skip
    assert again.resumed == 1
    with pytest.raises(ValueError, match="swarm_batch"):
        sweep_swarms(task.fitness_batch, lo, hi, seeds=seeds, options=opts, swarm_batch=3,
                     chunk=9, checkpoint=folder)  # fmt: skip


@pytest.mark.slow
@pytest.mark.xla_default  # the repair-free and the full program, bit for bit
@pytest.mark.parametrize("parametrisation", ["paper", "log_diag"])
def test_a_cheap_first_run_with_a_fallback_equals_the_full_fitness(parametrisation):
    """The repair-free task first, a group of swarms with a failed evaluation again with
    the full task: the full task's sweep, bit for bit. In the paper's box no evaluation
    fails; in the log-diagonal box some do (the repair-free fitness scores them +inf)."""
    cheap = seajax.pso_lqr_task(parametrisation=parametrisation, linsolve="sweep")
    full = seajax.pso_lqr_task(parametrisation=parametrisation)
    opts = PSOOptions(n_particles=20, n_iters=10, vectorized=True)
    lo, hi = full.bounds
    seeds = [0, 1, 2, 3]
    ref = sweep_swarms(full.fitness_batch, lo, hi, seeds=seeds, options=opts, swarm_batch=2)
    res = sweep_swarms(cheap.fitness_batch, lo, hi, seeds=seeds, options=opts, swarm_batch=2,
                       fallback=full.fitness_batch)  # fmt: skip
    np.testing.assert_array_equal(res.best_fitness, ref.best_fitness)
    np.testing.assert_array_equal(res.best_position, ref.best_position)
    assert res.n_evaluations == ref.n_evaluations and ref.fallback_batches == 0
    assert (res.fallback_batches > 0) == (parametrisation == "log_diag"), res.fallback_batches
    if parametrisation == "log_diag":  # without the fallback the failures show
        alone = sweep_swarms(cheap.fitness_batch, lo, hi, seeds=seeds, options=opts,
                             swarm_batch=2)  # fmt: skip
        assert not np.array_equal(alone.best_fitness, ref.best_fitness)


@pytest.mark.parametrize("argv, fragment", [
    (["--swarms", "0"], "--swarms must be >= 1"),
    (["--swarms", "2", "--chunk", "0"], "--chunk must be >= 1"),
    (["--swarms", "2", "--processes", "2", "--process-id", "0"], "--processes starts the"),
    (["--swarms", "2", "--iters", "0"], "--iters must be >= 1"),
])  # fmt: skip
def test_sweep_option_errors(argv, fragment, capsys):
    assert cli.main(["sweep", "--preset", "paper", *argv]) == 2
    assert fragment in capsys.readouterr().err


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sweep(*args, **kw):
    cmd = [sys.executable, "-m", "seajax.cli", "sweep", "--preset", "paper", *map(str, args)]
    # on every CPU: the processes of a sweep run side by side
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=on_all_cpus, **kw)


@pytest.mark.slow
@pytest.mark.xla_default  # one process and two, bit for bit; commands as users run them
@pytest.mark.timeout(300)
def test_two_processes_equal_one_and_resume_after_a_kill(tmp_path):
    """At XLA's default optimisation the commands' PSO runs about 5x faster than at the
    suite's reduced level (tests/conftest.py) and compiles once for all six processes
    (the suite's shared cache): the test takes a quarter less time (DESIGN.md, "The test
    suite's time"). A process computes one group of two swarms per chunk (about 0.7 s at
    3,000 iterations here): after its first chunk process 1 has two chunks' time, about
    1.4 s, in which it must be killed."""
    # 12 swarms in 3 chunks of 4, two swarms folded into one fitness batch per call
    common = ["--swarms", 12, "--iters", 3000, "--chunk", 4, "--swarm-batch", 2]
    ref = _sweep(*common, "--json", tmp_path / "one.json")
    assert ref.wait(timeout=200) == 0, ref.stderr.read()
    one = json.loads((tmp_path / "one.json").read_text())

    # a cluster-style start (what every node of a job runs), then process 1 killed hard
    ck = tmp_path / "ck"
    addr = f"127.0.0.1:{_free_port()}"
    procs = [_sweep(*common, "--json", tmp_path / "two.json", "--checkpoint", ck,
                    "--coordinator", addr, "--num-processes", 2, "--process-id", i)
             for i in range(2)]  # fmt: skip
    first = [ck / f"process-{i}-of-2" / "chunk-00000.npz" for i in range(2)]
    t0 = time.monotonic()
    while not all(f.exists() for f in first) and time.monotonic() - t0 < 200:
        assert procs[1].poll() is None, procs[1].stderr.read()
        time.sleep(0.01)
    os.kill(procs[1].pid, signal.SIGKILL)
    procs[0].kill()  # what `--processes` does when one of its processes dies
    for p in procs:
        p.wait(timeout=60)
    assert not (tmp_path / "two.json").exists()
    written = sorted(p.name for p in (ck / "process-1-of-2").glob("chunk-*.npz"))
    assert written and len(written) < 3, written  # killed mid-way

    # the same sweep again, started by --processes: resumes, and equals one process
    again = _sweep(*common, "--json", tmp_path / "two.json", "--checkpoint", ck,
                   "--processes", 2)  # fmt: skip
    out, err = again.communicate(timeout=200)
    assert again.returncode == 0, err
    two = json.loads((tmp_path / "two.json").read_text())
    assert two["n_processes"] == 2 and two["resumed_chunks"] >= 1, two
    assert two["best_fitness"] == one["best_fitness"]  # bit for bit (JSON floats round-trip)
    assert two["best_position"] == one["best_position"]
    assert two["seeds"] == list(range(12)) and two["evaluations"] == one["evaluations"]
    assert "chunks read back" in out
    assert not ck.exists()  # removed after the complete run (the results are in the JSON)


def test_importing_seajax_starts_no_jax_backend():
    # jax.distributed.initialize must run before the backend starts: importing seajax
    # (or its command line) must not start it
    code = ("import seajax, seajax.cli, seajax.ident, seajax._tune.distributed\n"
            "import jax._src.xla_bridge as xb\n"
            "assert not xb._backends, list(xb._backends)\n")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
