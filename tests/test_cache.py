"""The persistent compilation cache: on by default in a per-user folder, moved or turned
off by `SEAJAX_CACHE_DIR` and the command line, a program's own choice left alone."""

import os
import subprocess
import sys

import pytest

import seajax


def _cache_dir_after_import(tmp_path, **env):
    base = {k: v for k, v in os.environ.items()
            if k not in ("JAX_COMPILATION_CACHE_DIR", "SEAJAX_CACHE_DIR")}  # fmt: skip
    base.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), **env)
    code = "import seajax; print(seajax.compilation_cache_dir())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=base, check=True, timeout=120)  # fmt: skip
    return out.stdout.strip().splitlines()[-1]


@pytest.mark.slow
def test_default_folder_moved_off_and_the_programs_own_choice(tmp_path):
    assert _cache_dir_after_import(tmp_path) == str(tmp_path / "xdg" / "seajax" / "jax")
    assert (tmp_path / "xdg" / "seajax" / "jax").is_dir()
    moved = tmp_path / "elsewhere"
    assert _cache_dir_after_import(tmp_path, SEAJAX_CACHE_DIR=str(moved)) == str(moved)
    for off in ("off", "", "0"):
        assert _cache_dir_after_import(tmp_path, SEAJAX_CACHE_DIR=off) == "None"
    own = str(tmp_path / "mine")
    assert _cache_dir_after_import(tmp_path, JAX_COMPILATION_CACHE_DIR=own) == own


def test_configure_and_an_unwritable_folder(tmp_path):
    import jax

    before = jax.config.jax_compilation_cache_dir
    before_min = jax.config.jax_persistent_cache_min_compile_time_secs
    try:
        assert seajax.configure_compilation_cache(tmp_path / "c") == str(tmp_path / "c")
        assert seajax.compilation_cache_dir() == str(tmp_path / "c")
        assert seajax.configure_compilation_cache(None) is None
        blocker = tmp_path / "a_file"
        blocker.write_text("not a folder")
        assert seajax.configure_compilation_cache(blocker / "cache") is None  # off, no error
        assert seajax.compilation_cache_dir() is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before_min)


SMALL_PROGRAM = """
import seajax, jax, jax.numpy as jnp
print(jax.config.jax_persistent_cache_min_compile_time_secs)
jax.jit(lambda x: jnp.sin(x) * 2.0)(jnp.ones(3)).block_until_ready()  # compiles in ms
"""


@pytest.mark.slow
def test_seajax_folder_keeps_every_program_and_a_user_setting_wins(tmp_path):
    base = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    runs = {"seajax": {}, "user": {"JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "5"}}
    for name, extra in runs.items():
        folder = tmp_path / name
        env = dict(base, SEAJAX_CACHE_DIR=str(folder), **extra)
        out = subprocess.run([sys.executable, "-c", SMALL_PROGRAM], capture_output=True,
                             text=True, env=env, check=True, timeout=120)  # fmt: skip
        min_s = out.stdout.split()[0]
        entries = [p for p in folder.iterdir() if not p.name.endswith("-atime")]
        if name == "seajax":
            assert float(min_s) == 0.0
            assert entries, "a program that compiled in milliseconds was not cached"
        else:
            assert float(min_s) == 5.0
            assert not entries


@pytest.mark.parametrize("flag", ["--no-cache", "--cache-dir"])
def test_command_line_cache_flags(flag, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    argv = [flag] + ([str(tmp_path / "c")] if flag == "--cache-dir" else [])
    code = ("import sys, seajax\nfrom seajax import cli\n"
            f"rc = cli.main({argv!r} + ['config', '--defaults'])\n"
            "print('DIR', seajax.compilation_cache_dir())\nsys.exit(rc)\n")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True, timeout=120)  # fmt: skip
    got = [ln for ln in out.stdout.splitlines() if ln.startswith("DIR ")][0][4:]
    assert got == ("None" if flag == "--no-cache" else str(tmp_path / "c"))


@pytest.mark.slow
def test_stored_program_is_the_jitted_function_kept_between_runs(tmp_path, monkeypatch):
    """Stored, found again without building the function, bit for bit the plain jit;
    another key or other seajax code is another program; a damaged file is replaced; with
    the cache off nothing is stored."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import jax.random as jr
    import numpy as np

    from seajax import _cache

    made = []
    lo, hi = -jnp.ones(2), jnp.ones(2)

    def make():
        made.append(1)

        def run():
            r = seajax.pso(lambda x: jnp.sum((x - 0.3) ** 2, axis=-1), lo, hi,
                           key=jr.PRNGKey(3), n_particles=8, n_iters=30, vectorized=True)
            return r.best_position, r.best_fitness
        return run

    plain = jax.jit(make())()
    before = jax.config.jax_compilation_cache_dir
    before_min = jax.config.jax_persistent_cache_min_compile_time_secs
    store = tmp_path / "c" / _cache.PROGRAMS
    try:
        seajax.configure_compilation_cache(tmp_path / "c")
        first = _cache.stored_program("test-pso", make, key={"n": 1})()
        assert len(made) == 2 and len(list(store.iterdir())) == 1
        again = _cache.stored_program("test-pso", make, key={"n": 1})()
        assert len(made) == 2, "a stored program was built again"
        for got in (first, again):
            for a, b in zip(got, plain, strict=True):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        _cache.stored_program("test-pso", make, key={"n": 2})
        assert len(made) == 3 and len(list(store.iterdir())) == 2
        monkeypatch.setattr(_cache, "_source_digest", lambda: "other code")
        _cache.stored_program("test-pso", make, key={"n": 2})
        assert len(made) == 4 and len(list(store.iterdir())) == 3
        monkeypatch.undo()
        damaged = _cache._program_file("test-pso", {"n": 1})
        damaged.write_bytes(b"not an exported program")
        mended = _cache.stored_program("test-pso", make, key={"n": 1})()
        assert len(made) == 5
        np.testing.assert_array_equal(np.asarray(mended[1]), np.asarray(plain[1]))
        jax.export.deserialize(bytearray(damaged.read_bytes()))  # replaced by a good one
        seajax.configure_compilation_cache(None)
        off = _cache.stored_program("test-pso", make, key={"n": 3})()
        assert len(made) == 6 and len(list(store.iterdir())) == 3
        np.testing.assert_array_equal(np.asarray(off[1]), np.asarray(plain[1]))
        seajax.configure_compilation_cache(tmp_path / "c")

        def checked():  # a run-time check calls back to Python: compiled, not stored
            x = jnp.arange(3.0)
            return (eqx.error_if(x, x > 5.0, "never raised"),)

        out = _cache.stored_program("test-callback", lambda: checked, key={})()
        np.testing.assert_array_equal(np.asarray(out[0]), np.arange(3.0))
        assert len(list(store.iterdir())) == 3
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before_min)


@pytest.mark.slow
def test_a_repeated_tune_loads_its_stored_program_and_gives_the_same_result(tmp_path):
    """`seajax tune` twice with one cache: the second run finds the stored program; both
    give the library's `pso` result on the same task bit for bit."""
    import json

    import jax.numpy as jnp
    import jax.random as jr

    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    cfg = tmp_path / "small.toml"
    cfg.write_text("[pso]\nn_particles = 6\nn_iters = 25\n")
    runs, seen = [], None
    for i in range(2):
        out = tmp_path / f"tune{i}.json"
        subprocess.run([sys.executable, "-m", "seajax.cli", "--cache-dir", str(tmp_path / "c"),
                        "tune", "--config", str(cfg), "--json", str(out)],
                       env=env, check=True, capture_output=True, timeout=300)  # fmt: skip
        runs.append(json.loads(out.read_text()))
        stored = list((tmp_path / "c" / "seajax-programs").iterdir())
        assert [p.name.startswith("tune-linear-") for p in stored] == [True]
        stamp = (stored[0].stat().st_ino, stored[0].stat().st_mtime_ns)
        assert seen in (None, stamp), "the second run wrote its program again"
        seen = stamp
    task = seajax.pso_lqr_task()
    lib = seajax.pso(task.fitness_batch, jnp.ones(2), 100.0 * jnp.ones(2), key=jr.PRNGKey(0),
                     n_particles=6, n_iters=25, vectorized=True)  # fmt: skip
    for r in runs:
        assert r["best_fitness"] == float(lib.best_fitness)
        assert r["best_position"] == [float(v) for v in lib.best_position]
