"""Bad input through the command line and the output writer: every case exits 2 with a
message naming the flag, key or file, before any computation; no user file is lost.

The error contract is in docs/errors.md.
"""

import json
import os
import stat

import pytest

from seajax import _io, cli
from seajax._io import OUTPUT_MARKER, OutputPathError, check_output_dir, write_output_dir


def _no_compute(monkeypatch):
    """Make any computation fail loudly: the case must be refused before it."""

    def boom(*a, **k):
        raise AssertionError("computation started before the bad input was refused")

    import seajax._report.pipeline as pipeline
    import seajax._tune.task as task

    monkeypatch.setattr(pipeline, "STAGES", [("boom", boom)])
    monkeypatch.setattr(task, "pso_lqr_task", boom)


# ---- reproduce --out: never replace what seajax did not write -------------------------


def _user_dir(tmp_path):
    d = tmp_path / "thesis"
    d.mkdir()
    (d / "chapter1.tex").write_text("precious")
    return d


OUT_CASES = [
    # (name, make(tmp_path) -> path, message fragment)
    ("regular file", lambda t: (t / "notes.txt", (t / "notes.txt").write_text("x"))[0],
     "is a file, not a seajax output directory"),
    ("directory of user files", _user_dir, "was not written by seajax"),
    ("under a file", lambda t: (t / "f", (t / "f").write_text("x"))[0] / "out",
     "is a file, not a directory"),
    ("symbolic link", lambda t: (os.symlink(_user_dir(t), t / "link"), t / "link")[1],
     "symbolic link"),
]


@pytest.mark.parametrize("name,make,fragment", OUT_CASES, ids=[c[0] for c in OUT_CASES])
def test_reproduce_refuses_out_paths(name, make, fragment, tmp_path, capsys, monkeypatch):
    _no_compute(monkeypatch)
    path = make(tmp_path)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    rc = cli.main(["reproduce", "--quick", "--out", str(path)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "--out" in err and fragment in err
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert after == before  # nothing touched, nothing left behind
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


@pytest.mark.parametrize("which", [".", ".."])
def test_reproduce_refuses_working_directory_and_parents(which, tmp_path, capsys, monkeypatch):
    _no_compute(monkeypatch)
    work = tmp_path / "work"
    work.mkdir()
    (work / "data.csv").write_text("1,2\n")
    monkeypatch.chdir(work)
    rc = cli.main(["reproduce", "--quick", "--out", which])
    err = capsys.readouterr().err
    assert rc == 2 and ("working directory" in err or "not written by seajax" in err)
    assert (work / "data.csv").read_text() == "1,2\n"


def test_working_directory_refused_even_with_marker(tmp_path, monkeypatch):
    (tmp_path / OUTPUT_MARKER).write_text("{}")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputPathError, match="working directory"):
        check_output_dir(".")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_reproduce_refuses_read_only_parent(tmp_path, capsys, monkeypatch):
    _no_compute(monkeypatch)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc = cli.main(["reproduce", "--quick", "--out", str(ro / "out")])
    finally:
        ro.chmod(0o755)
    assert rc == 2 and "cannot write in" in capsys.readouterr().err


def _fill(text):
    def fill(tmp):
        (tmp / "report.md").write_text(text)
        (tmp / "figures").mkdir()

    return fill


def test_output_dir_replaces_only_its_own_and_respects_umask(tmp_path):
    out = tmp_path / "out"
    write_output_dir(out, _fill("one"))
    assert (out / OUTPUT_MARKER).is_file()
    assert json.loads((out / OUTPUT_MARKER).read_text())["written_by"] == "seajax"
    mask = os.umask(0o022)
    os.umask(mask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~mask  # not tempfile's 0700
    write_output_dir(out, _fill("two"))  # seajax's own directory: replaced
    assert (out / "report.md").read_text() == "two"
    empty = tmp_path / "empty"
    empty.mkdir()
    write_output_dir(empty, _fill("three"))  # an empty directory holds nothing to lose
    assert (empty / "report.md").read_text() == "three"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_failed_fill_leaves_old_output(tmp_path):
    out = tmp_path / "out"
    write_output_dir(out, _fill("old"))

    def bad(tmp):
        (tmp / "report.md").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_output_dir(out, bad)
    assert (out / "report.md").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_interrupt_after_atomic_exchange_keeps_new_output(tmp_path, monkeypatch):
    out = tmp_path / "out"
    write_output_dir(out, _fill("old"))
    real = _io.shutil.rmtree
    calls = []

    def interrupted_rmtree(p, *a, **k):
        calls.append(p)
        if len(calls) == 1:
            raise KeyboardInterrupt  # right after the swap, before the old one is deleted
        return real(p, *a, **k)

    monkeypatch.setattr(_io.shutil, "rmtree", interrupted_rmtree)
    with pytest.raises(KeyboardInterrupt):
        write_output_dir(out, _fill("new"))
    assert (out / "report.md").read_text() == "new"  # the new output, whole, in place


def test_interrupt_between_fallback_renames_restores_old_output(tmp_path, monkeypatch):
    """Without an atomic exchange (another OS or file system): an interrupt between the
    two renames puts the old output back instead of losing both."""
    out = tmp_path / "out"
    write_output_dir(out, _fill("old"))
    monkeypatch.setattr(_io, "_exchange", lambda a, b: False)
    real = os.rename
    calls = []

    def rename(a, b):
        calls.append((a, b))
        if len(calls) == 2:  # old aside done; the new one into place is interrupted
            raise KeyboardInterrupt
        return real(a, b)

    monkeypatch.setattr(_io.os, "rename", rename)
    with pytest.raises(KeyboardInterrupt):
        write_output_dir(out, _fill("new"))
    monkeypatch.setattr(_io.os, "rename", real)
    assert (out / "report.md").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    write_output_dir(out, _fill("new"))  # and the fallback swap itself works
    assert (out / "report.md").read_text() == "new"


# ---- tune / simulate / identify / config: status 2 naming the key or flag -------------


def _cfg(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return str(p)


TUNE_CONFIG_CASES = [
    ("n_particles < 1", "[pso]\nn_particles = -1\n", "pso.n_particles"),
    ("n_iters = 0", "[pso]\nn_iters = 0\n", "pso.n_iters"),
    ("lower > upper", "[pso]\nlower = [50.0, 1.0]\nupper = [10.0, 100.0]\n", "pso.lower[0]"),
    ("dt = 0", "[control]\ndt = 0.0\n", "control.dt"),
    ("dt not dividing the horizon", "[control]\ndt = 0.0007\n", "must divide"),
    ("r_scale = 0", "[control]\nr_scale = 0.0\n", "control.r_scale"),
    ("negative weight", "[pso]\nlower = [-1.0, 1.0]\n", "pso.lower[0]"),
    ("nan in TOML", "[control]\nhorizon = nan\n", "control.horizon"),
]


@pytest.mark.parametrize("name,text,fragment", TUNE_CONFIG_CASES,
                         ids=[c[0] for c in TUNE_CONFIG_CASES])
def test_tune_bad_config(name, text, fragment, tmp_path, capsys, monkeypatch):
    _no_compute(monkeypatch)
    rc = cli.main(["tune", "--config", _cfg(tmp_path, text)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert fragment in err


def test_config_not_utf8(tmp_path, capsys):
    p = tmp_path / "latin1.toml"
    p.write_bytes("[run]\n# Pr\xfcfung\nseed = 1\n".encode("latin-1"))
    rc = cli.main(["tune", "--config", str(p)])
    err = capsys.readouterr().err
    assert rc == 2 and "latin1.toml" in err and "not a UTF-8 text file" in err


SIMULATE_CASES = [
    ("duration nan", ["--duration", "nan"], "--duration"),
    ("duration inf", ["--duration", "inf"], "--duration"),
    ("duration 1e9", ["--duration", "1e9"], "--duration"),
    ("duration negative", ["--duration", "-1"], "--duration"),
    ("force nan", ["--force", "nan"], "--force"),
    ("load inf", ["--load", "inf"], "--load"),
    ("duty above 1", ["--model", "stepper", "--drive", "microstep", "--duty", "2"], "--duty"),
    ("samples 1", ["--samples", "1"], "--samples"),
]


@pytest.mark.parametrize("name,argv,fragment", SIMULATE_CASES, ids=[c[0] for c in SIMULATE_CASES])
def test_simulate_bad_flags(name, argv, fragment, capsys):
    rc = cli.main(["simulate", *argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert fragment in err


def _write_targets(tmp_path):
    d = tmp_path / "adir"
    d.mkdir()
    f = tmp_path / "afile"
    f.write_text("keep")
    return {"onto a directory": (d, "is a directory"),
            "under a file": (f / "x.json", "is a file, not a directory")}


@pytest.mark.parametrize("target", ["onto a directory", "under a file"])
def test_output_files_checked_before_the_work(target, tmp_path, capsys, monkeypatch):
    _no_compute(monkeypatch)
    path, fragment = _write_targets(tmp_path)[target]
    csv = tmp_path / "r.csv"
    csv.write_text("u,y\n" + "".join(f"{i % 3},{i % 5}\n" for i in range(50)))
    for argv, flag in (
        (["tune", "--json", str(path)], "--json"),
        (["simulate", "--out", str(path)], "--out"),
        (["identify", str(csv), "-u", "u", "-y", "y", "--dt", "1", "--json", str(path)],
         "--json"),
    ):
        rc = cli.main(argv)
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        assert flag in err and fragment in err, err
    assert (tmp_path / "afile").read_text() == "keep"


def test_tune_that_finds_nothing_fails_loudly(tmp_path, capsys, monkeypatch):
    """A swarm whose every design fails exits 1, says so, and the JSON says `ok: false`
    with no bare `inf`/`NaN` in it."""
    import jax.numpy as jnp

    import seajax._tune.task as task_mod

    real = task_mod.pso_lqr_task

    class Failing:
        def __init__(self, task):
            self._t = task
            self.bounds = task.bounds

        def fitness_batch(self, P):
            return jnp.full(P.shape[0], jnp.inf)

    monkeypatch.setattr(task_mod, "pso_lqr_task", lambda *a, **k: Failing(real(*a, **k)))
    cfg = _cfg(tmp_path, "[pso]\nn_particles = 4\nn_iters = 3\n")
    out = tmp_path / "t.json"
    rc = cli.main(["tune", "--config", cfg, "--json", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "tuning failed" in err
    res = json.loads(out.read_text())  # strict JSON: would fail on a bare inf
    assert res["ok"] is False and res["best_fitness"] is None
