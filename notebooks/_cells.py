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
from seajax.ident._paper import paper_figures, paper_table6

t6 = paper_table6(key=jr.PRNGKey(0), params=params, n_samples=1500 if QUICK else 4000,
                  nn_epochs=100 if QUICK else 3000)
print(t6.to_markdown())
figs = paper_figures(t6)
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
n = 8 if QUICK else 64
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
                                   epochs=60 if QUICK else None)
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

NOTEBOOKS = {
    "01_paper_reproduced": NB01,
    "02_gradient_tuning": NB02,
    "03_pso_sweeps": NB03,
    "04_measured_identification": NB04,
    "06_identified_pipeline": NB06,
}
