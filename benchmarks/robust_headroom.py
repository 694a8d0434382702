"""How much robust tuning can gain: each held-out patient's own optimum on the drive.

The report's robust-tuning stage compares the worst held-out cost of the robust controller
with the nominal controller's. No single controller can do better on a patient than the
controller tuned for that patient alone, so the largest of those per-patient optima bounds
the robust controller's worst case from below (up to the PSO's own gap to the optimum,
which makes the figure an upper estimate of that bound). This script tunes, safe on the
drive, for a few of the report's held-out patients (the same seed, population and task as
`seajax reproduce`), two swarms of 32 x 120 each, and prints the best cost per patient.

    python benchmarks/robust_headroom.py [patient indices, default 0 4 7 9]

About 2 minutes on 2 cores.
"""

import sys
import time

import jax
import jax.random as jr

import seajax

jax.config.update("jax_enable_x64", True)


def main(indices):
    population = {"body_mass": (45.0, 120.0), "mass_fraction": 0.022}  # report defaults
    # the report's keys: tune_robust(key=PRNGKey(seed + 1)) splits train, hold-out, ...
    _, k_hold, *_ = jr.split(jr.PRNGKey(0 + 1), 5)  # run.seed 0
    hold = seajax.sample_patients(k_hold, 12, **population)
    task = seajax.pso_lqr_task(plant="stepper", parametrisation="log_diag", safe=True)
    options = seajax.PSOOptions(n_particles=32, n_iters=120, vectorized=True)
    for i in indices:
        patient = jax.tree_util.tree_map(lambda a, i=i: a[i], hold)
        t = task.with_patient(patient)
        t0, best = time.perf_counter(), float("inf")
        for seed in range(2):
            r = seajax.tune_on_drive(t, key=jr.PRNGKey(100 + seed), options=options, warn=False)
            cost = float(t.evaluate_batch(r.position[None])[0][0])
            best = min(best, cost) if r.safe else best
            print(f"patient {i}, swarm {seed}: cost {cost:.4e} m^2 s, safe {r.safe}")
        print(f"patient {i}: own optimum {best:.4e} m^2 s ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [0, 4, 7, 9])
