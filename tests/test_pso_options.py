"""`PSOOptions`: one options object, taken by every PSO entry point, with the same numbers.

Every field of `PSOOptions` has a variant below (a test fails when a field is added
without one). For each variant, every driver (`pso_run` from `pso_init`, the ask/tell loop,
`pso_resumable` interrupted and resumed, `pso_sweep`) gives `pso`'s result bit for bit, so
no entry point can lack or ignore an option again.
"""

import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax
import pytest

import seajax
from seajax._tune.options import FIELDS
from seajax._tune.swarm import evaluate_swarm

pytestmark = pytest.mark.slow  # the full suite runs these; the fast tier skips them

LO, HI = -jnp.ones(2), jnp.ones(2)
K = jr.PRNGKey(5)
A = jnp.array([0.3, -0.2])  # `args`, used in every run
INIT = jr.uniform(jr.PRNGKey(9), (4, 2), LO.dtype, LO, HI)
BASE = dict(n_particles=4, n_iters=12)


def fit(x, a):  # one point -> scalar, or (with vectorized=True) the swarm -> (n_particles,)
    return jnp.sum((x - a) ** 2, axis=-1)


VARIANTS = {  # one non-default value for every field of PSOOptions
    "n_particles": dict(n_particles=5),
    "n_iters": dict(n_iters=9),
    "w": dict(w=0.4),
    "c1": dict(c1=0.9),
    "c2": dict(c2=2.0),
    "w_schedule": dict(w_schedule=optax.linear_schedule(0.9, 0.3, 12)),
    "bounds": dict(bounds="reflect", w=1.5, c1=2.5, c2=2.5),
    "velocity_clamp": dict(velocity_clamp=(-0.05, 0.05)),
    "tol": dict(tol=0.05),
    "patience": dict(tol=0.05, patience=3),
    "init_position": dict(init_position=INIT),
    "vectorized": dict(vectorized=True),
    "batch_size": dict(batch_size=3),
}
SAME_NUMBERS = {"vectorized", "batch_size"}  # change how the swarm is evaluated, not the numbers


def _leaves(tree):
    out = []
    for leaf in jax.tree_util.tree_leaves(tree):
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jr.key_data(leaf)
        out.append(np.asarray(leaf))
    return out


def assert_bitwise(a, b):
    la, lb = _leaves(a), _leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


def _options(name):
    return seajax.PSOOptions(**{**BASE, **VARIANTS[name]})


def test_every_field_has_a_variant():
    assert set(VARIANTS) == set(FIELDS)


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_every_entry_point_takes_the_option_and_gives_pso_result(name, tmp_path):
    opts = _options(name)
    kw = {**BASE, **VARIANTS[name]}
    ref = seajax.pso(fit, LO, HI, key=K, args=A, options=opts)
    # keywords build the same options object
    assert_bitwise(seajax.pso(fit, LO, HI, key=K, args=A, **kw), ref)
    # the option takes effect (the equalities below are not vacuous)
    default = seajax.pso(fit, LO, HI, key=K, args=A, **BASE)
    if name not in SAME_NUMBERS:
        assert not all(
            x.shape == y.shape and np.array_equal(x, y)
            for x, y in zip(_leaves(ref), _leaves(default))
        )
    # pso_init + pso_run, and the ask/tell loop (no early stop there: tell has no loop)
    state = seajax.pso_init(LO, HI, key=K, **kw)
    run_state, history, n_done = seajax.pso_run(fit, state, opts.n_iters, args=A, **kw)
    assert_bitwise((run_state, history, n_done), (ref.state, ref.history, ref.n_iterations))
    if opts.tol is None:
        s = seajax.pso_init(LO, HI, key=K, options=opts)

        @jax.jit  # one compiled step, evaluated as pso evaluates (chunks, vectorized)
        def step(s):
            X = seajax.pso_ask(s)
            f = evaluate_swarm(fit, X, A, vectorized=opts.vectorized, batch_size=opts.batch_size)
            return seajax.pso_tell(s, f, options=opts)

        for _ in range(opts.n_iters):
            s = step(s)
        assert_bitwise(s, ref.state)
    # pso_resumable, interrupted after 5 iterations and resumed in other chunks
    ck = tmp_path / "run.npz"
    part = seajax.pso_resumable(fit, LO, HI, key=K, args=A, checkpoint=ck, chunk=2,
                                stop_after=5, **kw)  # fmt: skip
    assert int(part.n_iterations) == min(5, int(ref.n_iterations))
    done = seajax.pso_resumable(fit, LO, HI, key=K, args=A, checkpoint=ck, chunk=3, options=opts)
    assert_bitwise(done, ref)
    assert_bitwise(seajax.pso_resumable(fit, LO, HI, key=K, args=A, **kw), ref)
    # pso_sweep: seed i is pso with key split(key, n)[i]
    sweep = seajax.pso_sweep(fit, LO, HI, key=K, n_seeds=2, args=A, **kw)
    for i, k in enumerate(jr.split(K, 2)):
        one = seajax.pso(fit, LO, HI, key=k, args=A, options=opts)
        assert_bitwise(jax.tree_util.tree_map(lambda x, i=i: x[i], sweep), one)


def test_keywords_beside_options_replace_its_fields():
    opts = seajax.PSOOptions(n_particles=4, n_iters=5, w=0.5)
    a = seajax.pso(fit, LO, HI, key=K, args=A, options=opts, w=0.9, bounds="clip")
    b = seajax.pso(fit, LO, HI, key=K, args=A, n_particles=4, n_iters=5, w=0.9, bounds="clip")
    assert_bitwise(a, b)
    assert opts.w == 0.5  # the object given is not changed
    assert dataclasses.replace(opts, w=0.9) == seajax.PSOOptions(n_particles=4, n_iters=5, w=0.9)


def test_early_stop_resumed_equals_pso(tmp_path):
    opts = seajax.PSOOptions(n_particles=4, n_iters=40, tol=0.05, patience=2)
    ref = seajax.pso(fit, LO, HI, key=K, args=A, options=opts)
    assert bool(ref.stopped_early) and int(ref.n_iterations) < 40
    ck = tmp_path / "run.npz"
    seen = []
    for _ in range(3):  # interrupted twice, then finished; resuming a stopped run is a no-op
        r = seajax.pso_resumable(fit, LO, HI, key=K, args=A, options=opts, checkpoint=ck,
                                 chunk=1, stop_after=int(ref.n_iterations) - 1,
                                 progress=lambda d, b: seen.append(d))  # fmt: skip
    assert not bool(r.stopped_early)
    for _ in range(2):
        r = seajax.pso_resumable(fit, LO, HI, key=K, args=A, options=opts, checkpoint=ck, chunk=4)
        assert_bitwise(r, ref)
    assert seen == list(range(1, int(ref.n_iterations)))


def test_the_run_record_is_the_options_fields(tmp_path):
    ck = tmp_path / "run.npz"
    sched = optax.linear_schedule(0.9, 0.4, 4)
    opts = seajax.PSOOptions(n_particles=4, n_iters=4, w_schedule=sched, init_position=INIT,
                             batch_size=2)  # fmt: skip
    seajax.pso_resumable(fit, LO, HI, key=K, args=A, options=opts, checkpoint=ck)
    with np.load(ck, allow_pickle=False) as z:
        record = json.loads(z["run"].tobytes().decode())
    box = {"kind", "format", "key", "n_dims", "dtype", "lower", "upper"}
    assert set(record) - box == set(FIELDS) - {"batch_size"}
    values = [0.9, 0.775, 0.65, 0.525]  # optax computes the schedule in float32
    np.testing.assert_allclose(record["w_schedule"], values, rtol=1e-7)
    assert record["init_position"] == np.asarray(INIT).tolist()
    # batch_size is not part of the run: it may change on resume
    seajax.pso_resumable(fit, LO, HI, key=K, args=A, options=opts, checkpoint=ck, batch_size=3)
    assert opts.run_record()["w_schedule"].shape == (4,)


def test_option_errors_name_the_entry_point_and_the_field():
    state = seajax.pso_init(LO, HI, key=K, n_particles=4)
    with pytest.raises(TypeError, match=r"pso_sweep\(\) got unexpected keyword argument\(s\) "
                                        r"\['n_particle'\]"):  # fmt: skip
        seajax.pso_sweep(fit, LO, HI, key=K, n_seeds=2, n_particle=4)
    with pytest.raises(TypeError, match=re.escape("`options` must be a `PSOOptions`; got {'w'")):
        seajax.pso(fit, LO, HI, key=K, options={"w": 0.5})
    with pytest.raises(ValueError, match="`state` holds 4 particles; got n_particles=10"):
        seajax.pso_run(fit, state, 2, args=A, options=seajax.PSOOptions())
    with pytest.raises(ValueError, match="`patience` must be a positive int; got 0"):
        seajax.PSOOptions(patience=0)
    with pytest.raises(ValueError, match="`w` must be a scalar or broadcast to"):
        seajax.pso_tell(state, jnp.ones(4), w=jnp.ones(3))
