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
