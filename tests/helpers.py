"""Comparisons for the test suite, with the tolerance always stated.

Every numerical assertion names its tolerance: `rtol` and `atol` are keyword-only and have
no defaults, so a reader sees how close "close" is, and a loosened tolerance shows in the
diff. Use these instead of bare `np.allclose` / `jnp.allclose`.
"""

from __future__ import annotations

import contextlib

import jax
import numpy as np

__all__ = ["assert_close", "assert_rel_close", "assert_trees_equal", "rel_error",
           "most_optimizations_disabled"]


@contextlib.contextmanager
def most_optimizations_disabled(disabled: bool):
    """Inside, programs compile with JAX's `jax_disable_most_optimizations` set to
    `disabled` (tests/conftest.py); JAX's compiled programs are dropped on entry, since
    its in-memory caches are not keyed by the setting, and the setting is restored on
    exit."""
    before = jax.config.values["jax_disable_most_optimizations"]
    jax.clear_caches()
    jax.config.update("jax_disable_most_optimizations", disabled)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", before)


def rel_error(actual, desired) -> float:
    """max |actual - desired| / max |desired| (the norm-wise relative error)."""
    a, d = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    scale = np.max(np.abs(d)) if d.size else 0.0
    return float(np.max(np.abs(a - d)) / scale) if scale > 0 else float(np.max(np.abs(a - d)))


def assert_close(actual, desired, *, rtol: float, atol: float, what: str = "") -> None:
    """Element-wise `|actual - desired| <= atol + rtol |desired|` (numpy's rule), shapes equal.

    Fails with the worst element and both errors in the message.
    """
    a, d = np.asarray(actual), np.asarray(desired)
    assert a.shape == d.shape, f"{what}: shape {a.shape} != {d.shape}"
    assert np.all(np.isfinite(a) == np.isfinite(d)), f"{what}: non-finite entries differ"
    np.testing.assert_allclose(a, d, rtol=rtol, atol=atol, err_msg=what)


def assert_rel_close(actual, desired, *, rtol: float, what: str = "") -> None:
    """Norm-wise: `rel_error(actual, desired) <= rtol` (for matrices whose small entries are
    only meaningful relative to the largest)."""
    err = rel_error(actual, desired)
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"


def assert_trees_equal(a, b, what: str = "") -> None:
    """Bit-for-bit equality of two pytrees of arrays (same structure, shapes, dtypes, bits)."""
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb, f"{what}: tree structures differ: {ta} != {tb}"
    for i, (x, y) in enumerate(zip(la, lb)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, f"{what}: leaf {i} dtype/shape"
        assert np.array_equal(x, y, equal_nan=True), f"{what}: leaf {i} differs"
