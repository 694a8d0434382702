r"""Constraints in the swarm: Deb's feasibility rules as one scalar fitness.

Deb (2000, "An efficient constraint handling method for genetic algorithms", *Comput.
Methods Appl. Mech. Eng.* 186:311-338) compares two candidates by three rules: a feasible
one beats an infeasible one; of two feasible ones the lower cost wins; of two infeasible
ones the smaller total violation wins. The rules need no penalty factor (a static penalty
must be tuned per problem, and both under- and over-penalising fail: Mezura-Montes &
Coello Coello 2011), which is why seajax uses them for the safety envelope. The
epsilon-constrained comparison (Takahama & Sakai 2006) is the usual fallback when a
swarm rarely finds a feasible point; the envelope's feasible region here is large enough
that the rules find it from the first iterations (seajax's tests check it).

The swarm's update (`pso_tell`) compares fitness values only, so the three rules are
folded into one number: the cost where the violation is zero, and
$F_{off}(1 + v)$ above every cost where it is not ($F_{off} = 10^{100}$, far above any
cost in SI units). Every PSO entry point (`pso`, `pso_resumable`, `pso_sweep`, ...) then
applies the rules unchanged, and `decode` reads feasibility and violation back.

The violation of a design is $v = \sum_i \max(0, -m_i)$ over the safety margins of
`seajax._design.safety` (each normalised so that `>= 0` is safe, `1 - peak/limit`); a
NaN margin (a run that blew up) counts as infinitely violated.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

__all__ = ["INFEASIBLE_OFFSET", "violation", "feasibility_fitness", "decode", "decode_feasibility"]

INFEASIBLE_OFFSET = 1e100


def violation(margins: Float[Array, "... n_constraints"]) -> Float[Array, "..."]:
    """Total violation `sum(max(0, -m))` of normalised margins (`>= 0` safe); NaN -> inf."""
    m = jnp.asarray(margins)
    v = jnp.sum(jnp.maximum(0.0, -jnp.where(jnp.isnan(m), -jnp.inf, m)), axis=-1)
    return v


def feasibility_fitness(
    cost: Float[Array, "..."], total_violation: Float[Array, "..."]
) -> Float[Array, "..."]:
    """Deb's rules as one number: `cost` where feasible, `1e100 (1 + v)` where not.

    A non-finite cost of a feasible design stays `+inf` (a failed design)."""
    cost = jnp.asarray(cost)
    v = jnp.asarray(total_violation, cost.dtype)
    f = jnp.where(v > 0, INFEASIBLE_OFFSET * (1.0 + v), cost)
    return jnp.where(jnp.isnan(f), jnp.inf, f)


def decode(fitness: Float[Array, "..."]) -> tuple[Bool[Array, "..."], Float[Array, "..."]]:
    """`(feasible, violation)` of fitness values made by `feasibility_fitness`."""
    f = jnp.asarray(fitness)
    infeasible = f >= INFEASIBLE_OFFSET
    v = jnp.where(infeasible, f / INFEASIBLE_OFFSET - 1.0, 0.0)
    return ~infeasible & jnp.isfinite(f), v


decode_feasibility = decode
"""`decode` under its public name (`seajax.decode_feasibility`)."""
