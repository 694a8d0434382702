"""`seajax._jit.compiled_outside_jit`: one compiled program outside a trace, inline inside."""

import jax
import jax.numpy as jnp
import numpy as np

from seajax._jit import compiled_outside_jit


def _nested_jits(jaxpr) -> list:
    return [e for e in jaxpr.jaxpr.eqns if e.primitive.name in ("jit", "pjit")]


def test_compiled_outside_a_trace_inline_inside_one():
    traces = []

    @compiled_outside_jit(static_argnames="k")
    def f(x, k):
        traces.append(k)
        return jnp.sin(x) * k

    x = jnp.arange(3.0)
    np.testing.assert_array_equal(f(x, k=2), np.sin(np.arange(3.0)) * 2)
    f(x + 1, k=2)
    assert traces == [2]  # traced once: the second call ran the compiled program
    f(x, k=3)
    assert traces == [2, 3]  # a static argument is part of the program
    outer = jax.make_jaxpr(lambda x: f(x, k=2))(x)
    assert not _nested_jits(outer), outer  # inside a trace: no nested program
    assert [e.primitive.name for e in outer.jaxpr.eqns] == ["sin", "mul"]
    g = jax.grad(lambda x: jnp.sum(f(x, k=2)))(x)
    np.testing.assert_allclose(g, 2 * np.cos(np.arange(3.0)), rtol=1e-15)
    assert f.__name__ == "f"


def test_the_filter_form_keeps_non_array_leaves_static():
    traces = []

    @compiled_outside_jit(filter=True)
    def h(x, opts):
        traces.append(opts["mode"])
        return x * 2 if opts["mode"] == "double" else x

    x = jnp.ones(2)
    np.testing.assert_array_equal(h(x, {"mode": "double"}), [2.0, 2.0])
    np.testing.assert_array_equal(h(x, {"mode": "double"}), [2.0, 2.0])
    np.testing.assert_array_equal(h(x, {"mode": "same"}), [1.0, 1.0])
    assert traces == ["double", "same"]
    batched = jax.vmap(lambda v: h(v, {"mode": "double"}))(jnp.ones((3, 2)))
    np.testing.assert_array_equal(batched, np.full((3, 2), 2.0))
    assert traces == ["double", "same", "double"]  # under vmap: traced inline
