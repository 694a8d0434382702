"""Bad inputs to the plant (`SEAParams`, `simulate`, `integrate`, `linear_model`, `c2d`,
`lsim`, `SampledInput`, `motion_trials`, the elbow trajectories and the vector fields):
every case raises a clear error naming the argument and what it got.

The table walks the eager cases (`ValueError`/`TypeError` at the call) and the traced
ones (under `jit`/`vmap`/`grad` the values cannot be read at trace time: the check is an
`eqx.error_if` and raises a `RuntimeError` when the program runs).
"""

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

import seajax
from seajax._plant.linear import linear_field
from seajax._plant.simulate import integrate
from seajax._plant.stepper import stepper_field

P = seajax.SEAParams()
TS = jnp.linspace(0.0, 0.01, 6)  # a short horizon keeps every case fast
U = jnp.array([1.0, 0.0])  # a constant [F_m, F_load]
U_SAMPLES = jnp.tile(U, (6, 1))
TS_NONUNIFORM = jnp.array([0.0, 0.001, 0.003, 0.006, 0.008, 0.01])


def sim(*args, **kw):
    return lambda: seajax.simulate(*args, **kw)


def jit_sim_param(field, value, *, model="linear", drive="torque", u=U):
    """`simulate` under `jit` with one field of the params traced."""

    def f(v):
        return seajax.simulate(P.replace(**{field: v}), u, TS, model=model, drive=drive)

    return lambda: jax.block_until_ready(jax.jit(f)(value))


_FIELD_SHAPES = re.escape("m1 (2,), k (3,)")

CASES = [
    # --- solver settings (simulate and integrate) --------------------------------------
    (
        "rtol negative",
        sim(P, U, TS, rtol=-1e-8),
        ValueError,
        r"`rtol` must be a finite number >= 0; got -1e-08",
    ),
    (
        "atol negative",
        sim(P, U, TS, atol=-1e-10),
        ValueError,
        r"`atol` must be a finite number >= 0; got -1e-10",
    ),
    (
        "rtol nan",
        sim(P, U, TS, rtol=float("nan")),
        ValueError,
        r"`rtol` must be a finite number >= 0; got nan",
    ),
    (
        "rtol and atol zero",
        sim(P, U, TS, rtol=0.0, atol=0.0),
        ValueError,
        r"`rtol` and `atol` cannot both be 0",
    ),
    (
        "rtol negative, exact",
        sim(P, U_SAMPLES, TS, method="exact", rtol=-1.0),
        ValueError,
        r"`rtol` must be a finite number >= 0; got -1.0",
    ),
    (
        "max_steps zero",
        sim(P, U, TS, max_steps=0),
        ValueError,
        r"`max_steps` must be a positive int; got 0",
    ),
    (
        "max_steps negative",
        sim(P, U, TS, max_steps=-5),
        ValueError,
        r"`max_steps` must be a positive int; got -5",
    ),
    (
        "max_steps float",
        sim(P, U, TS, max_steps=10.5),
        ValueError,
        r"`max_steps` must be a positive int; got 10.5",
    ),
    (
        "dt0 negative",
        sim(P, U, TS, dt0=-1e-4),
        ValueError,
        r"`dt0` must be a finite number > 0 \(or None\); got -0.0001",
    ),
    (
        "integrate rtol negative",
        lambda: integrate(lambda t, x, a: -x, jnp.ones(1), TS, rtol=-1.0),
        ValueError,
        r"`rtol` must be a finite number >= 0; got -1.0",
    ),
    (
        "integrate max_steps zero",
        lambda: integrate(lambda t, x, a: -x, jnp.ones(1), TS, max_steps=0),
        ValueError,
        r"`max_steps` must be a positive int; got 0",
    ),
    # --- output times ------------------------------------------------------------------
    (
        "ts decreasing",
        sim(P, U, TS[::-1]),
        ValueError,
        r"`ts` must be increasing; got ts\[0\]=0.01 >= ts\[1\]=0.008",
    ),
    (
        "ts not monotonic",
        sim(P, U, jnp.array([0.0, 0.02, 0.01])),
        ValueError,
        r"`ts` must be increasing; got ts\[1\]=0.02 >= ts\[2\]=0.01",
    ),
    (
        "ts repeated time",
        sim(P, U, jnp.array([0.0, 0.01, 0.01])),
        ValueError,
        r"`ts` must be increasing; got ts\[1\]=0.01 >= ts\[2\]=0.01",
    ),
    (
        "ts non-finite",
        sim(P, U, jnp.array([0.0, jnp.nan, 0.01])),
        ValueError,
        r"`ts` must be finite; got .*nan",
    ),
    (
        "ts empty",
        sim(P, U, jnp.zeros(0)),
        ValueError,
        r"`ts` must be a non-empty 1-D array of output times; got shape \(0,\)",
    ),
    (
        "ts 2-D",
        sim(P, U, TS[:, None]),
        ValueError,
        r"`ts` must be a non-empty 1-D array of output times; got shape \(6, 1\)",
    ),
    (
        "ts scalar",
        sim(P, U, 0.01),
        ValueError,
        r"`ts` must be a non-empty 1-D array of output times; got shape \(\)",
    ),
    (
        "ts empty, exact",
        sim(P, jnp.zeros((0, 2)), jnp.zeros(0), method="exact"),
        ValueError,
        r"`ts` must be a non-empty 1-D array of output times; got shape \(0,\)",
    ),
    (
        "ts decreasing, exact",
        sim(P, U_SAMPLES, TS[::-1], method="exact"),
        ValueError,
        r"`ts` must be increasing; got ts\[0\]=0.01 >= ts\[1\]=0.008",
    ),
    (
        "integrate ts 2-D",
        lambda: integrate(lambda t, x, a: x, jnp.zeros(1), jnp.zeros((2, 2))),
        ValueError,
        r"`ts` must be a non-empty 1-D array of output times; got shape \(2, 2\)",
    ),
    (
        "integrate ts decreasing",
        lambda: integrate(lambda t, x, a: -x, jnp.ones(1), TS[::-1]),
        ValueError,
        r"`ts` must be increasing; got ts\[0\]=0.01 >= ts\[1\]=0.008",
    ),
    # --- inputs ------------------------------------------------------------------------
    (
        "callable returns (3,)",
        sim(P, lambda t: jnp.zeros(3), TS),
        ValueError,
        r"`inputs` \(a callable\) must return shape \(2,\) \[F_m, F_load\] for model='linear'; "
        r"got shape \(3,\)",
    ),
    (
        "callable returns scalar",
        sim(P, lambda t: jnp.sin(t), TS),
        ValueError,
        r"`inputs` \(a callable\) must return shape \(2,\) .*; got shape \(\)",
    ),
    (
        "callable returns (1, 2)",
        sim(P, lambda t: jnp.zeros((1, 2)), TS),
        ValueError,
        r"`inputs` \(a callable\) must return shape \(2,\) .*; got shape \(1, 2\)",
    ),
    (
        "callable returns (2,), microstep",
        sim(P, lambda t: jnp.zeros(2), TS, model="stepper", drive="microstep"),
        ValueError,
        r"must return shape \(3,\) \[omega_cmd, duty, F_load\] for model='stepper', "
        r"drive='microstep'; got shape \(2,\)",
    ),
    (
        "callable returns (3,), torque",
        sim(P, lambda t: jnp.zeros(3), TS, model="stepper"),
        ValueError,
        r"must return shape \(2,\) \[F_cmd, F_load\] for model='stepper', drive='torque'; "
        r"got shape \(3,\)",
    ),
    (
        "constant input wrong length",
        sim(P, jnp.zeros(3), TS),
        ValueError,
        r"`inputs` samples must have shape \(len\(input_ts\), 2\) \(or \(2,\) for a constant\); "
        r"got \(3,\)",
    ),
    (
        "input samples wrong width",
        sim(P, jnp.zeros((6, 3)), TS),
        ValueError,
        r"`inputs` samples must have shape \(len\(input_ts\), 2\).*; got \(6, 3\)",
    ),
    (
        "input samples count",
        sim(P, jnp.zeros((4, 2)), TS),
        ValueError,
        "`inputs` has 4 samples but the input grid has 6 times",
    ),
    (
        "input_ts decreasing",
        sim(P, U_SAMPLES, TS, input_ts=TS[::-1]),
        ValueError,
        r"`input_ts` must be non-decreasing; got input_ts\[0\]=0.01 > input_ts\[1\]=0.008",
    ),
    (
        "input_ts 2-D",
        sim(P, U_SAMPLES, TS, input_ts=TS[:, None]),
        ValueError,
        r"`input_ts` must be a non-empty 1-D array of sample times; got shape \(6, 1\)",
    ),
    (
        "input_ts non-finite",
        sim(P, U_SAMPLES[:3], TS, input_ts=jnp.array([0, jnp.inf, 1])),
        ValueError,
        r"`input_ts` must be finite",
    ),
    (
        "input_ts with a callable",
        sim(P, lambda t: U, TS, input_ts=TS),
        ValueError,
        r"`input_ts` is only used with sampled `inputs`; got a callable `inputs`",
    ),
    (
        "exact, constant input",
        sim(P, U, TS, method="exact"),
        ValueError,
        r"`method='exact'` needs `inputs` sampled on `ts`, shape \(6, 2\); got \(2,\)",
    ),
    (
        "exact, callable",
        sim(P, lambda t: U, TS, method="exact"),
        ValueError,
        r"`method='exact'` needs model='linear' and input samples on `ts`",
    ),
    (
        "exact, stepper",
        sim(P, U_SAMPLES, TS, model="stepper", method="exact"),
        ValueError,
        r"`method='exact'` needs model='linear'.*; got model='stepper'",
    ),
    # --- configuration -----------------------------------------------------------------
    (
        "model",
        sim(P, U, TS, model="rigid"),
        ValueError,
        r"`model` must be one of \('linear', 'stepper'\); got 'rigid'",
    ),
    (
        "drive",
        sim(P, U, TS, model="stepper", drive="servo"),
        ValueError,
        r"`drive` must be one of \['microstep', 'torque'\]; got 'servo'",
    ),
    (
        "hold",
        sim(P, U, TS, hold="cubic"),
        ValueError,
        r"`hold` must be 'zoh' or 'foh'; got 'cubic'",
    ),
    (
        "method",
        sim(P, U, TS, method="rk4"),
        ValueError,
        r"`method` must be 'diffrax' or 'exact'; got 'rk4'",
    ),
    (
        "x0 shape",
        sim(P, U, TS, x0=jnp.zeros(3)),
        ValueError,
        r"`x0` must have shape \(4,\) for model='linear'; got \(3,\)",
    ),
    (
        "x0 shape, stepper",
        sim(P, U, TS, model="stepper", x0=jnp.zeros(4)),
        ValueError,
        r"`x0` must have shape \(7,\) for model='stepper'; got \(4,\)",
    ),
    (
        "params not SEAParams",
        sim({"m1": 0.2}, U, TS),
        TypeError,
        r"`params` must be a SEAParams; got dict",
    ),
    (
        "linear_model params not SEAParams",
        lambda: seajax.linear_model((0.2, 0.2)),
        TypeError,
        r"`params` must be a SEAParams; got tuple",
    ),
    # --- batched params without vmap ---------------------------------------------------
    (
        "simulate, stacked params",
        sim(seajax.SEAParams.stack([P, P]), U, TS),
        ValueError,
        r"`params` is batched: simulate takes one actuator.*every field \(m1, m2, m3, \.\.\.\) has "
        r"shape \(2,\).*use `jax.vmap`",
    ),
    (
        "simulate, mixed batch sizes",
        sim(P.replace(k=jnp.array([1e4, 2e4, 3e4]), m1=jnp.array([0.2, 0.3])), U, TS),
        ValueError,
        rf"`params` is batched.*{_FIELD_SHAPES}.*batch sizes differ.*`jax.vmap`",
    ),
    (
        "simulate stepper, one batched field",
        sim(P.replace(inductance=jnp.array([1e-3, 2e-3])), U, TS, model="stepper"),
        ValueError,
        r"`params` is batched: simulate takes one actuator.*inductance \(2,\).*`jax.vmap`",
    ),
    (
        "simulate exact, batched",
        sim(seajax.SEAParams.stack([P, P]), U_SAMPLES, TS, method="exact"),
        ValueError,
        r"`params` is batched: simulate takes one actuator",
    ),
    (
        "linear_model, stacked params",
        lambda: seajax.linear_model(seajax.SEAParams.stack([P, P])),
        ValueError,
        r"`params` is batched: linear_model takes one actuator.*every field .* has shape "
        r"\(2,\).*`jax.vmap`",
    ),
    (
        "linear_model, mixed batch sizes",
        lambda: seajax.linear_model(
            P.replace(k=jnp.array([1e4, 2e4, 3e4]), m1=jnp.array([0.2, 0.3]))
        ),
        ValueError,
        rf"{_FIELD_SHAPES}.*batch sizes differ",
    ),
    # --- SEAParams on construction (eager) ---------------------------------------------
    (
        "m1 negative",
        lambda: seajax.SEAParams(m1=-0.2),
        ValueError,
        "SEAParams.m1 must be > 0; got -0.2",
    ),
    ("k zero", lambda: seajax.SEAParams(k=0.0), ValueError, "SEAParams.k must be > 0; got 0.0"),
    (
        "c1 negative",
        lambda: seajax.SEAParams(c1=-0.01),
        ValueError,
        "SEAParams.c1 must be >= 0; got -0.01",
    ),
    (
        "m2 nan",
        lambda: seajax.SEAParams(m2=float("nan")),
        ValueError,
        "SEAParams.m2 must be finite; got nan",
    ),
    (
        "efficiency above 1",
        lambda: seajax.SEAParams(efficiency=1.5),
        ValueError,
        r"SEAParams.efficiency must be in \(0, 1\]; got 1.5",
    ),
    (
        "stroke order",
        lambda: seajax.SEAParams(stroke_min=0.1, stroke_max=0.0),
        ValueError,
        "SEAParams.stroke_min must be < stroke_max; got 0.1 and 0.0",
    ),
    (
        "n_r zero",
        lambda: seajax.SEAParams(n_r=0),
        ValueError,
        "SEAParams.n_r must be a positive int; got 0",
    ),
    (
        "replace unknown field",
        lambda: P.replace(stiffness=1.0),
        ValueError,
        r"SEAParams has no field\(s\) \['stiffness'\]",
    ),
    (
        "stack empty",
        lambda: seajax.SEAParams.stack([]),
        ValueError,
        "needs at least one SEAParams; got an empty list",
    ),
    # params that bypassed construction (tree_map: optimiser updates) are checked at use
    (
        "tree_map'd negative mass, simulate",
        sim(jax.tree_util.tree_map(lambda x: -x, P), U, TS),
        ValueError,
        "SEAParams.m1 must be > 0; got -0.2",
    ),
    (
        "tree_map'd negative mass, linear_model",
        lambda: seajax.linear_model(jax.tree_util.tree_map(lambda x: -x, P)),
        ValueError,
        "SEAParams.m1 must be > 0; got -0.2",
    ),
    # --- motion trials, elbow trajectories, stepper and linear fields -----------------
    (
        "motion_trials n_samples 1",
        lambda: seajax.motion_trials(P, n_samples=1),
        ValueError,
        r"`n_samples` must be an int >= 2; got 1",
    ),
    (
        "motion_trials duration zero",
        lambda: seajax.motion_trials(P, duration=0.0),
        ValueError,
        r"`duration` must be a finite number > 0, s; got 0.0",
    ),
    (
        "motion_trials ramp negative",
        lambda: seajax.motion_trials(P, ramp=-0.05),
        ValueError,
        r"`ramp` must be a finite number > 0, s; got -0.05",
    ),
    (
        "motion_trials duty above 1",
        lambda: seajax.motion_trials(P, duty=1.5),
        ValueError,
        r"`duty` must be in \[0, 1\]; got 1.5",
    ),
    (
        "motion_trials stiffness zero",
        lambda: seajax.motion_trials(P, trials=[(0.0, 150.0)]),
        ValueError,
        r"`trials` must hold finite \(k > 0, rpm\) pairs",
    ),
    (
        "motion_trials trials shape",
        lambda: seajax.motion_trials(P, trials=[1.0, 2.0]),
        ValueError,
        r"`trials` must be a sequence of \(k, rpm\) pairs; got shape \(2,\)",
    ),
    (
        "min_jerk_elbow duration zero",
        lambda: seajax.min_jerk_elbow(0.5, duration=0.0),
        ValueError,
        r"`duration` must be a finite number > 0, s; got 0.0",
    ),
    (
        "sinusoidal_elbow period negative",
        lambda: seajax.sinusoidal_elbow(0.5, period=-2.0),
        ValueError,
        r"`period` must be a finite number > 0, s; got -2.0",
    ),
    (
        "stepper_initial_state mech shape",
        lambda: seajax.stepper_initial_state(P, jnp.zeros(3)),
        ValueError,
        r"`mech` must have shape \(4,\) \(\[x1, v1, x2, v2\]\); got \(3,\)",
    ),
    (
        "stepper_field x shape",
        lambda: stepper_field(0.0, jnp.zeros(4), jnp.zeros(2), P),
        ValueError,
        r"`x` must have shape \(7,\) \(the stepper state\); got \(4,\)",
    ),
    (
        "stepper_field u shape",
        lambda: stepper_field(0.0, jnp.zeros(7), jnp.zeros(2), P, drive="microstep"),
        ValueError,
        r"`u` must have shape \(3,\) for drive='microstep'; got \(2,\)",
    ),
    (
        "stepper_field drive",
        lambda: stepper_field(0.0, jnp.zeros(7), jnp.zeros(2), P, drive="servo"),
        ValueError,
        r"`drive` must be one of \['microstep', 'torque'\]; got 'servo'",
    ),
    (
        "linear_field shapes",
        lambda: linear_field(0.0, jnp.zeros(4), jnp.zeros(3), P),
        ValueError,
        r"`x` and `u` must have shapes \(4,\) and \(2,\); got \(4,\) and \(3,\)",
    ),
    (
        "output_matrices outputs",
        lambda: seajax.output_matrices("speeds"),
        ValueError,
        r"`outputs` must be one of \['deflection', 'full', 'positions', 'velocities'\]; "
        r"got 'speeds'",
    ),
    # --- signals and discretisation ----------------------------------------------------
    (
        "SampledInput ts decreasing",
        lambda: seajax.SampledInput(jnp.array([1.0, 0.0]), jnp.zeros((2, 1))),
        ValueError,
        r"`ts` must be non-decreasing; got ts\[0\]=1.0 > ts\[1\]=0.0",
    ),
    (
        "SampledInput values shape",
        lambda: seajax.SampledInput(TS, jnp.zeros((5, 1))),
        ValueError,
        r"`values` must have shape \(len\(ts\), n_u\)",
    ),
    (
        "SampledInput hold",
        lambda: seajax.SampledInput(TS, jnp.zeros((6, 1)), hold="spline"),
        ValueError,
        r"`hold` must be 'zoh' or 'foh'; got 'spline'",
    ),
    (
        "c2d A not square",
        lambda: seajax.c2d(jnp.zeros((3, 4)), jnp.zeros((3, 1)), 1e-3),
        ValueError,
        r"`A` must be square \(n_x, n_x\); got shape \(3, 4\)",
    ),
    (
        "c2d B rows",
        lambda: seajax.c2d(jnp.zeros((4, 4)), jnp.zeros((3, 1)), 1e-3),
        ValueError,
        r"`B` must have shape \(n_x, n_u\) = \(4, n_u\); got \(3, 1\)",
    ),
    (
        "c2d method",
        lambda: seajax.c2d(jnp.zeros((4, 4)), jnp.zeros((4, 1)), 1e-3, method="tustin"),
        ValueError,
        r"`method` must be 'zoh' or 'foh'; got 'tustin'",
    ),
    (
        "lsim u shape",
        lambda: seajax.lsim(*seajax.linear_model(P), jnp.zeros((6, 3)), 1e-3),
        ValueError,
        r"`u` must have shape \(times, n_u=2\); got \(6, 3\)",
    ),
    (
        "lsim hold",
        lambda: seajax.lsim(*seajax.linear_model(P), U_SAMPLES, 1e-3, hold="cubic"),
        ValueError,
        r"`hold` must be 'zoh' or 'foh'; got 'cubic'",
    ),
    (
        "lsim dt negative",
        lambda: seajax.lsim(*seajax.linear_model(P), U_SAMPLES, -1e-3),
        ValueError,
        r"`dt` must be > 0 and finite; got -0.001",
    ),
    (
        "lsim dt per step, wrong length",
        lambda: seajax.lsim(*seajax.linear_model(P), U_SAMPLES, jnp.full(3, 1e-3)),
        ValueError,
        r"`dt` must be a scalar or one step per sample interval, shape \(5,\); got \(3,\)",
    ),
    # --- traced values: the checks that survive jit (RuntimeError when run) ------------
    (
        "jit: m1 negative",
        jit_sim_param("m1", -0.2),
        RuntimeError,
        "SEAParams.m1 must be finite and > 0",
    ),
    ("jit: k zero", jit_sim_param("k", 0.0), RuntimeError, "SEAParams.k must be finite and > 0"),
    (
        "jit: c2 negative",
        jit_sim_param("c2", -1.0),
        RuntimeError,
        "SEAParams.c2 must be finite and >= 0",
    ),
    (
        "jit: m3 nan",
        jit_sim_param("m3", jnp.nan),
        RuntimeError,
        "SEAParams.m3 must be finite and > 0",
    ),
    (
        "jit: stepper, inductance negative",
        jit_sim_param("inductance", -1e-3, model="stepper"),
        RuntimeError,
        "SEAParams.inductance must be finite and > 0",
    ),
    (
        "jit: stepper, efficiency above 1",
        jit_sim_param("efficiency", 1.5, model="stepper"),
        RuntimeError,
        r"SEAParams.efficiency must be finite and in \(0, 1\]",
    ),
    (
        "jit: stepper, stroke_max below stroke_min",
        jit_sim_param("stroke_max", -0.2, model="stepper"),
        RuntimeError,
        "SEAParams.stroke_min must be < stroke_max",
    ),
    (
        "jit: exact, m2 negative",
        lambda: jax.jit(lambda m: seajax.simulate(P.replace(m2=m), U_SAMPLES, TS, method="exact"))(
            -0.2
        ),
        RuntimeError,
        "SEAParams.m2 must be finite and > 0",
    ),
    (
        "jit: linear_model, m1 negative",
        lambda: jax.jit(lambda m: seajax.linear_model(P.replace(m1=m)).A)(-0.2),
        RuntimeError,
        "SEAParams.m1 must be finite and > 0",
    ),
    (
        "jit: linear_model include_rotor, lead negative",
        lambda: jax.jit(lambda v: seajax.linear_model(P.replace(lead=v), include_rotor=True).B)(
            -8e-3
        ),
        RuntimeError,
        "SEAParams.lead must be finite and > 0",
    ),
    (
        "filter_jit: m1 negative",
        lambda: eqx.filter_jit(lambda m: seajax.simulate(seajax.SEAParams(m1=m), U, TS))(
            jnp.asarray(-0.2)
        ),
        RuntimeError,
        "SEAParams.m1 must be finite and > 0",
    ),
    (
        "vmap: one bad mass in the batch",
        lambda: jax.vmap(lambda m: seajax.simulate(P.replace(m1=m), U, TS))(jnp.array([0.2, -0.2])),
        RuntimeError,
        "SEAParams.m1 must be finite and > 0",
    ),
    (
        "grad: negative stiffness",
        lambda: jax.grad(lambda k: seajax.simulate(P.replace(k=k), U, TS)[-1, 2])(-5e4),
        RuntimeError,
        "SEAParams.k must be finite and > 0",
    ),
    (
        "jit: traced decreasing ts",
        lambda: jax.jit(lambda ts: seajax.simulate(P, U, ts))(TS[::-1]),
        RuntimeError,
        r"`ts` must be finite and increasing; `ts` is traced",
    ),
    (
        "jit: integrate, traced non-monotonic ts",
        lambda: jax.jit(lambda ts: integrate(lambda t, x, a: -x, jnp.ones(1), ts))(
            jnp.array([0.0, 0.02, 0.01])
        ),
        RuntimeError,
        r"`ts` must be finite and increasing; `ts` is traced",
    ),
    (
        "jit: exact, traced non-uniform ts",
        lambda: jax.jit(lambda ts: seajax.simulate(P, U_SAMPLES, ts, method="exact"))(
            TS_NONUNIFORM
        ),
        RuntimeError,
        r"`ts` must be uniformly spaced for method='exact' when `ts` is traced",
    ),
]


@pytest.mark.parametrize("name,call,exc,match", CASES, ids=[c[0] for c in CASES])
def test_bad_input_raises(name, call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_table_covers_every_kind():
    # the table is the documented error contract: keep its size visible
    assert len(CASES) == len({c[0] for c in CASES}), "duplicate case names"
    eager = [c for c in CASES if c[2] in (ValueError, TypeError)]
    traced = [c for c in CASES if c[2] is RuntimeError]
    assert len(eager) >= 86 and len(traced) >= 16, (len(eager), len(traced))


# --- the good inputs next to the bad ones: the checks must not break them ---------------


@pytest.mark.parametrize("hold", ["zoh", "foh"])
@pytest.mark.slow
def test_exact_method_non_uniform_ts_is_exact(hold):
    """Concrete non-uniform `ts`: the exact path discretises every step with its own dt
    (before, the first step was used for every step: 29x off here). Oracle: SciPy's
    DOP853 interval by interval on the held (zoh) or interpolated (foh) input."""
    p = P.replace(c1=0.5, c2=1.0)
    A, B = (np.asarray(m) for m in seajax.linear_model(p))
    ts = np.array([0.0, 0.001, 0.004, 0.005, 0.011, 0.02, 0.021, 0.035])
    u = np.stack([np.sin(300 * ts) + 1.0, np.cos(100 * ts)], axis=1)
    ref = [np.zeros(4)]
    for k in range(len(ts) - 1):
        t0, t1 = ts[k], ts[k + 1]
        if hold == "zoh":
            uk = lambda t, k=k: u[k]
        else:
            uk = lambda t, k=k, t0=t0, t1=t1: u[k] + (t - t0) / (t1 - t0) * (u[k + 1] - u[k])
        sol = scipy.integrate.solve_ivp(
            lambda t, x, uk=uk: A @ x + B @ uk(t),
            (t0, t1),
            ref[-1],
            method="DOP853",
            rtol=1e-12,
            atol=1e-16,
        )
        ref.append(sol.y[:, -1])
    ref = np.stack(ref)
    xe = seajax.simulate(p, u, ts, hold=hold, method="exact")
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(xe, ref, rtol=0, atol=1e-8 * scale)


def test_exact_method_uniform_ts_under_jit():
    # traced but uniform `ts` (linspace rounding is far inside the 1e-9 tolerance) passes
    # and equals the concrete path
    ts = jnp.linspace(0.0, 0.05, 51)
    u = jnp.stack([jnp.sin(100 * ts), jnp.ones(51)], axis=1)
    xj = jax.jit(lambda t: seajax.simulate(P, u, t, method="exact"))(ts)
    xc = seajax.simulate(P, u, ts, method="exact")
    np.testing.assert_allclose(xj, xc, rtol=1e-12, atol=1e-14 * float(jnp.max(jnp.abs(xc))))


def test_lsim_per_step_dt_matches_uniform():
    A, B = seajax.linear_model(P.replace(c1=0.5))
    u = jnp.stack([jnp.sin(jnp.arange(8.0)), jnp.ones(8)], axis=1)
    x_uniform = seajax.lsim(A, B, u, 1e-3, hold="foh")
    x_steps = seajax.lsim(A, B, u, jnp.full(7, 1e-3), hold="foh")
    np.testing.assert_allclose(x_steps, x_uniform, rtol=1e-12, atol=1e-18)


@pytest.mark.slow
def test_vmap_over_stacked_params_is_the_fix_the_message_names():
    batch = seajax.SEAParams.stack([P, P.replace(k=1e5)])
    xs = jax.vmap(lambda p: seajax.simulate(p, U, TS, rtol=1e-10, atol=1e-13))(batch)
    x0 = seajax.simulate(P, U, TS, rtol=1e-10, atol=1e-13)
    x1 = seajax.simulate(P.replace(k=1e5), U, TS, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(xs, jnp.stack([x0, x1]), rtol=1e-9, atol=1e-15)
    lms = jax.vmap(seajax.linear_model)(batch)
    assert lms.A.shape == (2, 4, 4)
    np.testing.assert_allclose(lms.A[1], seajax.linear_model(P.replace(k=1e5)).A, rtol=1e-15)


def test_good_params_pass_under_jit_vmap_grad():
    # the run-time checks are identities for valid params, gradients included (the
    # diffrax path under jit/vmap/grad: tests/test_plant.py::test_jit_vmap_grad_through_simulate)
    def a10(m):
        return seajax.linear_model(P.replace(m1=m), include_rotor=True).A[1, 0]

    ms = jnp.array([0.2, 0.3])
    np.testing.assert_allclose(jax.jit(jax.vmap(a10))(ms), [a10(0.2), a10(0.3)], rtol=1e-14)
    rho = 8e-3 / (2 * np.pi)
    m_eff = 0.2 + 0.4 * 5.4e-6 / rho**2
    assert float(jax.jit(jax.grad(a10))(0.2)) == pytest.approx(4 * 50e3 / m_eff**2, rel=1e-12)
