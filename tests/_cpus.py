"""The test workers' CPUs: each xdist worker on a share of its own (tests/conftest.py).

A test process is single-threaded most of the time (tracing, XLA's compiler), but XLA's
CPU runtime and Eigen size their thread pools to the CPUs a process may use, and their
extra threads took turns with the other worker's main thread: two test processes side by
side on 2 cores, each free to use both, finished about 9 % later than each pinned to a
core of its own (whole runs: within their spread; DESIGN.md, "The test suite's time").
A worker's subprocesses (notebooks, command lines) inherit its share; a test whose
subject is concurrency starts its subprocesses with `preexec_fn=on_all_cpus`.

No JAX here: `tests/conftest.py` pins the worker before it imports JAX.
"""

from __future__ import annotations

import os

_OFF = ("0", "false", "no", "off")
_ALL_CPUS: frozenset[int] = frozenset()  # the worker's CPUs before pinning (none: not pinned)


def worker_cpus(worker: str, count: int, cpus: list[int], pin: str = "1") -> list[int] | None:
    """The CPUs of xdist worker `worker` (`"gw0"`, `"gw1"`, ...) of `count`, from the
    sorted `cpus` the process may use: an equal contiguous share each. `None` (leave the
    process on all of them) outside xdist, for a single worker, with fewer CPUs than
    workers, or where `pin` (`SEAJAX_TESTS_PIN`) is off."""
    if not worker.startswith("gw") or count < 2 or len(cpus) < count:
        return None
    if pin.strip().lower() in _OFF:
        return None
    i = int(worker[2:]) % count
    return cpus[i * len(cpus) // count : (i + 1) * len(cpus) // count]


def pin_this_worker() -> None:
    """Pin this process to `worker_cpus` of its xdist worker, where the platform has CPU
    affinity; remember every CPU it had for `on_all_cpus`."""
    global _ALL_CPUS
    if not hasattr(os, "sched_setaffinity"):
        return
    cpus = sorted(os.sched_getaffinity(0))
    share = worker_cpus(os.environ.get("PYTEST_XDIST_WORKER", ""),
                        int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0), cpus,
                        os.environ.get("SEAJAX_TESTS_PIN", "1"))  # fmt: skip
    if share is not None:
        _ALL_CPUS = frozenset(cpus)
        os.sched_setaffinity(0, share)


def on_all_cpus() -> None:
    """For `subprocess`'s `preexec_fn`: the child may use every CPU the worker had before
    it was pinned, not only its share. For tests whose subject is concurrency: processes
    that run side by side, or XLA's threads scheduling calls at the same time. It makes
    one system call and takes no lock, as code between `fork` and `exec` must."""
    if _ALL_CPUS:
        os.sched_setaffinity(0, _ALL_CPUS)
