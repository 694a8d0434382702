"""The command line: `seajax reproduce --quick` writes every section; error paths exit 2."""

import json
import re
import tomllib

import pytest

from seajax import cli
from seajax._report.config import default_config, load_config, merge_config, to_toml


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    rc = cli.main(["reproduce", "--quick", "--out", str(out)])
    return rc, out


@pytest.mark.slow
def test_reproduce_quick_writes_every_section(quick_run):
    rc, out = quick_run
    assert rc == 0
    report = (out / "report.md").read_text()
    from seajax._report.pipeline import STAGES

    for title in [
        "Plant: the linear model (Eqs. 12-20)",
        "Motion trials (Table 2, Fig. 6)",
        "Deviations from the paper",
        "Run time",
    ]:
        assert f"## {title}" in report
    assert report.count("\n## ") >= len(STAGES) + 2
    for i in range(1, 17):
        assert f"| {i} |" in report  # every paper_notes.md item is answered
    res = json.loads((out / "results.json").read_text())
    assert len(res["results"]["trials"]["final_stroke_mm"]) == 4
    assert (out / "figures" / "fig6_stroke.png").stat().st_size > 1000
    # config.toml repeats the run: it reads back to the configuration that ran
    cfg = load_config(out / "config.toml")
    assert cfg["run"]["quick"] is True
    assert cfg["plant"] == default_config()["plant"]


def test_reproduce_chosen_stages_write_their_sections(tmp_path):
    # the fast tier's check of the report pipeline: two cheap stages, written atomically
    from seajax._report.pipeline import reproduce

    lines = []
    ctx = reproduce(out_dir=tmp_path / "out", quick=True, progress=lines.append,
                    stages=["plant", "controllability"])  # fmt: skip
    assert [name for name, _ in ctx.sections] == [
        "Plant: the linear model (Eqs. 12-20)", "Controllability (Eq. 26)"]
    assert lines[0] == "[1/2] plant ..." and lines[-1].startswith("[2/2] controllability done")
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Plant: the linear model (Eqs. 12-20)" in report and "## Run time" in report
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert set(res["timings_s"]) == {"plant", "controllability"}
    assert res["results"]["controllability"]
    with pytest.raises(ValueError, match="unknown stage"):
        reproduce(stages=["plant", "tabel7"])


def test_config_defaults_round_trip(capsys):
    assert cli.main(["config", "--defaults"]) == 0
    text = capsys.readouterr().out
    assert merge_config(default_config(), tomllib.loads(text)) == default_config()
    assert to_toml(default_config()) == text


def test_bad_config_key_suggests_nearest(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nstifnes = 1.0\n[pso]\nn_particle = 3\n")
    out = tmp_path / "out"
    rc = cli.main(["reproduce", "--quick", "--config", str(bad), "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "unknown config key `plant.stifnes`" in err and str(bad) in err
    assert not out.exists()
    bad.write_text("[pso]\nn_particle = 3\n")
    assert cli.main(["reproduce", "--config", str(bad), "--out", str(out)]) == 2
    assert "did you mean `n_particles`?" in capsys.readouterr().err
    bad.write_text("[plantt]\nk = 3\n")
    assert cli.main(["reproduce", "--config", str(bad), "--out", str(out)]) == 2
    assert "unknown config key `plantt`; did you mean `plant`?" in capsys.readouterr().err
    assert not out.exists()


def test_bad_config_values(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    for text, msg in [
        ("[plant]\nk = 'soft'\n", "config key `plant.k` must be a number; got 'soft'"),
        ("[run]\nseed = 1.5\n", "config key `run.seed` must be an integer; got 1.5"),
        ("[pso]\nlower = [1.0]\n", "config key `pso.lower` must be a list of 2 numbers"),
        ("[plant\nk = 1\n", "not valid TOML"),
        ("[plant]\nk = -5.0\n", "SEAParams.k must be > 0; got -5.0"),
    ]:
        bad.write_text(text)
        rc = cli.main(["reproduce", "--quick", "--config", str(bad), "--out", str(tmp_path / "o")])
        captured = capsys.readouterr()
        assert rc == 2, text
        assert msg in captured.err, (text, captured.err)
        assert not (tmp_path / "o").exists()


def test_missing_config_file(tmp_path, capsys):
    rc = cli.main(["reproduce", "--config", str(tmp_path / "nope.toml"), "--out", str(tmp_path)])
    assert rc == 2
    assert "config file not found" in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_command(tmp_path, capsys):
    out = tmp_path / "states.csv"
    rc = cli.main(["simulate", "--duration", "0.05", "--samples", "11", "--out", str(out)])
    assert rc == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "t,x1,v1,x2,v2" and len(lines) == 12
    assert cli.main(["simulate", "--duration", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--duration must be a finite number of seconds in (0, 3600]; got -1.0" in err
    assert cli.main(["config"]) == 2


def _two_state_records(tmp_path):
    """An estimation and a validation record of one noise-free 2-input, 2-output system."""
    import numpy as np

    A = np.array([[0.8, 0.1], [-0.2, 0.7]])
    B = np.array([[0.5, 0.0], [0.1, 0.3]])
    paths = []
    for name, seed in (("est.csv", 0), ("val.csv", 1)):
        u = np.random.default_rng(seed).standard_normal((300, 2))
        x, y = np.zeros(2), []
        for k in range(300):
            y.append([x[0] + 0.1 * x[1], x[1]])
            x = A @ x + B @ u[k]
        path = tmp_path / name
        np.savetxt(path, np.column_stack([u, y]), delimiter=",", header="u1,u2,y1,y2",
                   comments="")  # fmt: skip
        paths.append(path)
    return paths


@pytest.mark.slow
def test_identify_scores_on_a_separate_validation_record(tmp_path, capsys):
    est, val = _two_state_records(tmp_path)
    out = tmp_path / "scores.json"
    rc = cli.main(["identify", str(est), "--validate", str(val), "--inputs", "u1,u2",
                   "--outputs", "y1", "--outputs", "y2", "--ts", "0.1", "--model", "arx",
                   "--json", str(out)])  # fmt: skip
    assert rc == 0
    captured = capsys.readouterr()
    text = captured.out
    assert text.startswith("scores on val.csv")
    # long fits show progress, on stderr (the scores stay alone on stdout)
    assert "[identify] arx: orders na, nb in [1, 2, 3, 4]" in captured.err
    assert re.search(r"\[identify\] arx done \(\d+\.\d s\)", captured.err)
    assert "free-run / x0 estimated" in text  # every score names horizon and initial state
    scores = json.loads(out.read_text())
    free = scores["arx"]["free-run"]
    # scored on all of the validation record but its first 10 samples (the x0 fit)
    assert free["n_scored"] == 290
    fits = [free["outputs"][y]["fit"] for y in ("y1", "y2")]
    assert min(fits) > 99.9, fits  # a noise-free linear system, recovered exactly


@pytest.mark.parametrize("extra, fragment", [
    (["--inputs", "u1,u1"], "--inputs: u1 given twice"),
    (["--inputs", "u1,"], "--inputs: an empty name"),
    (["--model", "arx,foo"], "--model: unknown family foo"),
    (["--model", "all,arx"], "--model: 'all' stands alone"),
    (["--time", "u2"], "--time COLUMN or --ts SECONDS, not both"),
    (["--validate", "VAL_MISSING"], "--validate: data file not found"),
    (["--validate", "EST"], "is the estimation record itself"),
    (["--validate", "VAL_BAD"], "val_bad.csv: column 'y1' not found"),
])  # fmt: skip
def test_identify_option_errors_name_the_flag_or_file(extra, fragment, tmp_path, capsys):
    est, val = _two_state_records(tmp_path)
    bad = tmp_path / "val_bad.csv"
    bad.write_text(val.read_text().replace("u1,u2,y1,y2", "u1,u2,z1,y2", 1))
    swap = {"VAL_MISSING": str(tmp_path / "nope.csv"), "EST": str(est), "VAL_BAD": str(bad)}
    extra = [swap.get(a, a) for a in extra]
    base = {"--inputs": "u1", "--outputs": "y1", "--ts": "0.1", "--model": "arx"}
    for flag in ("--inputs", "--model"):
        if flag in extra:
            base.pop(flag)
    argv = ["identify", str(est), *[a for kv in base.items() for a in kv], *extra]
    assert cli.main(argv) == 2
    assert fragment in capsys.readouterr().err


@pytest.mark.slow
def test_identify_command_and_its_errors(tmp_path, capsys):
    csv = tmp_path / "rec.csv"
    import numpy as np

    rng = np.random.default_rng(0)
    u = rng.standard_normal(400)
    y = np.zeros(400)
    for k in range(1, 400):
        y[k] = 0.8 * y[k - 1] + 0.5 * u[k - 1]
    np.savetxt(csv, np.column_stack([u, y]), delimiter=",", header="u,y", comments="")
    out = tmp_path / "scores.json"
    rc = cli.main(["identify", str(csv), "-u", "u", "-y", "y", "--dt", "0.1", "--models", "arx",
                   "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "arx" in text and "free-run" in text
    scores = json.loads(out.read_text())
    # a noise-free first-order system is recovered: free-run fit essentially 100 %
    assert scores["arx"]["free-run"]["outputs"]["y"]["fit"] > 99.9
    rc = cli.main(["identify", str(csv), "-u", "pump", "-y", "y", "--dt", "0.1"])
    err = capsys.readouterr().err
    assert rc == 2 and "column 'pump' not found" in err and str(csv) in err
    rc = cli.main(["identify", str(tmp_path / "none.csv"), "-u", "u", "-y", "y", "--dt", "1"])
    assert rc == 2 and "data file not found" in capsys.readouterr().err
    rc = cli.main(["identify", str(csv), "-u", "u", "-y", "y"])
    assert rc == 2 and "--time COLUMN or --ts SECONDS" in capsys.readouterr().err
    rc = cli.main(["identify", str(csv), "-u", "u", "-y", "y", "--dt", "1", "--models", "gp"])
    assert rc == 2 and "--model: unknown family gp" in capsys.readouterr().err


STEPPER_KEYS = {"K", "Q", "R", "safe", "violations", "stepper_ise", "bryson_stepper_ise",
                "peak_interaction_force_N", "max_motor_speed_rpm", "force_limit_N",
                "evaluations", "run_s"}


@pytest.mark.slow
def test_tune_on_the_stepper_safe(tmp_path, capsys):
    """`seajax tune --plant stepper --safe --json`: the JSON keys, a safe controller, its
    envelope numbers consistent with the verdict."""
    cfg = tmp_path / "small.toml"
    cfg.write_text("[pso]\nn_particles = 20\nn_iters = 8\n")
    out = tmp_path / "tune.json"
    rc = cli.main(["tune", "--config", str(cfg), "--plant", "stepper", "--safe",
                   "--json", str(out)])
    res = json.loads(out.read_text())
    assert STEPPER_KEYS <= set(res)
    assert rc == (0 if res["safe"] else 1)
    text = capsys.readouterr()
    assert "stepper ISE" in text.out
    if res["safe"]:
        assert res["violations"] == []
        assert res["peak_interaction_force_N"] <= 160.0
        assert res["max_motor_speed_rpm"] <= 600.0 + 1e-9
    else:
        assert "OUTSIDE the safety envelope" in text.err
    assert len(res["K"]) == 1 and len(res["K"][0]) == 5
    assert res["evaluations"] == 20 * 8
    assert res["force_limit_N"] == pytest.approx(125.5, rel=1e-3)


def test_tune_safe_needs_the_stepper(capsys):
    assert cli.main(["tune", "--preset", "paper", "--safe"]) == 2
    assert "--safe needs --plant stepper" in capsys.readouterr().err


@pytest.mark.slow
def test_tune_command(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    cfg.write_text("[pso]\nn_particles = 6\nn_iters = 30\n")
    out = tmp_path / "tune.json"
    rc = cli.main(["tune", "--config", str(cfg), "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "best fitness" in text and "compile" in text
    res = json.loads(out.read_text())
    # the benchmark task's reference value at the ridge is 8.5469e-05 and (1, 1) scores
    # 8.7645e-05 (docs/pso_lqr_task.md): a short swarm lands between them
    assert 8.5468e-05 <= res["best_fitness"] <= 8.7645e-05
    assert res["n_evaluations"] == 6 * 30
    assert all(1.0 <= p <= 100.0 for p in res["best_position"])


@pytest.mark.slow
def test_identify_recovers_a_four_state_mimo_system_through_validate(tmp_path):
    """A stable 4-state, 2-input, 2-output system in a random basis (poles 0.9, 0.7,
    0.5 +- 0.3j), noise free: the subspace model chosen by the command simulates the
    separate validation record with a fit above 99 % on both outputs."""
    import numpy as np

    rng = np.random.default_rng(4)
    Ad = np.array([[0.9, 0, 0, 0], [0, 0.7, 0, 0], [0, 0, 0.5, 0.3], [0, 0, -0.3, 0.5]])
    T = rng.standard_normal((4, 4)) + 2 * np.eye(4)
    A, B, C = T @ Ad @ np.linalg.inv(T), rng.standard_normal((4, 2)), rng.standard_normal((2, 4))
    for name, seed, n in (("est.csv", 0, 600), ("val.csv", 1, 300)):
        u = np.random.default_rng(seed).standard_normal((n, 2))
        x, y = np.zeros(4), []
        for k in range(n):
            y.append(C @ x)
            x = A @ x + B @ u[k]
        np.savetxt(tmp_path / name, np.column_stack([u, y]), delimiter=",",
                   header="u1,u2,y1,y2", comments="")  # fmt: skip
    out = tmp_path / "s.json"
    rc = cli.main(["identify", str(tmp_path / "est.csv"), "--validate",
                   str(tmp_path / "val.csv"), "--inputs", "u1,u2", "--outputs", "y1,y2", "--ts",
                   "0.01", "--model", "ss", "--json", str(out)])  # fmt: skip
    assert rc == 0
    s = json.loads(out.read_text())["ss"]
    assert s["orders"]["n_x"] >= 4  # noise free, higher orders simulate as well
    fits = [s["free-run"]["outputs"][y]["fit"] for y in ("y1", "y2")]
    assert min(fits) > 99.0, fits


_PROGRAM = """
import atexit, sys, threading, time
import seajax.cli as cli
atexit.register(lambda: print("exit handler ran"))
returned, main = threading.Event(), cli.main
def main_then_signal(argv):
    rc = main(argv)
    returned.set()
    return rc
cli.main = main_then_signal
if sys.argv[1] == "thread":  # a thread still working when the command returns
    threading.Thread(target=lambda: (returned.wait(), time.sleep(0.3),
                                     print("thread finished"))).start()
cli.run(sys.argv[2:])
"""


@pytest.mark.parametrize("thread", ["none", "thread"])
def test_the_program_ends_with_its_status_its_output_and_its_exit_handlers(thread):
    """`seajax` (`cli.run`) skips the interpreter's teardown, nothing else (cli.run)."""
    import subprocess
    import sys

    def program(*argv):
        return subprocess.run([sys.executable, "-c", _PROGRAM, thread, *argv],
                              capture_output=True, text=True, timeout=120)

    ok = program("config", "--defaults")
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.startswith("# seajax configuration") and "[pso]" in ok.stdout
    assert ok.stdout.rstrip().endswith("exit handler ran")
    if thread == "thread":  # the ordinary exit, which waits for the thread
        assert "thread finished\nexit handler ran" in ok.stdout
    bad = program("tune", "--iters", "0")
    assert bad.returncode == 2
    assert "--iters must be >= 1; got 0" in bad.stderr
    assert bad.stdout.rstrip().endswith("exit handler ran")


@pytest.mark.slow
@pytest.mark.xla_default  # the two programs and the library's, bit for bit
@pytest.mark.parametrize("parametrisation", ["paper", "log_diag"])
def test_tune_runs_the_full_program_only_after_a_failed_evaluation(parametrisation, tmp_path):
    """`seajax tune` runs the swarm without the CARE repair first and the full task only
    if some evaluation failed; either way its result is the library's `pso` on the task
    (with the repair), bit for bit. In the paper's box no design fails; in the
    log-diagonal box (1e-2 to 1e6) about 8 % of the sweep's solutions are not `ok`."""
    import jax.numpy as jnp
    import jax.random as jr

    import seajax

    cfg = tmp_path / "small.toml"
    # 20 x 10: in the log-diagonal box the sweep alone fails 13 evaluations and ends at
    # another best (2.495e-05 against 2.660e-05), so the repair is seen in the result
    cfg.write_text("[pso]\nn_particles = 20\nn_iters = 10\n")
    out = tmp_path / "tune.json"
    assert cli.main(["tune", "--config", str(cfg), "--parametrisation", parametrisation,
                     "--json", str(out)]) == 0  # fmt: skip
    res = json.loads(out.read_text())
    task = seajax.pso_lqr_task(parametrisation=parametrisation)
    lo, hi = (jnp.ones(2), 100.0 * jnp.ones(2)) if parametrisation == "paper" else task.bounds
    lib = seajax.pso(task.fitness_batch, lo, hi, key=jr.PRNGKey(0), n_particles=20,
                     n_iters=10, vectorized=True)  # fmt: skip
    assert res["with_repair"] == (parametrisation == "log_diag")
    assert res["n_failed"] == int(lib.n_failed)  # after the repair
    assert res["best_fitness"] == float(lib.best_fitness)
    assert res["best_position"] == [float(v) for v in lib.best_position]
