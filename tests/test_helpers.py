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


def test_each_worker_has_its_own_cpus_and_on_all_cpus_gives_a_child_every_cpu():
    # tests/conftest.py pins each xdist worker to its share of the CPUs
    import os
    import subprocess
    import sys

    from helpers import on_all_cpus

    every = os.environ.get("SEAJAX_TESTS_ALL_CPUS")
    if not every:
        pytest.skip("not pinned: one process, no CPU affinity, or fewer CPUs than workers")
    every = sorted(int(c) for c in every.split(","))
    n = int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    mine = sorted(os.sched_getaffinity(0))
    assert set(mine) < set(every) and len(every) // n <= len(mine) <= -(-len(every) // n)
    code = "import os; print(sorted(os.sched_getaffinity(0)))"
    child = [sys.executable, "-c", code]
    inherited = subprocess.run(child, capture_output=True, text=True, check=True)
    assert inherited.stdout.strip() == str(mine)
    freed = subprocess.run(child, capture_output=True, text=True, check=True,
                           preexec_fn=on_all_cpus)
    assert freed.stdout.strip() == str(every)
