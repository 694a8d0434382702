"""The LQR tuned on an identified model (`seajax.identified_task`) and `seajax tune --model`.

Oracles: SciPy's DARE for the gain, a NumPy loop for the cost, invariance under a change
of the model's state coordinates (an identified model's states are arbitrary), the
closed-loop engine for the sampled loop on the SEA, and the JSON round trip.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.linalg
from helpers import assert_close, assert_rel_close

import seajax
from seajax import cli
from seajax._plant.linear import _matrices
from seajax.ident import StateSpaceModel, save_models

jax.config.update("jax_enable_x64", True)

DT = 1e-3


def _true_model(outputs=(0, 2), noise=1e-10) -> StateSpaceModel:
    """The SEA's linear model with the rotor, ZOH at 1 ms, as an "identified" model whose
    outputs are the states `outputs` (the exact answer an identifier could give)."""
    A, B = _matrices(seajax.SEAParams(), True)
    Ad, Bd, _ = seajax.c2d(A, B[:, :1], DT)
    C = np.eye(4)[list(outputs)]
    ny = len(outputs)
    return StateSpaceModel(
        A=Ad, B=Bd, C=C, D=np.zeros((ny, 1)), K=np.zeros((4, ny)),
        noise_cov=noise * np.eye(ny), u0=np.zeros(1), y0=np.zeros(ny), dt=DT,
    )  # fmt: skip


def _names(outputs):
    return tuple(seajax._tune.identified.STATE_NAMES[i] for i in outputs)


@pytest.fixture(scope="module")
def task():
    return seajax.identified_task(_true_model(), input_names=("F_m",),
                                  output_names=("x1", "x2"))  # fmt: skip


@pytest.mark.slow
def test_gain_is_scipys_discrete_lqi(task):
    p = jnp.array([30.0, 2.0])
    lq = task.gain(p)
    Q, R = task.weights(p)
    A, B, C = map(np.asarray, (task.A, task.B_u, task.C))
    Aa = np.block([[A, np.zeros((4, 1))], [DT * C[1:2], np.ones((1, 1))]])
    Ba = np.vstack([B, np.zeros((1, 1))])
    Qd, Rd = np.asarray(Q) * DT, np.asarray(R) * DT
    P = scipy.linalg.solve_discrete_are(Aa, Ba, Qd, Rd)
    K = np.linalg.solve(Rd + Ba.T @ P @ Ba, Ba.T @ P @ Aa)
    assert bool(lq.ok)
    assert_rel_close(lq.K, K, rtol=1e-8, what="LQI gain against scipy")
    # the state weight is on the outputs (lqry): C^T q C, the integrator q
    assert_close(Q[:4, :4], 30.0 * C.T @ C, rtol=0, atol=0, what="Q_x")
    assert float(Q[4, 4]) == 30.0 and float(R[0, 0]) == pytest.approx(2e-6, rel=1e-15)


def _numpy_cost(task, K):
    """The task cost by a plain loop: the model, the filter, the LQI (no saturation)."""
    A, B, C, M = (np.asarray(a) for a in (task.A, task.B_u, task.C, task.M))
    K = np.asarray(K)
    n, r = A.shape[0], float(task.reference)
    x, xh, xi, J = np.zeros(n), np.zeros(n), 0.0, 0.0
    for _ in range(task.n_samples):
        y = C @ x
        xp = xh + M @ (y - C @ xh)
        u = -(K[0, :n] @ xp + K[0, n] * xi)
        J += (y[task.track] - r) ** 2 + float(task.effort_weight) * u**2
        xi += DT * (C[task.track] @ xp - r)
        xh = A @ xp + B[:, 0] * u
        x = A @ x + B[:, 0] * u
    return DT * J


@pytest.mark.slow
def test_cost_is_a_plain_loop_of_the_controller_on_its_model(task):
    lq = task.gain(jnp.array([30.0, 2.0]))
    assert_close(task.cost(lq.K), _numpy_cost(task, lq.K), rtol=1e-10, atol=0, what="cost")
    assert_close(task.fitness(jnp.array([30.0, 2.0])), task.cost(lq.K), rtol=0, atol=0,
                 what="fitness")  # fmt: skip
    P = jnp.array([[30.0, 2.0], [5.0, 50.0]])
    assert_close(task.fitness_batch(P), jnp.stack([task.fitness(p) for p in P]), rtol=1e-12,
                 atol=0, what="fitness_batch")  # fmt: skip


@pytest.mark.slow
def test_the_cost_does_not_depend_on_the_models_state_coordinates():
    m = _true_model(outputs=(0, 1, 2, 3))
    T = np.asarray(jr.normal(jr.PRNGKey(3), (4, 4))) + 3 * np.eye(4)
    Ti = np.linalg.inv(T)
    m2 = dataclasses.replace(m, A=T @ np.asarray(m.A) @ Ti, B=T @ np.asarray(m.B),
                             C=np.asarray(m.C) @ Ti, K=T @ np.asarray(m.K))  # fmt: skip
    names = _names((0, 1, 2, 3))
    for par, p in (("paper", jnp.array([20.0, 3.0])),
                   ("log_diag", jnp.array([2.0, -1.0, 3.0, 0.0, 1.0, 0.5]))):  # fmt: skip
        t1 = seajax.identified_task(m, output_names=names, parametrisation=par)
        t2 = seajax.identified_task(m2, output_names=names, parametrisation=par)
        assert_rel_close(t2.fitness(p), t1.fitness(p), rtol=1e-8, what=par)


def test_the_paper_parametrisation_on_the_four_states_is_the_benchmarks_q_identity():
    t = seajax.identified_task(_true_model(outputs=(0, 1, 2, 3)), output_names=_names(range(4)))
    Q, _ = t.weights(jnp.array([7.0, 1.0]))
    assert_close(Q, 7.0 * np.eye(5), rtol=0, atol=0, what="Q = q I")


@pytest.mark.slow
def test_sampled_loop_on_the_sea_matches_the_engine(task):
    """`plant_loop` (the envelope's bandwidth and stability) is the engine's sampled loop:
    the controller on the linear SEA (rotor, exact ZOH), a step from rest."""
    K = task.gain(jnp.array([30.0, 2.0])).K
    A_cl, b, c, dt = task.plant_loop(K, seajax.SEAParams())
    assert dt == DT
    z, ys = np.zeros(A_cl.shape[0]), []
    for _ in range(301):
        ys.append(z[2])
        z = np.asarray(A_cl) @ z + np.asarray(b) * 0.02
    run = seajax.simulate_closed_loop(
        seajax.SEAParams(), task.controller(K), seajax.Scenario(), jnp.arange(301) * DT,
        model="linear", method="exact", include_rotor=True,
    )  # fmt: skip
    assert_close(run.x[:, 2], ys, rtol=1e-9, atol=1e-13, what="x2")
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(A_cl)))) < 1


@pytest.mark.slow
def test_the_operating_point_is_carried_by_the_controller():
    """The same plant described about another operating point (both carriage and plate
    displaced by `a`, no force: an equilibrium of the free SEA) gives the same loop: the
    operating point is a constant state of the controller, its estimate starts at rest."""
    a = 0.01
    m = _true_model()
    m2 = dataclasses.replace(m, y0=np.array([a, a]))
    t1 = seajax.identified_task(m, output_names=("x1", "x2"))
    t2 = seajax.identified_task(m2, output_names=("x1", "x2"))
    K = t1.gain(jnp.array([30.0, 2.0])).K
    assert_close(t2.fitness(jnp.array([30.0, 2.0])), t1.fitness(jnp.array([30.0, 2.0])),
                 rtol=1e-9, atol=0, what="model cost")  # fmt: skip
    ts = jnp.arange(201) * DT
    runs = [seajax.simulate_closed_loop(seajax.SEAParams(), t.controller(K), seajax.Scenario(),
                                        ts, model="linear", method="exact", include_rotor=True)
            for t in (t1, t2)]  # fmt: skip
    assert_close(runs[1].x, runs[0].x, rtol=1e-8, atol=1e-12, what="loop on the SEA")
    c2 = t2.controller(K)
    assert c2.n_x == 5 and float(c2.xhat0[-1]) == 1.0
    assert_close(c2.C[:, -1], [a, a], rtol=0, atol=0, what="y0 column")


def test_controller_round_trips_through_json_and_the_c_header(task, tmp_path):
    ctrl = task.controller(task.gain(jnp.array([30.0, 2.0])).K)
    path = seajax.export_json(ctrl, tmp_path / "c.json", sensor_names=("x1", "x2"))
    back = seajax.load_json(path)
    data = json.loads(path.read_text())
    assert data["n_x"] == 5 and data["sensor_names"] == ["x1", "x2"]
    assert data["state_names"] == ["s0", "s1", "s2", "s3", "s4"]
    y = jnp.array([1e-3, 2e-3])
    for a, b in zip(ctrl.step(ctrl.init(), y, 0.02), back.step(back.init(), y, 0.02)):
        assert_close(a, b, rtol=0, atol=0, what="step after the round trip")
    h = seajax.c_header(ctrl)
    assert "#define SEAJAX_NX 5" in h and "SEAJAX_XHAT0[SEAJAX_NX]" in h


@pytest.mark.slow
def test_tune_on_model_returns_its_best_and_a_controller(task):
    res = seajax.tune_on_model(task, key=jr.PRNGKey(0), n_particles=6, n_iters=15)
    assert np.isfinite(res.cost) and res.evaluations == 90
    assert res.cost <= float(task.fitness(jnp.array([50.5, 50.5])))
    assert_close(task.fitness(res.position), res.cost, rtol=1e-12, atol=0, what="best")
    assert isinstance(res.controller, seajax.DiscreteController)


def test_bad_inputs_are_named():
    m = _true_model()
    with pytest.raises(ValueError, match="linear identified model"):
        seajax.identified_task(object())
    with pytest.raises(ValueError, match="`track` 'x9'"):
        seajax.identified_task(m, output_names=("x1", "x2"), track="x9")
    with pytest.raises(ValueError, match="straight through"):
        seajax.identified_task(dataclasses.replace(m, D=np.ones((2, 1))))
    with pytest.raises(ValueError, match="`parametrisation`"):
        seajax.identified_task(m, parametrisation="diag")
    with pytest.raises(ValueError, match="`noise_cov` is zero"):
        seajax.identified_task(dataclasses.replace(m, noise_cov=np.zeros((2, 2))))
    t = seajax.identified_task(m, output_names=("a", "b"))
    assert t.sensors is None
    drive = seajax.pso_lqr_task(plant="stepper")
    with pytest.raises(ValueError, match="not states of the SEA"):
        seajax.verify_on_drive(t, t.gain(jnp.array([30.0, 2.0])).K, drive)
    with pytest.raises(ValueError, match="`duration`"):
        seajax.bench_record(drive, key=jr.PRNGKey(0), duration=0.0)
    with pytest.raises(ValueError, match="`dither`"):
        seajax.bench_record(drive, key=jr.PRNGKey(0), dither=float("nan"))


def _model_file(tmp_path):
    path = tmp_path / "bench_models.npz"
    save_models(path, {"ss": _true_model()}, dt=DT, input_names=("F_m",),
                output_names=("x1", "x2"), input_units=("N",), output_units=("m", "m"))  # fmt: skip
    return path


@pytest.mark.slow
def test_cli_tune_on_a_model_file(tmp_path, capsys):
    f, out, ctrl = _model_file(tmp_path), tmp_path / "t.json", tmp_path / "c.json"
    rc = cli.main(["tune", "--model", str(f), "--iters", "5", "--json", str(out),
                   "--export", str(ctrl)])  # fmt: skip
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["family"] == "ss" and d["track"] == "x2" and d["control"] == "F_m"
    assert d["ok"] and d["evaluations"] == 50 and d["verified_on"] is None
    assert np.shape(d["K"]) == (1, 5) and d["model_cost"] > 0
    assert seajax.load_json(ctrl).n_x == 5
    assert "on the identified 'ss' model" in capsys.readouterr().out


def test_cli_tune_model_errors_name_the_file(tmp_path, capsys):
    assert cli.main(["tune", "--model", str(tmp_path / "none.npz")]) == 2
    assert "none.npz" in capsys.readouterr().err
    f = _model_file(tmp_path)
    assert cli.main(["tune", "--model", str(f), "--track", "v9"]) == 2
    assert "v9" in capsys.readouterr().err
    assert cli.main(["tune", "--track", "x2"]) == 2
    assert "--track needs --model" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_tune_on_a_model_file_verified_on_the_drive(tmp_path, capsys):
    f, out = _model_file(tmp_path), tmp_path / "t.json"
    rc = cli.main(["tune", "--model", str(f), "--iters", "5", "--plant", "stepper",
                   "--json", str(out)])  # fmt: skip
    assert rc == 0
    d = json.loads(out.read_text())
    for k in ("stepper_ise", "bryson_stepper_ise", "safe", "violations",
              "peak_interaction_force_N", "max_motor_speed_rpm", "bandwidth_Hz"):  # fmt: skip
        assert k in d, k
    assert d["verified_on"] == "stepper" and d["stepper_ise"] > 0
    assert isinstance(d["safe"], bool) and d["safe"] == (d["violations"] == [])


def test_discrete_bandwidth_of_a_first_order_loop_is_the_closed_form():
    """x+ = a x + (1 - a) r: |G| = L = 10^(-3/20) where
    cos(w dt) = (1 + a^2 - (1 - a)^2 / L^2) / 2a."""
    from seajax._design.safety import bandwidth

    a, dt = 0.95, 1e-3
    L = 10 ** (-3 / 20)
    w = np.arccos((1 + a**2 - (1 - a) ** 2 / L**2) / (2 * a)) / dt
    f = bandwidth(jnp.array([[a]]), jnp.array([1 - a]), jnp.array([1.0]), dt=dt)
    assert_close(f, w / (2 * np.pi), rtol=1e-9, atol=0, what="bandwidth (Hz)")


def test_write_csv_round_trips_through_load_csv(tmp_path):
    from seajax.ident import IOData, load_csv, write_csv

    rng = np.random.default_rng(0)
    d = IOData(rng.normal(size=(50, 1)), rng.normal(size=(50, 2)) * 1e-3, 1e-3,
               input_names=("F_m",), output_names=("x1", "x2"))  # fmt: skip
    path = write_csv(d, tmp_path / "r.csv")
    back = load_csv(path, inputs=["F_m"], outputs=["x1", "x2"], time="t")
    assert_close(back.u, d.u, rtol=0, atol=0, what="u")
    assert_close(back.y, d.y, rtol=0, atol=0, what="y")
    assert back.dt == pytest.approx(1e-3, rel=1e-12)
    with pytest.raises(ValueError, match="column names must differ"):
        write_csv(d, tmp_path / "s.csv", time="x1")


@pytest.mark.slow
def test_bench_record_is_the_drive_under_a_dithered_controller():
    """The record's force is what the drive applied and its outputs the drive's positions
    (plus the stated noise); same key, same record."""
    drive = seajax.pso_lqr_task(plant="stepper")
    r1 = seajax.bench_record(drive, key=jr.PRNGKey(1), duration=0.5, noise_std=0.0)
    r2 = seajax.bench_record(drive, key=jr.PRNGKey(1), duration=0.5, noise_std=0.0)
    assert r1.input_names == ("F_m",) and r1.output_names == ("x1", "x2")
    assert r1.n_samples == 501 and r1.dt == pytest.approx(1e-3)
    assert_close(r1.y, r2.y, rtol=0, atol=0, what="same key")
    u = np.asarray(r1.u)[:, 0]
    assert np.max(np.abs(u)) <= float(drive.force_limit) + 1e-9
    # the dither's +-2 N flips show in the applied force
    assert np.std(np.diff(u)) > 0.5
    # the holding loop keeps the SEA inside its stroke and near the references (2 cm)
    assert np.max(np.abs(np.asarray(r1.y))) < 0.05
    with pytest.raises(ValueError, match="`dither_hold`"):
        seajax.bench_record(drive, key=jr.PRNGKey(1), dither_hold=0)
