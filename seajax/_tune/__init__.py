"""LQR weight tuning: particle swarms, gradient refinement, sweeps and long runs.

The swarm, in the order of its data flow: `options.py` (`PSOOptions`, every option, checked
once) -> `swarm.py` (`PSOState`, `pso_init` / `pso_ask` / `pso_tell`: one update) ->
`pso.py` (the drivers: `pso`, `pso_run`, `pso_resumable`) -> `sweep.py` (many seeds, big
batches, several devices). `checkpoint.py` saves and restores long runs (no pickle);
`checks.py` holds the argument checks they share; `refine.py` finishes with gradients;
`robust.py` tunes over a population of patients.
"""
