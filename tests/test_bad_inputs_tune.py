"""Bad inputs to the tuning area (PSO, sweeps, checkpoints, refinement checkpoints).

One table walks every bad input of the area: `(name, call, expected exception, message
fragment(s))`. `call` takes a scratch folder (for checkpoint cases); the expected
exception is a type, or the name of a `seajax` attribute (so a missing export fails the
case instead of the collection); the fragment is a string or a tuple of strings that must
all appear in the message. Cases under `jax.jit` raise at run time through
`eqx.error_if` (a `RuntimeError`) or at trace time (a `TypeError`).

Positive tests below the table check what must keep working: resuming the same run bit
for bit, NaN fitness never becoming the best, the `ok` flag.
"""

import functools
import os
import tempfile

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import seajax
from seajax._tune import checkpoint

LO, HI = -jnp.ones(2), jnp.ones(2)
K = jr.PRNGKey(0)
SMALL = dict(n_particles=4, n_iters=3)  # tiny swarms: every case runs in milliseconds


def sphere(x):
    return jnp.sum(x**2)


def quad(x):
    return jnp.sum((x - 0.3) ** 2)


def _pso(**kw):
    args = {**dict(key=K, **SMALL), **kw}
    lo, hi = args.pop("lower", LO), args.pop("upper", HI)
    fitness = args.pop("fitness", sphere)
    return seajax.pso(fitness, lo, hi, **args)


# --- checkpoints: one short interrupted run of each kind, copied fresh into each case ---

PSO_RUN = dict(key=jr.PRNGKey(3), n_particles=4, n_iters=6, chunk=3)
REFINE_RUN = dict(max_steps=6, chunk=3, tol=1e-12, gtol=0.0, patience=5)


@functools.cache
def _pso_ck_bytes() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "run.npz")
        seajax.pso_resumable(sphere, LO, HI, checkpoint=p, stop_after=3, **PSO_RUN)
        with open(p, "rb") as f:
            return f.read()


@functools.cache
def _refine_ck_bytes() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "run.npz")
        seajax.refine_resumable(quad, jnp.zeros(2), checkpoint=p, stop_after=3, **REFINE_RUN)
        with open(p, "rb") as f:
            return f.read()


def _write(t, data: bytes, name="run.npz"):
    p = os.path.join(t, name)
    with open(p, "wb") as f:
        f.write(data)
    return p


def _pso_ck(t):
    return _write(t, _pso_ck_bytes())


def _refine_ck(t):
    return _write(t, _refine_ck_bytes())


def _resume_pso(t, **kw):
    p = _pso_ck(t)
    args = {**PSO_RUN, **kw}
    lo, hi = args.pop("lower", LO), args.pop("upper", HI)
    return seajax.pso_resumable(sphere, lo, hi, checkpoint=p, **args)


def _resume_refine(t, x0=None, **kw):
    p = _refine_ck(t)
    x0 = jnp.zeros(2) if x0 is None else x0
    return seajax.refine_resumable(quad, x0, checkpoint=p, **{**REFINE_RUN, **kw})


def _pso_template():
    s = seajax.pso_init(LO, HI, key=PSO_RUN["key"], n_particles=PSO_RUN["n_particles"])
    return (s, jnp.zeros(PSO_RUN["n_iters"]))


def _load_bytes(t, data: bytes):
    return seajax.load_checkpoint(_write(t, data), _pso_template())


def _npz_bytes(t, **arrays) -> bytes:
    p = os.path.join(t, "build.npz")
    np.savez(p, **arrays)
    with open(p, "rb") as f:
        return f.read()


def _valid_arrays(t) -> dict:
    with np.load(_pso_ck(t), allow_pickle=False) as d:
        return {n: d[n] for n in d.files}


def _flip_byte(data: bytes) -> bytes:
    """One bit flipped inside an array's data (the zip's CRC no longer matches)."""
    i = data.index(b"\x93NUMPY") + 128 + 8  # past the first member's 128-byte header
    return data[:i] + bytes([data[i] ^ 0x40]) + data[i + 1 :]


def _missing_field(t):
    arrays = _valid_arrays(t)
    del arrays["leaf_5"]
    return _load_bytes(t, _npz_bytes(t, **arrays))


def _object_array(t):
    arrays = _valid_arrays(t)
    arrays["leaf_5"] = np.array([{"evil": 1}, None], dtype=object)
    return _load_bytes(t, _npz_bytes(t, **arrays))


def _extra_field(t):
    arrays = _valid_arrays(t)
    arrays["surprise"] = np.zeros(3)
    return _load_bytes(t, _npz_bytes(t, **arrays))


def _bad_run_record(t):
    arrays = _valid_arrays(t)
    arrays["run"] = np.frombuffer(b"{not json", np.uint8)
    p = _write(t, _npz_bytes(t, **arrays))
    return seajax.pso_resumable(sphere, LO, HI, checkpoint=p, **PSO_RUN)


def _a_npy_file(t):
    p = os.path.join(t, "run.npz")
    with open(p, "wb") as f:
        np.save(f, np.zeros(3))
    return seajax.load_checkpoint(p, _pso_template())


def _tampered_iteration(t):
    arrays = _valid_arrays(t)
    names = sorted((n for n in arrays if n != "run"), key=lambda s: int(s.split("_")[1]))
    arrays[names[8]] = np.asarray(99, arrays[names[8]].dtype)  # PSOState.iteration
    return seajax.pso_resumable(
        sphere, LO, HI, checkpoint=_write(t, _npz_bytes(t, **arrays)), **PSO_RUN
    )


def _no_run_record(t):
    p = os.path.join(t, "run.npz")
    seajax.save_checkpoint(p, _pso_template())  # a plain checkpoint: no run identity
    return seajax.pso_resumable(sphere, LO, HI, checkpoint=p, **PSO_RUN)


# --- under jit ---


def _jit_bounds(lo, hi):
    f = jax.jit(lambda a, b: _pso(lower=a, upper=b).best_fitness)
    return jax.block_until_ready(f(jnp.asarray(lo, float), jnp.asarray(hi, float)))


def _jit_coef(name, value):
    f = jax.jit(lambda v: _pso(**{name: v}).best_fitness)
    return jax.block_until_ready(f(jnp.asarray(value, float)))


def _jit_init_position():
    f = jax.jit(lambda p: _pso(init_position=p).best_fitness)
    return jax.block_until_ready(f(2.0 * jnp.ones((4, 2))))


def _jit_clamp():
    f = jax.jit(lambda a, b: _pso(velocity_clamp=(a, b)).best_fitness)
    return jax.block_until_ready(f(jnp.asarray(1.0), jnp.asarray(-1.0)))


def _jit_tell_w():
    s = seajax.pso_init(LO, HI, key=K, n_particles=4)
    tell = jax.jit(lambda s, w: seajax.pso_tell(s, jnp.ones(4), w=w))
    return jax.block_until_ready(tell(s, jnp.asarray(jnp.nan)))


def _jit_complex_fitness():
    f = jax.jit(lambda lo: _pso(lower=lo, fitness=lambda x: jnp.sum(x) + 1j).best_fitness)
    return f(LO)


def _jit_schedule_nan():
    r = _pso(w_schedule=lambda i: jnp.where(i > 1, jnp.nan, 0.7))
    return jax.block_until_ready(r.best_fitness)


CE = "CheckpointError"  # resolved as seajax.CheckpointError when the case runs

CASES = [
    # --- pso: counts ---
    ("n_particles=0", lambda t: _pso(n_particles=0), ValueError, ("`n_particles`", "got 0")),
    ("n_particles=-3", lambda t: _pso(n_particles=-3), ValueError, ("`n_particles`", "got -3")),
    ("n_particles=2.5", lambda t: _pso(n_particles=2.5), ValueError, ("`n_particles`", "2.5")),
    ("n_particles=True", lambda t: _pso(n_particles=True), ValueError, ("`n_particles`", "True")),
    ("n_iters=0", lambda t: _pso(n_iters=0), ValueError, ("`n_iters`", "got 0")),
    ("n_iters=-1", lambda t: _pso(n_iters=-1), ValueError, ("`n_iters`", "got -1")),
    ("n_iters=3.0", lambda t: _pso(n_iters=3.0), ValueError, ("`n_iters`", "3.0")),
    ("n_iters=True", lambda t: _pso(n_iters=True), ValueError, ("`n_iters`", "True")),
    ("patience=0", lambda t: _pso(tol=1e-3, patience=0), ValueError, ("`patience`", "got 0")),
    ("patience=1.5", lambda t: _pso(tol=1e-3, patience=1.5), ValueError, ("`patience`", "1.5")),
    ("batch_size=0", lambda t: _pso(batch_size=0), ValueError, ("`batch_size`", "got 0")),
    ("batch_size=-2", lambda t: _pso(batch_size=-2), ValueError, ("`batch_size`", "got -2")),
    ("vectorized='yes'", lambda t: _pso(vectorized="yes"), ValueError, ("`vectorized`", "yes")),
    # --- pso: coefficients and tolerances ---
    ("w=nan", lambda t: _pso(w=float("nan")), ValueError, ("`w`", "nan")),
    ("w=inf", lambda t: _pso(w=float("inf")), ValueError, ("`w`", "inf")),
    ("w=-0.5", lambda t: _pso(w=-0.5), ValueError, ("`w`", "-0.5")),
    ("w='0.7'", lambda t: _pso(w="0.7"), ValueError, ("`w`", "0.7")),
    ("w=complex", lambda t: _pso(w=0.7 + 1j), ValueError, ("`w`", "1j")),
    ("w=array with nan", lambda t: _pso(w=jnp.array([0.7, jnp.nan])), ValueError, "`w`"),
    ("c1=nan", lambda t: _pso(c1=float("nan")), ValueError, ("`c1`", "nan")),
    ("c1=-1", lambda t: _pso(c1=-1.0), ValueError, ("`c1`", "-1.0")),
    ("c2=inf", lambda t: _pso(c2=float("inf")), ValueError, ("`c2`", "inf")),
    ("c2=-2", lambda t: _pso(c2=-2.0), ValueError, ("`c2`", "-2.0")),
    ("tol=-1", lambda t: _pso(tol=-1.0), ValueError, ("`tol`", "-1.0")),
    ("tol=nan", lambda t: _pso(tol=float("nan")), ValueError, ("`tol`", "nan")),
    ("tol=inf", lambda t: _pso(tol=float("inf")), ValueError, ("`tol`", "inf")),
    ("velocity_clamp=scalar", lambda t: _pso(velocity_clamp=1.0), ValueError, "`velocity_clamp`"),
    ("velocity_clamp reversed", lambda t: _pso(velocity_clamp=(1.0, -1.0)), ValueError,
     ("`velocity_clamp`", "v_min < v_max")),
    ("velocity_clamp nan", lambda t: _pso(velocity_clamp=(float("nan"), 1.0)), ValueError,
     ("`velocity_clamp`", "nan")),
    ("velocity_clamp inf", lambda t: _pso(velocity_clamp=(-float("inf"), float("inf"))),
     ValueError, ("`velocity_clamp`", "inf")),
    ("bounds='wrap'", lambda t: _pso(bounds="wrap"), ValueError, ("`bounds`", "wrap")),
    # --- pso: the options object ---
    ("unknown option", lambda t: _pso(n_particle=4), TypeError,
     ("pso() got unexpected keyword", "'n_particle'", "fields of `PSOOptions`")),
    ("options a dict", lambda t: _pso(options={"w": 0.5}), TypeError,
     ("`options` must be a `PSOOptions`", "{'w': 0.5}")),
    ("PSOOptions n_iters=0", lambda t: seajax.PSOOptions(n_iters=0), ValueError,
     ("`n_iters`", "got 0")),
    ("PSOOptions w=nan", lambda t: seajax.PSOOptions(w=float("nan")), ValueError, ("`w`", "nan")),
    ("PSOOptions replaced bad", lambda t: _pso(options=seajax.PSOOptions(), c1=-1.0), ValueError,
     ("`c1`", "-1.0")),
    ("w does not broadcast", lambda t: _pso(w=jnp.ones(3)), ValueError,
     ("`w` must be a scalar or broadcast to (4, 2)", "(3,)")),
    # --- pso: box, key, fitness ---
    ("lower > upper", lambda t: _pso(lower=HI, upper=LO), ValueError, "strictly below `upper`"),
    ("lower == upper", lambda t: _pso(upper=LO), ValueError, "strictly below `upper`"),
    ("lower nan", lambda t: _pso(lower=jnp.array([jnp.nan, -1.0])), ValueError, "finite"),
    ("upper inf", lambda t: _pso(upper=jnp.array([1.0, jnp.inf])), ValueError, "finite"),
    ("lower 2-D", lambda t: _pso(lower=jnp.zeros((2, 2)), upper=jnp.ones((2, 2))), ValueError,
     "`lower` must be a 1-D array"),
    ("lower empty", lambda t: _pso(lower=jnp.zeros(0), upper=jnp.ones(0)), ValueError,
     "`lower` must be a 1-D array"),
    ("upper shape", lambda t: _pso(upper=jnp.ones(3)), ValueError, "`upper` must have the shape"),
    ("lower complex", lambda t: _pso(lower=jnp.array([-1.0 + 1j, -1.0])), ValueError,
     ("`lower`", "real")),
    ("key=0", lambda t: _pso(key=0), ValueError, ("`key`", "got 0")),
    ("key=None", lambda t: _pso(key=None), ValueError, ("`key`", "None")),
    ("key batch", lambda t: _pso(key=jr.split(K, 3)), ValueError, ("`key`", "(3, 2)")),
    ("fitness not callable", lambda t: _pso(fitness=3.0), TypeError, ("`fitness`", "3.0")),
    ("fitness complex", lambda t: _pso(fitness=lambda x: jnp.sum(x) * (1 + 1j)), TypeError,
     ("`fitness`", "real", "complex")),
    ("fitness vector", lambda t: _pso(fitness=lambda x: x), ValueError, "one scalar per particle"),
    ("init_position shape", lambda t: _pso(init_position=jnp.zeros((3, 2))), ValueError,
     "`init_position` must have shape"),
    ("init_position outside", lambda t: _pso(init_position=2 * jnp.ones((4, 2))), ValueError,
     "`init_position` must lie within"),
    ("init_position nan", lambda t: _pso(init_position=jnp.full((4, 2), jnp.nan)), ValueError,
     "`init_position` must lie within"),
    # --- ask/tell and pso_run ---
    ("pso_run n_steps=-1", lambda t: seajax.pso_run(sphere, seajax.pso_init(LO, HI, key=K), -1),
     ValueError, ("`n_steps`", "got -1")),
    ("pso_run n_steps=2.0", lambda t: seajax.pso_run(sphere, seajax.pso_init(LO, HI, key=K), 2.0),
     ValueError, ("`n_steps`", "2.0")),
    ("pso_run w=nan", lambda t: seajax.pso_run(sphere, seajax.pso_init(LO, HI, key=K), 2,
                                               w=float("nan")), ValueError, ("`w`", "nan")),
    ("pso_run n_particles mismatch", lambda t: seajax.pso_run(
        sphere, seajax.pso_init(LO, HI, key=K), 2, n_particles=4), ValueError,
     ("`state` holds 10 particles", "n_particles=4")),
    ("pso_tell options mismatch", lambda t: seajax.pso_tell(
        seajax.pso_init(LO, HI, key=K), jnp.ones(10), options=seajax.PSOOptions(n_particles=3)),
     ValueError, ("`state` holds 10 particles", "n_particles=3")),
    ("pso_run unknown option", lambda t: seajax.pso_run(sphere, seajax.pso_init(LO, HI, key=K), 2,
                                                        iters=3), TypeError,
     ("pso_run()", "'iters'")),
    ("pso_tell w=nan", lambda t: seajax.pso_tell(seajax.pso_init(LO, HI, key=K), jnp.ones(10),
                                                 w=float("nan")), ValueError, ("`w`", "nan")),
    ("pso_tell c2=-1", lambda t: seajax.pso_tell(seajax.pso_init(LO, HI, key=K), jnp.ones(10),
                                                 c2=-1.0), ValueError, ("`c2`", "-1.0")),
    ("pso_tell tol=-1", lambda t: seajax.pso_tell(seajax.pso_init(LO, HI, key=K), jnp.ones(10),
                                                  tol=-1.0), ValueError, ("`tol`", "-1.0")),
    ("pso_tell fitness shape", lambda t: seajax.pso_tell(seajax.pso_init(LO, HI, key=K),
                                                         jnp.ones(4)), ValueError,
     "`fitness` must have shape"),
    ("pso_tell fitness complex", lambda t: seajax.pso_tell(seajax.pso_init(LO, HI, key=K),
                                                           jnp.ones(10) + 1j), TypeError,
     ("`fitness`", "real")),
    ("pso_init n_particles=0", lambda t: seajax.pso_init(LO, HI, key=K, n_particles=0),
     ValueError, ("`n_particles`", "got 0")),
    ("pso_init key='a'", lambda t: seajax.pso_init(LO, HI, key="a"), ValueError, "`key`"),
    # --- pso_resumable ---
    ("resumable stop_after=0", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, n_iters=4,
                                                              stop_after=0), ValueError,
     ("`stop_after`", "got 0")),
    ("resumable stop_after=-3", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, n_iters=4,
                                                               stop_after=-3), ValueError,
     ("`stop_after`", "got -3")),
    ("resumable stop_after=2.5", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, n_iters=4,
                                                                stop_after=2.5), ValueError,
     ("`stop_after`", "2.5")),
    ("resumable stop_after=True", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K,
                                                                 n_iters=4, stop_after=True),
     ValueError, ("`stop_after`", "True")),
    ("resumable chunk=0", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, chunk=0),
     ValueError, ("`chunk`", "got 0")),
    ("resumable n_iters=0", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, n_iters=0),
     ValueError, ("`n_iters`", "got 0")),
    ("resumable w=nan", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, n_iters=4,
                                                       w=float("nan")), ValueError,
     ("`w`", "nan")),
    ("resumable progress='yes'", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, n_iters=2,
                                                                progress="yes"), TypeError,
     ("`progress`", "'yes'")),
    ("resumable tol=-1", lambda t: seajax.pso_resumable(sphere, LO, HI, key=K, n_iters=4,
                                                        tol=-1.0), ValueError, ("`tol`", "-1.0")),
    ("resumable lower > upper", lambda t: seajax.pso_resumable(sphere, HI, LO, key=K, n_iters=4),
     ValueError, "strictly below `upper`"),
    # --- sweeps ---
    ("sweep n_seeds=0", lambda t: seajax.pso_sweep(sphere, LO, HI, key=K, n_seeds=0), ValueError,
     ("`n_seeds`", "got 0")),
    ("sweep n_seeds=2.0", lambda t: seajax.pso_sweep(sphere, LO, HI, key=K, n_seeds=2.0),
     ValueError, ("`n_seeds`", "2.0")),
    ("sweep seed_batch_size=0", lambda t: seajax.pso_sweep(sphere, LO, HI, key=K, n_seeds=2,
                                                           seed_batch_size=0, **SMALL),
     ValueError, ("`seed_batch_size`", "got 0")),
    ("sweep seed_batch_size=-1", lambda t: seajax.pso_sweep(sphere, LO, HI, key=K, n_seeds=2,
                                                            seed_batch_size=-1, **SMALL),
     ValueError, ("`seed_batch_size`", "got -1")),
    ("sweep w=nan", lambda t: seajax.pso_sweep(sphere, LO, HI, key=K, n_seeds=2, w=float("nan"),
                                               **SMALL), ValueError, ("`w`", "nan")),
    ("evaluate_points batch_size=0", lambda t: seajax.evaluate_points(sphere, jnp.zeros((5, 2)),
                                                                      batch_size=0),
     ValueError, ("`batch_size`", "got 0")),
    ("batched_fitness batch_size=-1", lambda t: seajax.batched_fitness(sphere, batch_size=-1),
     ValueError, ("`batch_size`", "got -1")),
    ("evaluate_points complex", lambda t: seajax.evaluate_points(lambda x: x[0] + 1j,
                                                                 jnp.zeros((5, 2))),
     TypeError, ("`fitness`", "real")),
    # --- under jit: checks that must survive tracing ---
    ("jit lower > upper", lambda t: _jit_bounds(HI, LO), RuntimeError, "strictly below `upper`"),
    ("jit lower nan", lambda t: _jit_bounds([jnp.nan, -1.0], HI), RuntimeError, "finite"),
    ("jit upper inf", lambda t: _jit_bounds(LO, [1.0, jnp.inf]), RuntimeError, "finite"),
    ("jit w=nan", lambda t: _jit_coef("w", jnp.nan), RuntimeError, "`w`"),
    ("jit c1=-1", lambda t: _jit_coef("c1", -1.0), RuntimeError, "`c1`"),
    ("jit c2=inf", lambda t: _jit_coef("c2", jnp.inf), RuntimeError, "`c2`"),
    ("jit init_position outside", lambda t: _jit_init_position(), RuntimeError,
     "`init_position` must lie within"),
    ("jit velocity_clamp reversed", lambda t: _jit_clamp(), RuntimeError, "`velocity_clamp`"),
    ("jit pso_tell w=nan", lambda t: _jit_tell_w(), RuntimeError, "`w`"),
    ("jit complex fitness", lambda t: _jit_complex_fitness(), TypeError, ("`fitness`", "real")),
    ("w_schedule -> nan", lambda t: _jit_schedule_nan(), RuntimeError, "`w_schedule`"),
    # --- corrupt checkpoints: CheckpointError naming the file ---
    ("ckpt empty file", lambda t: _load_bytes(t, b""), CE, ("run.npz", "corrupt", "empty")),
    ("ckpt truncated", lambda t: _load_bytes(t, _pso_ck_bytes()[: len(_pso_ck_bytes()) // 2]),
     CE, ("run.npz", "corrupt")),
    ("ckpt truncated tail", lambda t: _load_bytes(t, _pso_ck_bytes()[:-10]), CE,
     ("run.npz", "corrupt")),
    ("ckpt flipped byte", lambda t: _load_bytes(t, _flip_byte(_pso_ck_bytes())), CE,
     ("run.npz", "corrupt")),
    ("ckpt random bytes", lambda t: _load_bytes(
        t, np.random.default_rng(0).integers(0, 256, 600, dtype=np.uint8).tobytes()), CE,
     ("run.npz", "corrupt")),
    ("ckpt zip magic + junk", lambda t: _load_bytes(t, b"PK\x03\x04" + b"\x00junk" * 50), CE,
     ("run.npz", "corrupt")),
    ("ckpt pickle bytes", lambda t: _load_bytes(t, b"\x80\x04\x95" + b"\x00" * 40), CE,
     ("run.npz", "corrupt")),
    ("ckpt npz missing a field", lambda t: _missing_field(t), CE,
     ("run.npz", "corrupt", "leaf_5")),
    ("ckpt npz object array", lambda t: _object_array(t), CE,
     ("run.npz", "corrupt", "object")),
    ("ckpt npz extra field", lambda t: _extra_field(t), CE, ("run.npz", "corrupt", "surprise")),
    ("ckpt a .npy file", lambda t: _a_npy_file(t), CE, ("run.npz", "corrupt")),
    ("ckpt bad run record", lambda t: _bad_run_record(t), CE, ("run.npz", "corrupt", "run")),
    ("ckpt iteration tampered", lambda t: _tampered_iteration(t), CE,
     ("run.npz", "corrupt", "iteration")),
    ("ckpt via pso_resumable truncated", lambda t: seajax.pso_resumable(
        sphere, LO, HI, checkpoint=_write(t, _pso_ck_bytes()[:100]), **PSO_RUN), CE,
     ("run.npz", "corrupt")),
    ("ckpt via refine_resumable empty", lambda t: seajax.refine_resumable(
        quad, jnp.zeros(2), checkpoint=_write(t, b""), **REFINE_RUN), CE,
     ("run.npz", "corrupt")),
    ("save object leaf", lambda t: seajax.save_checkpoint(
        os.path.join(t, "x.npz"), [np.array([None], dtype=object)]), ValueError,
     ("object", "pickle")),
    # --- checkpoints of another run: ValueError naming the file and the field ---
    ("run other key", lambda t: _resume_pso(t, key=jr.PRNGKey(4)), ValueError,
     ("run.npz", "key:", "checkpoint", "requested")),
    ("run other typed key", lambda t: _resume_pso(t, key=jr.key(3)), ValueError,
     ("run.npz", "key:")),
    ("run other lower", lambda t: _resume_pso(t, lower=-2 * jnp.ones(2)), ValueError,
     ("run.npz", "lower: checkpoint [-1.0, -1.0], requested [-2.0, -2.0]")),
    ("run other upper", lambda t: _resume_pso(t, upper=2 * jnp.ones(2)), ValueError,
     ("run.npz", "upper: checkpoint [1.0, 1.0], requested [2.0, 2.0]")),
    ("run other n_dims", lambda t: _resume_pso(t, lower=-jnp.ones(3), upper=jnp.ones(3)),
     ValueError, ("run.npz", "n_dims: checkpoint 2, requested 3")),
    ("run other n_particles", lambda t: _resume_pso(t, n_particles=5), ValueError,
     ("run.npz", "n_particles: checkpoint 4, requested 5")),
    ("run other n_iters", lambda t: _resume_pso(t, n_iters=8), ValueError,
     ("run.npz", "n_iters: checkpoint 6, requested 8")),
    ("run other w", lambda t: _resume_pso(t, w=0.8), ValueError,
     ("run.npz", "w: checkpoint 0.7, requested 0.8")),
    ("run other c1 and c2", lambda t: _resume_pso(t, c1=1.0, c2=2.0), ValueError,
     ("run.npz", "c1: checkpoint 1.5, requested 1.0", "c2: checkpoint 1.5, requested 2.0")),
    ("run other bounds", lambda t: _resume_pso(t, bounds="clip"), ValueError,
     ("run.npz", "bounds: checkpoint 'periodic', requested 'clip'")),
    ("run other velocity_clamp", lambda t: _resume_pso(t, velocity_clamp=(-1.0, 1.0)),
     ValueError, ("run.npz", "velocity_clamp: checkpoint None, requested [-1.0, 1.0]")),
    ("run other vectorized", lambda t: seajax.pso_resumable(
        lambda X: jnp.sum(X**2, axis=1), LO, HI, checkpoint=_pso_ck(t), vectorized=True,
        **PSO_RUN), ValueError, ("run.npz", "vectorized: checkpoint False, requested True")),
    ("run other tol", lambda t: _resume_pso(t, tol=1e-3), ValueError,
     ("run.npz", "tol: checkpoint None, requested 0.001")),
    ("run other patience", lambda t: _resume_pso(t, patience=3), ValueError,
     ("run.npz", "patience: checkpoint 1, requested 3")),
    ("run other w_schedule", lambda t: _resume_pso(t, w_schedule=lambda i: 0.7), ValueError,
     ("run.npz", "w_schedule: checkpoint None, requested [0.7, 0.7,")),
    ("run other init_position", lambda t: _resume_pso(t, init_position=jnp.zeros((4, 2))),
     ValueError, ("run.npz", "init_position: checkpoint None, requested [[0.0, 0.0],")),
    ("run no record", lambda t: _no_run_record(t), ValueError, ("run.npz", "no record")),
    ("run refine ckpt into pso", lambda t: seajax.pso_resumable(
        sphere, LO, HI, checkpoint=_refine_ck(t), **PSO_RUN), ValueError,
     ("run.npz", "kind: checkpoint 'refine_resumable', requested 'pso_resumable'")),
    ("run pso ckpt into refine", lambda t: seajax.refine_resumable(
        quad, jnp.zeros(2), checkpoint=_pso_ck(t), **REFINE_RUN), ValueError,
     ("run.npz", "kind: checkpoint 'pso_resumable', requested 'refine_resumable'")),
    ("refine other x0", lambda t: _resume_refine(t, x0=jnp.ones(2)), ValueError,
     ("run.npz", "x0: checkpoint [0.0, 0.0], requested [1.0, 1.0]")),
    ("refine other max_steps", lambda t: _resume_refine(t, max_steps=8), ValueError,
     ("run.npz", "max_steps: checkpoint 6, requested 8")),
    ("refine other tol", lambda t: _resume_refine(t, tol=1e-3), ValueError,
     ("run.npz", "tol: checkpoint 1e-12, requested 0.001")),
    ("refine other gtol", lambda t: _resume_refine(t, gtol=1e-3), ValueError,
     ("run.npz", "gtol: checkpoint 0.0, requested 0.001")),
    ("refine other patience", lambda t: _resume_refine(t, patience=2), ValueError,
     ("run.npz", "patience: checkpoint 5, requested 2")),
    ("refine other box", lambda t: _resume_refine(t, lower=-jnp.ones(2), upper=jnp.ones(2)),
     ValueError, ("run.npz", "lower: checkpoint None, requested [-1.0, -1.0]")),
    ("refine stop_after=0", lambda t: seajax.refine_resumable(quad, jnp.zeros(2), stop_after=0),
     ValueError, ("`stop_after`", "got 0")),
]  # fmt: skip


@pytest.mark.parametrize("name, call, exc, fragment", CASES, ids=[c[0] for c in CASES])
def test_bad_input(name, call, exc, fragment, tmp_path):
    exc = getattr(seajax, exc) if isinstance(exc, str) else exc
    with pytest.raises(exc) as info:
        call(str(tmp_path))
    msg = str(info.value)
    for frag in (fragment,) if isinstance(fragment, str) else fragment:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    assert "allow_pickle" not in msg  # never invite unsafe loading


def test_the_table_is_handled_case_by_case():
    names = [c[0] for c in CASES]
    assert len(names) == len(set(names))
    assert issubclass(seajax.CheckpointError, ValueError)
    assert "CheckpointError" in checkpoint.__all__


# --- what must keep working ---


@pytest.mark.slow
def test_nan_fitness_is_never_the_best_and_all_nan_is_flagged():
    state = seajax.pso_init(LO, HI, key=K, n_particles=4)
    s = seajax.pso_tell(state, jnp.array([jnp.nan, 3.0, -jnp.inf, 1.0]))
    assert float(s.best_fitness) == 1.0
    np.testing.assert_array_equal(np.asarray(s.best_position), np.asarray(state.position[3]))
    assert np.asarray(s.pbest_fitness).tolist() == [np.inf, 3.0, np.inf, 1.0]
    bad = _pso(fitness=lambda x: jnp.nan * x[0])
    assert not bool(bad.ok) and float(bad.best_fitness) == np.inf
    good = _pso(fitness=lambda x: jnp.where(x[0] > 0, jnp.nan, sphere(x)), n_iters=20)
    assert bool(good.ok) and np.isfinite(float(good.best_fitness))
    assert float(good.best_position[0]) <= 0
    sw = seajax.pso_sweep(lambda x: jnp.nan * x[0], LO, HI, key=K, n_seeds=2, **SMALL)
    assert sw.ok.shape == (2,) and not bool(jnp.any(sw.ok))
    r = seajax.pso_resumable(lambda x: jnp.nan * x[0], LO, HI, key=K, **SMALL)
    assert not bool(r.ok)


def test_resume_same_run_is_bit_for_bit_with_other_chunk_and_batch_size(tmp_path):
    full = seajax.pso(sphere, LO, HI, key=PSO_RUN["key"], n_particles=4, n_iters=6)
    p = _pso_ck(str(tmp_path))
    done = seajax.pso_resumable(
        sphere, LO, HI, checkpoint=p, **{**PSO_RUN, "chunk": 2}, batch_size=2
    )
    assert bool(done.ok) and int(done.n_iterations) == 6
    for f in ("best_position", "best_fitness", "history", "n_evaluations"):
        np.testing.assert_array_equal(np.asarray(getattr(done, f)), np.asarray(getattr(full, f)))
    np.testing.assert_array_equal(np.asarray(done.state.position), np.asarray(full.state.position))
    # resuming a finished run returns it unchanged
    again = seajax.pso_resumable(sphere, LO, HI, checkpoint=p, **PSO_RUN)
    np.testing.assert_array_equal(np.asarray(again.history), np.asarray(full.history))


def test_refine_resume_same_run_is_bit_for_bit(tmp_path):
    whole = seajax.refine(
        quad, jnp.zeros(2), **{k: v for k, v in REFINE_RUN.items() if k != "chunk"}
    )
    p = _refine_ck(str(tmp_path))
    res = seajax.refine_resumable(quad, jnp.zeros(2), checkpoint=p, **{**REFINE_RUN, "chunk": 1})
    np.testing.assert_array_equal(np.asarray(res.x), np.asarray(whole.x))
    np.testing.assert_array_equal(np.asarray(res.history), np.asarray(whole.history))


@pytest.mark.slow
def test_valid_inputs_still_run():
    """The checks do not reject what is valid: w = 0, c1 = c2 = 0, array coefficients,
    numpy ints, typed keys, traced valid bounds and coefficients."""
    r = _pso(w=0.0, c1=0.0, c2=0.0, n_particles=np.int64(4), n_iters=np.int32(3))
    assert bool(r.ok)
    r = _pso(w=jnp.array([0.5, 0.7]), c1=np.float32(1.0), key=jr.key(1), velocity_clamp=(-1, 1))
    assert bool(r.ok)
    f = jax.jit(lambda a, b, w: _pso(lower=a, upper=b, w=w).best_fitness)
    assert np.isfinite(float(f(LO, HI, jnp.asarray(0.7))))
    r = _pso(tol=0.0, patience=2, batch_size=3)
    assert bool(r.ok)
