r"""The whole design pipeline as one pure function of `SEAParams`, batched by `jax.vmap`.

For one actuator design (or one patient's plant), `design_pipeline` runs

plant -> identification data -> fixed-order identification -> LQR -> PSO -> evaluation

with no Python-side state, so `jax.jit(jax.vmap(design_pipeline))` evaluates a whole
batch of designs in one compiled call on the CPU:

1. **Data.** The linear plant (Eqs. 12-20) is excited by random steps on `F_m` and
   `F_load` (N), sampled every `dt` (zero-order hold, exact discretisation), and its state
   measured with white noise (Eq. 20: `y = x`).
2. **Identification** of fixed order: least squares for the sampled model
   $x_{k+1} = A_d x_k + B_d u_k$, then the continuous model from the matrix logarithm
   of $\begin{bmatrix}A_d & B_d\\ 0 & I\end{bmatrix} = e^{[[A, B], [0, 0]]\,dt}$
   (inverse scaling and squaring, plain `jnp`; `seajax.ident._continuous`). Exact
   without noise.
3. **LQR + PSO** on the *identified* model: the benchmark task's LQI cost
   (`pso_lqr_task`) with the identified matrices, a vmapped PSO over the weights.
4. **Evaluation** of the tuned gain on the *true* plant, next to the gain the same
   weights give on the true model, so the cost of identification error is visible.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, Float, PRNGKeyArray

from .._control.lqr import augment_integral
from .._params import SEAParams
from .._plant.discretize import lsim
from .._plant.linear import linear_model
from ..ident._continuous import identify_state_space
from .pso import pso
from .task import pso_lqr_task

__all__ = ["PipelineResult", "design_pipeline"]


class PipelineResult(eqx.Module):
    """One design through the pipeline (a leading batch axis under `vmap`).

    `A_id`, `B_id`: identified continuous model; `model_error`: relative Frobenius error of
    `[A B]`; `best_position`: PSO's weights; `cost_identified`: the task cost predicted on
    the identified model; `cost_true`: the same gain on the true plant; `cost_oracle`: the
    gain the same weights give on the true model, on the true plant.
    """

    A_id: Float[Array, "4 4"]
    B_id: Float[Array, "4 2"]
    model_error: Float[Array, ""]
    best_position: Float[Array, " n_dims"]
    cost_identified: Float[Array, ""]
    cost_true: Float[Array, ""]
    cost_oracle: Float[Array, ""]


def design_pipeline(
    params: SEAParams,
    *,
    key: PRNGKeyArray,
    n_samples: int = 2000,
    dt: float = 5e-4,
    force_amplitude: float = 5.0,
    noise_std: float = 1e-7,
    n_particles: int = 10,
    n_iters: int = 100,
    parametrisation: str = "paper",
) -> PipelineResult:
    """Run plant -> data -> identification -> LQR -> PSO -> evaluation for one design.

    **Arguments:** `params` (traced under `vmap`), `key`, `n_samples` and `dt` (s) of the
    identification record, `force_amplitude` (N) of the random-step excitation,
    `noise_std` (m, m/s) of the state measurement, PSO size, `parametrisation` of the
    weights (`"paper"` or `"log_diag"`).
    """
    k_u, k_n, k_pso = jr.split(key, 3)
    lm = linear_model(params)
    A, B = lm.A, lm.B
    # random steps held for 20 samples, both inputs
    n_hold = 20
    levels = jr.uniform(k_u, (n_samples // n_hold + 1, 2), minval=-1.0, maxval=1.0)
    u = force_amplitude * jnp.repeat(levels, n_hold, axis=0)[:n_samples]
    x = lsim(A, B, u, dt, hold="zoh")
    x_meas = x + noise_std * jr.normal(k_n, x.shape, x.dtype)
    A_id, B_id = identify_state_space(x_meas, u, dt)
    err = jnp.linalg.norm(jnp.concatenate([A_id - A, B_id - B], 1)) / jnp.linalg.norm(
        jnp.concatenate([A, B], 1))

    true_task = pso_lqr_task(params, parametrisation=parametrisation)
    Ci = jnp.array([[0.0, 0.0, 1.0, 0.0]], A.dtype)
    Aa, Ba = augment_integral(A_id, B_id[:, :1], Ci)
    Bw = true_task.B_w.at[:4, 1].set(B_id[:, 1])
    id_task = eqx.tree_at(lambda t: (t.A, t.B_u, t.B_w), true_task, (Aa, Ba, Bw))

    lo, hi = id_task.bounds
    res = pso(id_task.fitness_batch, lo, hi, key=k_pso, n_particles=n_particles,
              n_iters=n_iters, vectorized=True)
    K_id = id_task.gain(res.best_position).K
    K_true = true_task.gain(res.best_position).K
    return PipelineResult(
        A_id=A_id, B_id=B_id, model_error=err, best_position=res.best_position,
        cost_identified=res.best_fitness, cost_true=true_task.cost(K_id),
        cost_oracle=true_task.cost(K_true),
    )  # fmt: skip
