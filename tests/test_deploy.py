"""Deployable discrete LQG: continuous limit, JSON round trip, discrete vs continuous plant,
and the C header compiled with gcc against the Python step."""

import json
import os
import shutil
import subprocess

import jax.numpy as jnp
import numpy as np
import pytest

import seajax
from seajax._design.deploy import controller_from_dict, controller_to_dict

P = seajax.SEAParams()
Q0 = jnp.diag(10.0 ** jnp.array([4.0, 0.0, 4.0, 0.0, 6.0]))
R0 = 1e-6 * jnp.eye(1)
DT = 1e-3
N = 300
# piecewise-constant inputs that switch on sample instants: sample-and-hold is then exact
SC_STEP = seajax.Scenario(
    reference=seajax.StepReference(amplitude=0.01, t_step=0.02),
    disturbances=(seajax.StepLoad(magnitude=5.0, t_step=0.15),),
)


@pytest.fixture(scope="module")
def ctrl():
    return seajax.discretize_lqg(P, Q0, R0, dt=DT)


@pytest.fixture(scope="module")
def exported(ctrl, tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    path = seajax.export_json(ctrl, d / "controller.json", metadata={"note": "test"})
    return d, path, seajax.load_json(path)


@pytest.mark.slow
def test_gains_tend_to_the_continuous_design():
    fine = seajax.discretize_lqg(P, Q0, R0, dt=1e-5)
    cont = seajax.sea_lqr(P, Q0, R0, include_rotor=True)
    Kd, Kc = np.asarray(fine.K), np.asarray(cont.K)
    # normwise: the x2-velocity gain is 4e-5 of the largest and converges last
    assert np.linalg.norm(Kd - Kc) < 0.01 * np.linalg.norm(Kc)


def test_json_round_trip_is_atomic_and_exact(ctrl, exported):
    d, path, loaded = exported
    assert [p.name for p in d.iterdir()] == ["controller.json"]  # no temporary left behind
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # seajax._io: the umask's mode
    data = json.loads(path.read_text())
    assert data["format"] == "seajax.discrete_lqg/1" and data["metadata"] == {"note": "test"}
    for name in ("Ad", "Bd", "C", "M", "K", "k_r", "C_int", "u_max", "dt"):
        assert np.array_equal(np.asarray(getattr(loaded, name)), np.asarray(getattr(ctrl, name)))
    assert float(loaded.limits.max_force) == pytest.approx(float(seajax.stall_force(P)), rel=1e-15)


@pytest.mark.slow
def test_exported_controller_on_continuous_plant_matches_discrete_loop(exported):
    _, _, c = exported
    design = seajax.discrete_closed_loop(P, c, SC_STEP, N)
    cont = seajax.discrete_closed_loop(P, c, SC_STEP, N, model="linear")  # diffrax, held u
    fine = seajax.discrete_closed_loop(P, c, SC_STEP, N, model="linear", method="exact", substeps=7)
    scale = float(jnp.max(jnp.abs(design.loop.x[:, 2])))
    assert float(jnp.max(jnp.abs(cont.loop.x - design.loop.x)[:, [0, 2]])) <= 1e-7 * scale
    assert float(jnp.max(jnp.abs(fine.loop.x - design.loop.x)[:, [0, 2]])) <= 1e-9 * scale
    assert float(jnp.max(jnp.abs(cont.loop.u - design.loop.u))) <= 1e-6 * float(
        jnp.max(jnp.abs(design.loop.u))
    )
    # and the design tracks: x2 heads to the set point, and the load is rejected
    assert abs(float(design.loop.x[-1, 2]) - 0.01) < 2e-3


def test_continuous_load_mismatch_is_small(exported):
    _, _, c = exported
    sc = seajax.Scenario(
        reference=seajax.StrokeReference(end=0.02, duration=0.3),
        disturbances=(seajax.ForearmLoad(profile="min_jerk", duration=0.3),),
    )
    design = seajax.discrete_closed_loop(P, c, sc, N)
    fine = seajax.discrete_closed_loop(P, c, sc, N, model="linear", method="exact", substeps=7)
    mis = float(jnp.max(jnp.abs(fine.loop.x[:, 2] - design.loop.x[:, 2])))
    # the design loop holds the load over a sample; the plant sees it continuously
    assert mis <= 0.01 * 0.02
    assert mis > 0.0


def _compile_and_run(c, tmp_path, ys, rs):
    header = seajax.export_c_header(c, tmp_path / "seajax_controller.h")
    rows = ",\n".join(f"{{{float(y[0])!r}, {float(y[1])!r}, {float(r)!r}}}" for y, r in zip(ys, rs))
    main = f"""#include <stdio.h>
#include "seajax_controller.h"
static const double DATA[{len(rs)}][3] = {{{rows}}};
int main(void) {{
    seajax_state s; int k;
    seajax_init(&s);
    for (k = 0; k < {len(rs)}; ++k) {{
        double y[2] = {{DATA[k][0], DATA[k][1]}};
        printf("%.17g\\n", seajax_step(&s, y, DATA[k][2]));
    }}
    return 0;
}}
"""
    (tmp_path / "main.c").write_text(main)
    exe = tmp_path / "main"
    out = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2",
                          str(tmp_path / "main.c"), "-o", str(exe), "-lm"],
                         capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 0, out.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
    return header, np.array([float(v) for v in run.stdout.split()])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_c_header_compiles_and_matches_python(ctrl, tmp_path):
    # a saturating limit so that the clip and the anti-windup branch run too
    c = seajax.discretize_lqg(P, Q0, R0, dt=DT, force_limit=8.0)
    res = seajax.discrete_closed_loop(P, c, SC_STEP, 120)
    header, u_c = _compile_and_run(c, tmp_path, np.asarray(res.y), np.asarray(res.loop.r))
    u_py = np.asarray(res.loop.u)
    assert np.abs(u_py).max() == pytest.approx(8.0)  # it saturated
    assert np.max(np.abs(u_c - u_py)) <= 1e-9 * np.abs(u_py).max()
    text = header.read_text()
    assert "#ifndef SEAJAX_CONTROLLER_H" in text and "static inline double seajax_step" in text
    syn = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fsyntax-only",
                          "-x", "c", str(header)], capture_output=True, text=True)  # fmt: skip
    assert syn.returncode == 0, syn.stderr


def test_design_model_is_the_engine_exact_path_and_noise_enters_the_sensors(ctrl):
    V = 1e-6 * np.random.default_rng(2).normal(size=(N + 1, 2))
    res = seajax.discrete_closed_loop(P, ctrl, SC_STEP, N, sensor_noise=V)
    ts = jnp.arange(N + 1) * ctrl.dt
    eng = seajax.simulate_closed_loop(
        P, ctrl, SC_STEP, ts, method="exact", include_rotor=True, sensor_noise=V
    )
    np.testing.assert_array_equal(np.asarray(res.loop.x), np.asarray(eng.x))
    np.testing.assert_allclose(res.y, np.asarray(res.loop.x) @ np.asarray(ctrl.C).T + V,
                               rtol=0, atol=1e-18)  # fmt: skip
    # the controller's own step, replayed eagerly on the recorded measurements (the loop
    # runs it compiled inside a scan: equal to rounding)
    xc, rows = ctrl.init(), []
    for k in range(N + 1):
        xc_n, u, v = ctrl.step(xc, res.y[k], res.loop.r[k])
        rows.append(np.r_[np.asarray(xc), float(u), float(v)])
        xc = xc_n
    got = np.column_stack([res.xc, res.loop.u, res.u_command])
    scale = np.abs(got).max(axis=0)  # gains near 1e8 amplify the rounding: 2e-13 seen
    np.testing.assert_allclose(np.array(rows) / scale, got / scale, rtol=0, atol=1e-11)


def test_errors(ctrl):
    with pytest.raises(ValueError, match="`dt` must be > 0"):
        seajax.discretize_lqg(P, Q0, R0, dt=0.0)
    with pytest.raises(ValueError, match="`Q` must have shape \\(5, 5\\)"):
        seajax.discretize_lqg(P, jnp.eye(4), R0, dt=DT)
    with pytest.raises(ValueError, match="`tracking` must be"):
        seajax.discretize_lqg(P, Q0, R0, dt=DT, tracking="none")
    with pytest.raises(ValueError, match="`prefix` must be"):
        seajax.c_header(ctrl, prefix="bad-name")
    with pytest.raises(ValueError, match="`data\\['format'\\]` must be"):
        controller_from_dict({**controller_to_dict(ctrl), "format": "other"})
    with pytest.raises(ValueError, match="`model` must be"):
        seajax.discrete_closed_loop(P, ctrl, SC_STEP, 3, model="rigid")
    with pytest.raises(ValueError, match="`n_steps` must be"):
        seajax.discrete_closed_loop(P, ctrl, SC_STEP, 0)
