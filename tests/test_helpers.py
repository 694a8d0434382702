"""The comparison helpers fail when they should (a helper that cannot fail tests nothing)."""

import numpy as np
import pytest
from helpers import assert_close, assert_rel_close, assert_trees_equal, rel_error


def test_assert_close_needs_explicit_tolerances():
    with pytest.raises(TypeError):
        assert_close(1.0, 1.0)  # no default tolerance


def test_assert_close_passes_and_fails():
    assert_close([1.0, 2.0], [1.0, 2.0 + 1e-13], rtol=1e-12, atol=0.0)
    with pytest.raises(AssertionError):
        assert_close([1.0, 2.0], [1.0, 2.0 + 1e-9], rtol=1e-12, atol=0.0)
    with pytest.raises(AssertionError):
        assert_close([1.0, np.nan], [1.0, 2.0], rtol=1.0, atol=1.0)
    with pytest.raises(AssertionError):
        assert_close(np.ones(2), np.ones(3), rtol=1.0, atol=1.0)


def test_rel_close_is_normwise():
    big = np.array([1e6, 1e-6])
    assert rel_error(big + [0, 1e-6], big) == pytest.approx(1e-12)
    assert_rel_close(big + [0, 1e-6], big, rtol=1e-11)
    with pytest.raises(AssertionError):
        assert_rel_close(big + [1.0, 0], big, rtol=1e-7)


def test_trees_equal_is_bitwise():
    a = {"x": np.array([1.0, np.nan]), "y": (np.int32(3),)}
    assert_trees_equal(a, {"x": np.array([1.0, np.nan]), "y": (np.int32(3),)})
    with pytest.raises(AssertionError):
        assert_trees_equal(a, {"x": np.array([1.0, np.nextafter(np.nan, 1)]), "y": (np.int64(3),)})
    with pytest.raises(AssertionError):
        assert_trees_equal(a, {"x": np.array([1.0 + 2**-52, np.nan]), "y": (np.int32(3),)})


def test_each_worker_gets_an_equal_share_of_the_cpus_or_none():
    from tests._cpus import worker_cpus

    assert [worker_cpus(f"gw{i}", 2, [0, 1]) for i in range(2)] == [[0], [1]]
    assert [worker_cpus(f"gw{i}", 2, [0, 1, 2, 3]) for i in range(2)] == [[0, 1], [2, 3]]
    assert [worker_cpus(f"gw{i}", 2, [4, 5, 6]) for i in range(2)] == [[4], [5, 6]]
    assert worker_cpus("gw0", 2, [0]) is None  # fewer CPUs than workers
    assert worker_cpus("gw0", 1, [0, 1]) is None  # one worker
    assert worker_cpus("main", 2, [0, 1]) is None  # not an xdist worker
    assert worker_cpus("gw1", 2, [0, 1], pin=" Off ") is None  # SEAJAX_TESTS_PIN=0
    assert worker_cpus("gw1", 2, [0, 1], pin="1") == [1]


def test_on_all_cpus_gives_a_child_every_cpu_its_pinned_parent_had():
    # a pinned parent (a child of this test, on its first CPU) starts one grandchild as
    # it is and one through `on_all_cpus`
    import os
    import subprocess
    import sys
    from pathlib import Path

    every = sorted(os.sched_getaffinity(0))
    code = f"""
import os, subprocess, sys
from tests import _cpus
_cpus._ALL_CPUS = frozenset({every!r})
os.sched_setaffinity(0, {{{every[0]}}})
child = [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"]
for fn in (None, _cpus.on_all_cpus):
    print(subprocess.run(child, capture_output=True, text=True, check=True,
                         preexec_fn=fn).stdout.strip())
"""
    root = str(Path(__file__).resolve().parents[1])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=root).stdout.split("\n")
    assert out[:2] == [str(every[:1]), str(every)], out
    # and this process, if it is a pinned xdist worker, holds just its share
    from tests._cpus import _ALL_CPUS, worker_cpus

    if _ALL_CPUS:
        share = worker_cpus(os.environ["PYTEST_XDIST_WORKER"],
                            int(os.environ["PYTEST_XDIST_WORKER_COUNT"]), sorted(_ALL_CPUS))
        assert sorted(os.sched_getaffinity(0)) == share
