"""Cell sources of the notebooks (built and executed by `_build.py`)."""

SETUP = '''
import os
import time

import seajax  # first: sets the XLA scheduler flag before JAX starts its backend
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import matplotlib.pyplot as plt

jax.config.update("jax_enable_x64", True)
QUICK = os.environ.get("SEAJAX_QUICK") == "1"  # CI runs every notebook in quick mode
print("seajax", seajax.__version__, "| jax", jax.__version__, "| quick mode:", QUICK)
'''

NB01 = [
    ("md", """
# 01 - The paper reproduced, step by step

*Modeling and Control of a Novel Design of Series Elastic Actuator for Upper Limb
Rehabilitation*: plant -> motion trials -> identification -> controllability -> LQR ->
PSO -> gradient refinement -> evaluation. `seajax reproduce` runs the same steps and
writes a report; here each step is shown with the library calls behind it.
Set `SEAJAX_QUICK=1` for reduced sizes.
"""),
    ("code", SETUP),
    ("md", """
## 1. The plant (Eqs. 12-20)

`SEAParams` holds every physical number in SI units; each field's docstring names its
source (a paper table, or a datasheet assumption where the paper is silent or
contradicts itself, paper_notes.md items 4-9). The linear model uses Eq. 12's passive damping
sign (paper_notes.md item 1) and keeps the load column of `B` (item 2).
"""),
    ("code", """
params = seajax.SEAParams()
A, B = seajax.linear_model(params)
print(np.array2string(np.asarray(A), precision=4))
print("eigenvalues:", np.round(np.linalg.eigvals(np.asarray(A)), 3))
"""),
    ("md", """
## 2. Motion trials (Table 2, Fig. 6)

The four trials (50/100 N/mm x 150/350 rpm) on the stepper model, open-loop
microstepping against the forearm load, in one `jax.vmap` call.
"""),
    ("code", """
trials = seajax.motion_trials(params, n_samples=101 if QUICK else 501)
fig, ax = plt.subplots(figsize=(6, 3.5))
for i in range(4):
    ax.plot(trials.ts, 1e3 * trials.stroke[i],
            label=f"{trials.stiffness[i] / 1e3:.0f} N/mm, {trials.speed_rpm[i]:.0f} rpm")
ax.set_xlabel("time (s)"); ax.set_ylabel("stroke (mm)"); ax.legend(); plt.show()
print("stroke at 1 s (mm):", np.round(1e3 * np.asarray(trials.final_stroke), 2))
"""),
    ("md", """
## 3. Identification (Table 6, Figs. 7, 8, 10)

A simulated experiment on the stepper model (inputs: commanded motor speed and PWM duty;
outputs: carriage and output velocities; paper_notes.md item 10), identified three ways:
subspace state space with a noise model, ARMAX by the prediction-error method, and the
2-15-2 network trained by Levenberg-Marquardt.
"""),
    ("code", """
from seajax import ident

t6 = ident.paper_table6(key=jr.PRNGKey(0), params=params, n_samples=1500 if QUICK else 4000,
                  nn_epochs=100 if QUICK else 3000)
print(t6.to_markdown())
figs = ident.paper_figures(t6)
figs["fig7"]
"""),
    ("md", "## 4. Controllability (Eq. 26)"),
    ("code", """
rep = seajax.sea_controllability(params)
print("rank", int(rep.rank), "of 4; condition number %.3g" % float(rep.condition))
"""),
    ("md", """
## 5. LQR, PSO and the paper's Table 7

The benchmark task (`docs/pso_lqr_task.md`): LQI on the end-effector position, a 20 mm set
point under the forearm load. With `Q = qI`, `R = r I` the gain depends only on `q/r`
(paper_notes.md item 14): the swarm searches a ridge.
"""),
    ("code", """
task = seajax.pso_lqr_task(params)
for q, r in [(1.0, 1.0), (1.0, 100.0), (100.0, 1.0), (3.0, 10.0), (30.0, 100.0)]:
    print(f"(q, r_w) = ({q:5.1f}, {r:5.1f})  fitness = {float(task.fitness(jnp.array([q, r]))):.5e}")
res = seajax.pso(task.fitness_batch, *task.bounds, key=jr.PRNGKey(0), n_particles=10,
                 n_iters=100 if QUICK else 1000, vectorized=True)
print("PSO best", np.asarray(res.best_position), "fitness %.5e" % float(res.best_fitness),
      "q/r = %.3f" % float(res.best_position[0] / res.best_position[1]))
"""),
    ("code", """
t7 = seajax.table7(params, key=jr.PRNGKey(0), n_iters=100 if QUICK else 1000,
                   refine_steps=30 if QUICK else 200, plants=("linear",), drive=False)
for name, v in t7.tuning.items():
    print(f"{name:22s} task cost {v['fitness']:.4e}   evaluations {v['evaluations']}")
seajax.plot_fig11(t7.traces, "linear")
"""),
    ("md", """
The tuned controllers are never worse than the default of their own search space on the
cost they were tuned for - the paper's Table 7 shows the opposite (paper_notes.md item 15). The
full comparison, on the stepper plant too and under every disturbance scenario, is in the
report written by `seajax reproduce`.

## 6. Tuning on the drive, inside the safety envelope

Gains tuned on the linear model overspeed and saturate the real drive. The same task on
the stepper plant (`plant="stepper"`: the gain run sampled at 1 kHz, the current loop,
back-emf and the voltage and force limits in the loop) with the safety envelope as a
constraint (Deb's feasibility rules, `safe=True`):
"""),
    ("code", """
drive = seajax.pso_lqr_task(params, plant="stepper", parametrisation="log_diag")
tuned = seajax.tune_on_drive(drive, key=jr.PRNGKey(0), n_particles=10 if QUICK else 20,
                             n_iters=5 if QUICK else 60)
print("safe on the drive:", tuned.safe, tuned.violations)
print("task cost on the drive %.4e, peak motor speed %.0f rpm, bandwidth %.2f Hz" % (
    tuned.cost, float(tuned.report.peak_speed) * 60 / (2 * np.pi), float(tuned.report.bandwidth)))
bryson = drive.report(drive.design.gain(seajax.bryson_log_weights(drive.design)).K)
print("LQR (Bryson) on the drive violates:", bryson.violations)
"""),
]

NB02 = [
    ("md", """
# 02 - Gradient tuning of the LQR weights

Gradients flow through the Riccati solution (implicit differentiation: one adjoint
Lyapunov solve, not an unrolled iteration) and through the closed loop: the exact
Stein-sum cost of the sampled linear loop, or the diffrax simulation. Here: check the
gradient against finite differences, then refine the weights with optax from Bryson's
rule and from the PSO's best.
"""),
    ("code", SETUP),
    ("code", """
task = seajax.pso_lqr_task(parametrisation="log_diag")   # log10 of diag(Q) and of R / 1e-6
p0 = seajax.bryson_log_weights(task)
f = jax.jit(lambda p: task.fitness(p))
g = jax.jit(jax.grad(lambda p: task.fitness(p)))(p0)
h = 1e-5
fd = np.array([(f(p0.at[i].add(h)) - f(p0.at[i].add(-h))) / (2 * h) for i in range(p0.size)])
print("Bryson start, cost %.4e" % float(f(p0)))
print("grad (implicit):   ", np.array2string(np.asarray(g), precision=4))
print("finite differences:", np.array2string(fd, precision=4))
"""),
    ("code", """
steps = 40 if QUICK else 300
p_b, res_b = seajax.refine_lqr(task, p0, max_steps=steps)
pso_res = seajax.pso(task.fitness_batch, *task.bounds, key=jr.PRNGKey(0), n_particles=10,
                     n_iters=50 if QUICK else 500, vectorized=True)
p_p, res_p = seajax.refine_lqr(task, pso_res.best_position, max_steps=steps)
fig, ax = plt.subplots(figsize=(6, 3.5))
for lab, r in [("from Bryson's rule", res_b), ("from the PSO best", res_p)]:
    hst = np.asarray(r.history); ax.semilogy(hst[np.isfinite(hst)], label=lab)
ax.axhline(float(pso_res.best_fitness), color="k", ls="--", lw=0.8, label="PSO best")
ax.set_xlabel("optax step"); ax.set_ylabel("task cost (s m^2)"); ax.legend(); plt.show()
print("PSO: %.4e after %d evaluations" % (float(pso_res.best_fitness), int(pso_res.n_evaluations)))
print("Bryson + gradient: %.4e after %d evaluations" % (float(res_b.cost), int(res_b.n_evaluations)))
print("PSO + gradient: %.4e" % float(res_p.cost))
"""),
    ("md", """
## Through the diffrax closed loop

The same weights, differentiated through the diffrax simulation of the closed loop
(`seajax.closed_loop(..., method="diffrax")`) - the general path, which also runs the
nonlinear stepper plant. Its gradient agrees with the exact path's.
"""),
    ("code", """
ts = jnp.linspace(0.0, 0.3 if QUICK else 1.0, 151 if QUICK else 501)
scen = seajax.Scenario(reference=seajax.StepReference(amplitude=0.02),
                       disturbances=(seajax.ForearmLoad(),))
params = seajax.SEAParams()

def ise(logw, method):
    Q, R = jnp.diag(10.0 ** logw[:5]), jnp.diag(10.0 ** logw[5:]) * 1e-6
    ctrl = seajax.sea_lqr(params, Q, R, throw=False)
    cl = seajax.closed_loop(params, ctrl, scen, ts, method=method)
    return jnp.trapezoid(cl.error ** 2, ts)

g_exact = jax.grad(ise)(p0, "exact")
g_dfx = jax.grad(ise)(p0, "diffrax")
print("exact  :", np.array2string(np.asarray(g_exact), precision=5))
print("diffrax:", np.array2string(np.asarray(g_dfx), precision=5))
"""),
]

NB03 = [
    ("md", """
# 03 - Vmapped PSO sweeps and design-space exploration

The swarm, the LQR and the closed-loop cost are pure JAX, so whole sweeps are one
compiled call: a PSO per spring stiffness, the motor speed against the stroke, robust
tuning over patients, and the whole design pipeline for a batch of actuators.
"""),
    ("code", SETUP),
    ("md", "## Stiffness x weights: one PSO per stiffness, all in one `vmap`"),
    ("code", """
ks = jnp.linspace(10e3, 200e3, 6 if QUICK else 24)           # N/m per spring (10-200 N/mm)

def tuned_cost(k, key):
    task = seajax.pso_lqr_task(seajax.SEAParams(k=k), parametrisation="log_diag")
    r = seajax.pso(task.fitness_batch, *task.bounds, key=key, n_particles=10,
                   n_iters=30 if QUICK else 200, vectorized=True)
    return r.best_fitness, r.best_position

t0 = time.perf_counter()
costs, pos = jax.jit(jax.vmap(tuned_cost))(ks, jr.split(jr.PRNGKey(0), ks.shape[0]))
print("%d swarms in %.1f s (compile included)" % (ks.shape[0], time.perf_counter() - t0))
plt.figure(figsize=(6, 3.5)); plt.semilogy(ks / 1e3, costs, "o-")
plt.xlabel("spring stiffness (N/mm)"); plt.ylabel("tuned task cost (s m^2)"); plt.show()
"""),
    ("md", "## Motor speed x stiffness: the stroke of the stepper actuator"),
    ("code", """
speeds = [100.0, 200.0, 350.0] if QUICK else [100.0, 150.0, 250.0, 350.0, 450.0]
grid = [(k, s) for k in (50e3, 100e3) for s in speeds]
tr = seajax.motion_trials(seajax.SEAParams(), trials=grid, n_samples=51, duration=0.5)
for (k, s), st in zip(grid, np.asarray(tr.final_stroke)):
    print(f"k = {k / 1e3:5.0f} N/mm, {s:5.0f} rpm -> stroke at 0.5 s {1e3 * st:6.2f} mm")
"""),
    ("md", """
## Robust tuning over patients, on the drive

Patients change the dynamics: the forearm's inertia, passive stiffness and damping on the
output plate, a spastic catch (`seajax.Patient`, `seajax.sample_patients`; sources in
`docs/patients.md`). Nominal: tuned for the paper's patient; robust: for the worst case
over a training batch; both scored on held-out patients.
"""),
    ("code", """
rob = seajax.tune_robust(key=jr.PRNGKey(1), mode="worst", n_train=3 if QUICK else 12,
                         n_holdout=3 if QUICK else 16, n_particles=6 if QUICK else 16,
                         n_iters=3 if QUICK else 30)
hn, hr = np.asarray(rob.holdout_nominal), np.asarray(rob.holdout_robust)
print("held-out patients: nominal mean %.3e worst %.3e, safe for %d of %d" % (
    hn.mean(), hn.max(), int(np.sum(rob.holdout_safe_nominal)), hn.size))
print("                   robust  mean %.3e worst %.3e, safe for %d of %d" % (
    hr.mean(), hr.max(), int(np.sum(rob.holdout_safe_robust)), hr.size))
"""),
    ("md", """
## The whole pipeline for a batch of designs

`design_pipeline` runs plant -> identification data -> fixed-order identification ->
LQR -> PSO -> evaluation for one `SEAParams`; `jax.vmap` batches it. Below: a batch of
designs in one compiled call against the same designs one by one.
"""),
    ("code", """
n = 4 if QUICK else 64
designs = jax.vmap(lambda k, m: seajax.SEAParams(k=k, m1=m))(
    jnp.linspace(20e3, 150e3, n), jnp.linspace(0.15, 0.3, n))
keys = jr.split(jr.PRNGKey(2), n)
run = jax.jit(jax.vmap(lambda p, key: seajax.design_pipeline(p, key=key, n_iters=20 if QUICK else 100)))
one = jax.jit(lambda p, key: seajax.design_pipeline(p, key=key, n_iters=20 if QUICK else 100))
jax.block_until_ready(run(designs, keys))
jax.block_until_ready(one(jax.tree_util.tree_map(lambda x: x[0], designs), keys[0]))
t0 = time.perf_counter(); out = jax.block_until_ready(run(designs, keys)); t_batch = time.perf_counter() - t0
t0 = time.perf_counter()
for i in range(n):
    jax.block_until_ready(one(jax.tree_util.tree_map(lambda x: x[i], designs), keys[i]))
t_loop = time.perf_counter() - t0
print(f"batch of {n}: {1e3 * t_batch / n:.1f} ms per design; one by one: {1e3 * t_loop / n:.1f} ms per design")
print("model error (rel.):", np.array2string(np.asarray(out.model_error)[:8], precision=2))
print("cost on the true plant / oracle:", np.array2string(np.asarray(out.cost_true / out.cost_oracle)[:8], precision=4))
"""),
]

NB04 = [
    ("md", """
# 04 - Identification on measured data

Two real records from the nonlinear system identification benchmarks (shipped in
`seajax/data/`, attribution in its README): EMPS, a ball-screw positioning drive under a
known PD position controller, and the cascaded tanks with overflow. Each is split
70/15/15 in time order and scored on the held-back last 15 %.
"""),
    ("code", SETUP),
    ("code", """
from seajax import ident

tanks = ident.load_cascaded_tanks()
tr, va, te = ident.split(tanks)
arx = ident.arx(tr, na=4, nb=4, detrend=True)
c_arx = ident.compare(arx, te, horizon=None, init_samples=15)
print("cascaded tanks, linear ARX(4,4) free run: RMSE %.3f V, fit %.1f %%"
      % (float(c_arx.scores.rmse[0]), float(c_arx.scores.fit[0])))
fig, ax = plt.subplots(figsize=(7, 3))
ax.plot(np.asarray(te.y)[:, 0], "k", lw=1, label="measured")
ax.plot(np.asarray(c_arx.yhat)[:, 0], label="ARX(4,4), free run")
ax.set_xlabel("sample (4 s)"); ax.set_ylabel("level (V)"); ax.legend(); plt.show()
"""),
    ("md", """
## All families, chosen on the validation block

`cascaded_tanks_study` fits ARX, ARMAX, N4SID, generic NARX networks and the two-tank
neural state-space model `ident.nss` (several configurations and seeds,
Levenberg-Marquardt on the free-run simulation error, early stopping on the validation
block), picks each family's member by its validation free-run RMSE, and scores it on the
held-back last block, whose pump input drops far below anything in the estimation data.
The generic NARX network wins on the validation block but extrapolates worse than the
linear model on the test block; the structured network (two tanks in series, monotone
outflows, pump flow linear in the voltage) holds outside the training range and beats
ARX on both.
"""),
    ("code", """
study = ident.cascaded_tanks_study(key=jr.PRNGKey(0), n_seeds=1 if QUICK else 3,
                                   epochs=30 if QUICK else None)
print(f"{'family':8s} {'validation RMSE (V)':>20s} {'test RMSE (V)':>14s} {'test fit %':>11s}")
for fam in ("arx", "armax", "n4sid", "nn", "nss"):
    r = study[fam]
    print(f"{fam:8s} {r['val']:20.3f} {r['test']:14.3f} {r['test_fit']:11.1f}")
print("published free-run RMSE on the benchmark's own validation record:", study["published_rmse_V"])
"""),
    ("md", """
## EMPS: the drive runs in closed loop

Position drifts in open-loop simulation, so the identified model is judged in closed
loop with the known PD controller, and on 100-step (100 ms) prediction.
"""),
    ("code", """
emps = ident.load_emps()
tr, va, te = ident.split(emps.data)
m = ident.n4sid(tr, 4, detrend=True)
qg = emps.qg[tr.n_samples + va.n_samples:]
q, vir = ident.closed_loop_pd(m, qg, kp=emps.kp, kv=emps.kv, q0=float(te.y[0, 0]))
y = np.asarray(te.y)[:, 0]
print("EMPS, subspace model in closed loop with the PD controller: fit %.2f %%, RMSE %.2e m"
      % (float(ident.fit_percent(y, q)), float(ident.rmse(y, q))))
c = ident.compare(m, te, horizon=100, init_samples=50)
print("EMPS, 100-step prediction: fit %.2f %%" % float(c.scores.fit[0]))
"""),
]

NB06 = [
    ("md", """
# 06 - The paper's pipeline on a bench record: identify, tune on the model, check on the drive

The paper identifies its actuator from input/output data and designs the LQR on the
model. Here the whole chain runs as a user with a bench would run it: a record of the
simulated stepper drive is written to CSV, `seajax identify` fits and saves the models,
`seajax tune --model` tunes the LQI on the identified model and runs the tuned
controller on the drive it came from. Set `SEAJAX_QUICK=1` for a shorter PSO.
"""),
    ("code", SETUP),
    ("md", """
## 1. The bench record

`seajax.bench_record` runs the drive in closed loop under a holding controller (LQR by
Bryson's rule), with random reference steps and a force dither, and records the applied
force `F_m` and the encoder positions `x1`, `x2` (1 um noise).
"""),
    ("code", """
import json
import subprocess
import tempfile
from pathlib import Path

from seajax import ident

work = Path(tempfile.mkdtemp(prefix="seajax_bench_"))
drive = seajax.pso_lqr_task(plant="stepper")  # the drive, its patient and envelope
record = seajax.bench_record(drive, key=jr.PRNGKey(0), duration=4.0)
csv = ident.write_csv(record, work / "bench.csv")
fig, ax = plt.subplots(2, 1, figsize=(8, 4), sharex=True)
ax[0].plot(record.t, record.u[:, 0]); ax[0].set_ylabel("F_m (N)")
ax[1].plot(record.t, 1e3 * record.y); ax[1].set_ylabel("x1, x2 (mm)"); ax[1].set_xlabel("t (s)")
plt.show()
"""),
    ("md", """
## 2. Identify from the CSV, through the command

The subspace model and ARX, scored on the held-back last 15 % of the record, saved with
their names, units and sample time.
"""),
    ("code", """
def run(*argv):
    out = subprocess.run(["seajax", *argv], capture_output=True, text=True)
    print(out.stdout[-2500:].replace(str(work), "<work>"))
    assert out.returncode == 0, out.stderr
    return out

ident_run = run("identify", str(csv), "--inputs", "F_m", "--outputs", "x1,x2", "--time", "t",
                "--model", "ss,arx", "--save", str(work / "bench.npz"))
"""),
    ("md", """
## 3. Tune on the identified model, check on the drive

The PSO-LQR task on the model (weights on its outputs, a Kalman filter from its noise
model), then the tuned controller on the stepper drive with the paper's patient and
forearm load.
"""),
    ("code", """
iters = "100" if QUICK else "1000"
run("tune", "--model", str(work / "bench.npz"), "--plant", "stepper", "--iters", iters,
    "--json", str(work / "tuned.json"), "--export", str(work / "controller.json"))
tuned = json.loads((work / "tuned.json").read_text())
for k in ("model_cost", "stepper_ise", "bryson_stepper_ise", "safe", "violations",
          "peak_interaction_force_N", "max_motor_speed_rpm", "bandwidth_Hz"):
    print(f"{k:26s} {tuned[k]}")
"""),
    ("md", """
## 4. The run on the drive

The same controller through the library: `identified_task` rebuilds the design,
`verify_on_drive` runs it on the drive. Beside it, LQR by Bryson's rule on the true model.
"""),
    ("code", """
saved = ident.load_models(work / "bench.npz")
task = seajax.identified_task(saved.model, input_names=saved.input_names,
                              output_names=saved.output_names,
                              force_limit=float(drive.force_limit))
check = seajax.verify_on_drive(task, jnp.asarray(tuned["K"]), drive)
design = drive.with_parametrisation("log_diag").design
bryson = drive.simulate(design.gain(seajax.bryson_log_weights(design)).K)
plt.figure(figsize=(8, 3))
plt.plot(drive.ts, 1e3 * check.run.x[:, 2], label="tuned on the identified model")
plt.plot(drive.ts, 1e3 * bryson.x[:, 2], label="LQR (Bryson) on the true model")
plt.axhline(20, color="k", lw=0.5); plt.xlabel("t (s)"); plt.ylabel("x2 (mm)"); plt.legend()
plt.show()
print("ISE on the drive: tuned %.3e, Bryson %.3e m^2 s; safe: %s %s"
      % (check.ise, float(design.dt * jnp.sum(bryson.error**2)), check.safe, check.violations))
"""),
    ("md", """
What this shows: the identified model knows the force limit (the task clips the force)
but nothing else of the envelope, so the weights that are best on the model drive the
motor past its speed, voltage, force and interaction-force limits. The stepper drive is not the linear model
either (detent torque, current loop): a record taken in closed loop with a free
two-mass body identifies the rigid mode poorly in free run, and the loop that works on
the drive in this one-second scenario can be unstable on the drive's linearisation.
`seajax tune --model ... --plant stepper` reports this gap and warns when the controller
is outside the envelope. Tuning inside the envelope needs the drive itself:
`seajax tune --plant stepper --safe`.
"""),
]

NB05 = [
    ("md", r"""
# 05 - Co-design of spring, lead screw and controller, inside a safety envelope

The paper picks its springs and motor speeds by hand (Table 2) and tunes the LQR afterwards.
Here the spring stiffness `k` (10-200 N/mm per spring), the lead of the screw and the LQI
weights are optimised **together**, by gradient descent through the exact linear closed
loop and by PSO, under a safety envelope (interaction force, spring deflection, stroke,
motor speed, force and voltage limits, closed-loop bandwidth). Then the chosen design is
checked on the nonlinear stepper plant, given an observer for the sensors a bench has
(motor encoder and spring deflection), discretised at 1 kHz and exported as JSON and as a
C header. Set `SEAJAX_QUICK=1` for reduced sizes.
"""),
    ("code", r"""
import os
import time
from pathlib import Path

import seajax  # first: sets the XLA scheduler flag before JAX starts its backend
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import matplotlib.pyplot as plt

jax.config.update("jax_enable_x64", True)
QUICK = os.environ.get("SEAJAX_QUICK") == "1"  # CI runs every notebook in quick mode
print("seajax", seajax.__version__, "| jax", jax.__version__, "| quick mode:", QUICK)
"""),
    ("md", r"""
## The patient group and the task

*Adults after a stroke, body mass about 75 kg, passive-assisted elbow flexion.* Forearm
mass 2.2 % of body mass (paper Sec. 2.3; paper_notes.md item 9): 1.65 kg. The movement: a slow
minimum-jerk elbow flexion 30 -> 150 deg in 1.5 s, which the linkage turns into a 30 mm
stroke of the output plate; the arm is laid on the device at t = 0 (its weight appears
as a step), and at t = 1.7 s the patient pushes with a spastic 20 N. Limits: a
conservative 40 N interaction force for a spastic, fragile limb (ISO/TS 15066 allows 160 N
quasi-static on a healthy lower arm; the default of `SafetyLimits`), 10 mm spring travel,
bandwidth 1-10 Hz, and the plant's own stroke, speed, force and voltage limits.
"""),
    ("code", r"""
limits = seajax.SafetyLimits(max_interaction_force=40.0)
dt = 4e-3 if QUICK else 2e-3
task = seajax.codesign_task(forearm_mass=float(seajax.forearm_mass_from_body(75.0)), stroke=0.03,
                            duration=1.5, horizon=2.2, dt=dt, limits=limits)
spasm = seajax.StepLoad(magnitude=20.0, t_step=1.7)
task = eqx.tree_at(lambda t: t.scenario, task,
                   seajax.Scenario(reference=task.scenario.reference,
                                   disturbances=task.scenario.disturbances + (spasm,)))
evaluate = jax.jit(seajax.evaluate_design)
base = evaluate(task, task.z0())
print(f"baseline (50 N/mm, 8 mm lead, Bryson-style LQI): ISE = {float(base.ise):.3e} m^2 s, "
      f"peak interaction force = {float(base.peak_force):.1f} N, safe = {bool(base.ok)}")
print({k: round(v, 3) for k, v in base.report.as_dict()["margins"].items()})
"""),
    ("md", r"""
## The paper's four design trials in this task

Table 2 pairs 50/100 N/mm springs with 150/350 rpm motor speeds. In the closed loop the
motor speed is a limit: `paper_trials` sets `SEAParams.speed_limit` to the trial's speed
and runs the same baseline LQI at the trial's stiffness. With an 8 mm lead the 30 mm
movement needs about 250 rpm at its peak, so the two 150 rpm trials leave the envelope
(flagged, never reported as acceptable).
"""),
    ("code", r"""
trials = seajax.paper_trials(task)
for i in range(4):
    m = np.asarray(trials.margins[i])
    bad = [n for n, v in zip(seajax.CONSTRAINTS, m) if v < 0]
    print(f"trial {i + 1}: k = {float(trials.stiffness[i]) / 1e3:.0f} N/mm, {float(trials.speed_rpm[i]):.0f} rpm: "
          f"ISE = {float(trials.ise[i]):.3e} m^2 s, peak force = {float(trials.peak_force[i]):.1f} N, "
          f"safe = {bool(trials.ok[i])} {bad}")
"""),
    ("md", r"""
## Gradient co-design (optax Adam through the closed loop) and PSO

The cost is $\ln \mathrm{ISE} + w \sum_i \max(0, -m_i)^2$ over the 8 design numbers
(stiffness, lead, five log-Q weights, log R). Adam differentiates through the Riccati
solve (implicit gradients), the exact first-order-hold closed loop and the safety margins
(bandwidth by an implicit Newton step). The PSO is seajax's issue-4 swarm (`seajax.pso`),
run on the same cost.
"""),
    ("code", r"""
t0 = time.perf_counter()
opt = jax.jit(lambda z: seajax.optimise_codesign(task, z, n_steps=40 if QUICK else 300, learning_rate=0.05))
best = opt(task.z0())
print(f"Adam: {time.perf_counter() - t0:.1f} s (with compile)")
t0 = time.perf_counter()
swarm = seajax.pso_codesign(task, key=jax.random.key(0), n_particles=8 if QUICK else 20,
                            n_iters=5 if QUICK else 60)
print(f"PSO: {time.perf_counter() - t0:.1f} s (with compile)")
for name, r in (("Adam", best), ("PSO", swarm)):
    print(f"{name}: k = {float(r.stiffness) / 1e3:.1f} N/mm, lead = {float(r.lead) * 1e3:.2f} mm, "
          f"ISE = {float(r.evaluation.ise):.3e} m^2 s, peak force = {float(r.evaluation.peak_force):.1f} N, "
          f"safe = {bool(r.ok)}, log10 diag Q = {np.round(np.log10(np.diag(np.asarray(r.Q))), 2)}, "
          f"log10 R = {float(np.log10(r.R[0, 0])):.2f}")
fig, ax = plt.subplots(figsize=(5, 3))
ax.plot(np.asarray(best.history), label="Adam (cost per step)")
ax.plot(np.asarray(swarm.history), label="PSO (best per iteration)")
ax.set(xlabel="iteration", ylabel="cost", title="co-design cost"); ax.legend(); plt.show()
"""),
    ("md", r"""
## The Pareto front: stiffness vs tracking error vs peak interaction force

For each stiffness on a grid and each interaction-force cap, Adam optimises lead and
weights (one `vmap` over the whole grid). Safe designs that no other safe design beats
in stiffness, ISE and peak force together form the front; the paper's trials are the
blue diamonds (safe) and red squares (outside the envelope), the chosen Adam design the
star.
"""),
    ("code", r"""
ks = jnp.array([10e3, 50e3, 200e3]) if QUICK else jnp.array([10e3, 25e3, 50e3, 100e3, 150e3, 200e3])
caps = jnp.array([32.0, 40.0]) if QUICK else jnp.array([30.0, 33.0, 40.0])
t0 = time.perf_counter()
front = seajax.pareto_sweep(task, ks, caps, n_steps=15 if QUICK else 100, learning_rate=0.1)
print(f"{ks.size * caps.size} co-designs in {time.perf_counter() - t0:.1f} s")
print(f"{'k N/mm':>7} {'cap N':>6} {'lead mm':>8} {'ISE m^2 s':>10} {'F_peak N':>8}  safe pareto")
for r in front.rows():
    print(f"{r['k_N_per_mm']:7.0f} {r['cap_N']:6.0f} {r['lead_mm']:8.2f} {r['ise_m2s']:10.3e} "
          f"{r['peak_force_N']:8.1f}  {r['ok']!s:5} {r['pareto']}")
"""),
    ("code", r"""
fig = seajax.pareto_figure(front, trials, chosen=(float(best.stiffness), float(best.evaluation.ise),
                                                  float(best.evaluation.peak_force)))
fig
"""),
    ("md", r"""
## The chosen design on the nonlinear stepper plant (diffrax)

The sweep used the exact linear loop. The chosen design is now run on the stepper +
lead screw plant in commutated torque mode (current loop, back-emf, detent torque,
speed limiter, end stops; force saturated at the stall force) through the one diffrax
adapter, with the same safety envelope.
"""),
    ("code", r"""
t0 = time.perf_counter()
on_stepper = seajax.check_on_stepper(task, best.z, rtol=1e-6, atol=1e-9)
print(f"stepper check: {time.perf_counter() - t0:.1f} s")
print(f"linear: ISE = {float(best.evaluation.ise):.3e}, peak force = {float(best.evaluation.peak_force):.2f} N")
print(f"stepper: ISE = {float(on_stepper.ise):.3e}, peak force = {float(on_stepper.peak_force):.2f} N, "
      f"safe = {bool(on_stepper.ok)}, violations = {on_stepper.report.violations}")
"""),
    ("md", r"""
## An observer for the sensors a bench has: LQG

Only the motor encoder ($x_1$) and the spring deflection ($x_1 - x_2$) are measured
(`output_matrices("deflection")`). `seajax.lqe` (python-control's convention) gives the
Kalman gain; the LQG loop runs on the linear plant and on the stepper plant, with
sensor noise.
"""),
    ("code", r"""
p_best, Q_best, R_best = task.design(best.z)
lqg = seajax.sea_lqg(p_best, Q_best, R_best)
print("estimator poles (rad/s):", np.round(np.sort_complex(lqg.estimator.E), 1))
ts_l = task.ts
noise = jnp.asarray(np.random.default_rng(0).normal(size=(ts_l.shape[0], 2)) * np.array([1e-6, 5e-6]))
lin = seajax.lqg_closed_loop(p_best, lqg, task.scenario, ts_l, sensor_noise=noise)
stp = seajax.lqg_closed_loop(p_best, lqg, task.scenario, ts_l, model="stepper", sensor_noise=noise,
                             rtol=1e-6, atol=1e-9)
fig, axs = plt.subplots(1, 2, figsize=(10, 3.2))
axs[0].plot(ts_l, 1e3 * np.asarray(lin.loop.r), "k--", label="reference")
axs[0].plot(ts_l, 1e3 * np.asarray(lin.loop.x[:, 2]), label="LQG, linear plant")
axs[0].plot(ts_l, 1e3 * np.asarray(stp.loop.x[:, 2]), label="LQG, stepper plant")
axs[0].set(xlabel="t (s)", ylabel="x2 (mm)"); axs[0].legend()
axs[1].plot(ts_l, np.asarray(stp.loop.interaction_force), label="interaction force (stepper)")
axs[1].axhline(40, color="r", ls=":", label="limit"); axs[1].set(xlabel="t (s)", ylabel="N"); axs[1].legend()
plt.show()
lm_best = seajax.linear_model(p_best, include_rotor=True)
A_lqg, B_lqg = seajax.lqg_matrices(lm_best.A, lm_best.B_control, lm_best.B_disturbance, lqg)
cl_lqg = (A_lqg, B_lqg[:, 0], jnp.zeros(A_lqg.shape[0]).at[2].set(1.0))
print("LQG closed loop: slowest pole", round(float(np.max(np.linalg.eigvals(np.asarray(A_lqg)).real)), 1), "rad/s")
for name, r in (("linear", lin), ("stepper", stp)):
    rep = seajax.safety_report(r.loop, p_best, limits=limits, u_command=r.u_command, closed_loop=cl_lqg)
    print(f"{name}: ISE = {float(seajax.ise(ts_l, r.loop.error)):.3e} m^2 s, "
          f"max |x2 estimate error| = {1e3 * float(jnp.max(jnp.abs(r.estimation_error[:, 2]))):.3f} mm, "
          f"safe = {bool(rep.ok)} {rep.violations}")
"""),
    ("md", r"""
## A deployable 1 kHz controller: JSON and a C header

`discretize_lqg` discretises (ZOH) and designs `dlqr` (with the integrator the C code
runs) and `dlqe` at 1 kHz. The exported controller, read back from JSON, is simulated by
sample-and-hold on the continuous plant and compared with seajax's own discrete loop.
"""),
    ("code", r"""
ctrl_d = seajax.discretize_lqg(p_best, Q_best, R_best, dt=1e-3, limits=limits)
import tempfile
out = Path(tempfile.mkdtemp(prefix="seajax05_"))  # exports go to a temporary folder
seajax.export_json(ctrl_d, out / "sea_controller.json", metadata={"notebook": "05_codesign"})
header = seajax.export_c_header(ctrl_d, out / "seajax_controller.h")
loaded = seajax.load_json(out / "sea_controller.json")
n = int(round(float(task.ts[-1]) / 1e-3))
design = seajax.discrete_closed_loop(p_best, loaded, task.scenario, n)
cont = seajax.discrete_closed_loop(p_best, loaded, task.scenario, n, model="linear", method="exact", substeps=10)
step_sc = seajax.Scenario(reference=seajax.StepReference(amplitude=0.01, t_step=0.05),
                          disturbances=(seajax.StepLoad(magnitude=10.0, t_step=0.5),))
d2 = seajax.discrete_closed_loop(p_best, loaded, step_sc, 800)
c2 = seajax.discrete_closed_loop(p_best, loaded, step_sc, 800, model="linear")  # diffrax between samples
print(f"piecewise-constant inputs, diffrax plant vs discrete loop: max |dx2| = "
      f"{float(jnp.max(jnp.abs(c2.loop.x[:, 2] - d2.loop.x[:, 2]))):.2e} m")
print(f"continuous forearm load, plant vs discrete loop: max |dx2| = "
      f"{float(jnp.max(jnp.abs(cont.loop.x[:, 2] - design.loop.x[:, 2]))):.2e} m "
      f"(of a {1e3 * float(jnp.max(design.loop.r)):.0f} mm stroke)")
cont_cl = seajax.lqg_closed_loop(p_best, lqg, task.scenario, jnp.asarray(design.loop.ts))
print(f"1 kHz discrete LQG vs continuous LQG: max |dx2| = "
      f"{float(jnp.max(jnp.abs(cont_cl.loop.x[:, 2] - cont.loop.x[:, 2]))):.2e} m")
t0 = time.perf_counter()
n_s = 300 if QUICK else 1000
on_step = seajax.discrete_closed_loop(p_best, loaded, task.scenario, n_s, model="stepper", rtol=1e-7, atol=1e-10)
print(f"exported 1 kHz controller on the stepper plant ({n_s} samples, {time.perf_counter() - t0:.1f} s): "
      f"max |dx2| vs the discrete design loop = {float(jnp.max(jnp.abs(on_step.loop.x[:, 2] - design.loop.x[:n_s + 1, 2]))):.2e} m")
rep_d = seajax.safety_report(on_step.loop, p_best, limits=limits, u_command=on_step.u_command)
print("safety on the stepper:", bool(rep_d.ok), rep_d.violations)
print("\n".join(header.read_text().splitlines()[13:40]))
"""),
    ("code", r"""
import shutil, subprocess
if shutil.which("gcc"):
    main = out / "main.c"
    main.write_text('#include <stdio.h>\n#include "seajax_controller.h"\n'
                    'int main(void) { seajax_state s; double y[2] = {1e-3, 2e-4}; seajax_init(&s);\n'
                    'printf("%.17g\\n", seajax_step(&s, y, 0.01)); return 0; }\n')
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", str(main), "-o", str(out / "main")], check=True)
    u_c = float(subprocess.run([str(out / "main")], capture_output=True, text=True, check=True).stdout)
    _, u_py, _ = loaded.step(loaded.initial_state(), jnp.array([1e-3, 2e-4]), 0.01)
    print(f"C step: u = {u_c:.12g} N, Python step: u = {float(u_py):.12g} N, difference {abs(u_c - float(u_py)):.1e} N")
"""),
    ("md", r"""
## Summary

The safety flag travels with every result: `CoDesignResult.ok`, `ParetoFront.ok`,
`TrialPoints.ok`, `SafetyReport.violations`, and `select_safe` refuses to return a
violating design silently. The numbers printed above are this run's; the issue-7
report quotes them.
"""),
]

NOTEBOOKS = {
    "01_paper_reproduced": NB01,
    "02_gradient_tuning": NB02,
    "03_pso_sweeps": NB03,
    "04_measured_identification": NB04,
    "05_codesign": NB05,
    "06_identified_pipeline": NB06,
}
