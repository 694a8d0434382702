"""Exact discretisation of a continuous linear system (ZOH and FOH) and the exact `lsim`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._jit import compiled_outside_jit
from .._linalg.expm import balance, hold_blocks

__all__ = ["c2d", "lsim", "balance"]


def _check_ab(A, B):
    A, B = jnp.asarray(A), jnp.asarray(B)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"`A` must be square (n_x, n_x); got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValueError(f"`B` must have shape (n_x, n_u) = ({A.shape[0]}, n_u); got {B.shape}")
    return A, B


def c2d(
    A: Float[Array, "n_x n_x"], B: Float[Array, "n_x n_u"], dt, *, method: str = "zoh"
) -> tuple[Array, Array, Array]:
    r"""Exact discretisation of `x' = A x + B u` with sample time `dt` (s).

    - `"zoh"` (input held constant over a sample): $x_{k+1} = A_d x_k + B_d u_k$ with
      $A_d = e^{A dt}$, $B_d = \int_0^{dt} e^{A s} ds\, B$; returns `(Ad, Bd, zeros)`.
    - `"foh"` (input linear between samples, as `control.forced_response` and
      `scipy.signal.lsim`): $x_{k+1} = A_d x_k + B_0 u_k + B_1 u_{k+1}$; returns
      `(Ad, B0, B1)`.

    Both come from one matrix exponential of a block matrix (Van Loan), balanced first
    (`seajax._linalg.expm.hold_blocks`, also the kernel of the exact closed-loop costs),
    so they are exact up to `expm`'s rounding and differentiable in `A`, `B` and `dt`.
    """
    A, B = _check_ab(A, B)
    if method not in ("zoh", "foh"):
        raise ValueError(f"`method` must be 'zoh' or 'foh'; got {method!r}")
    return hold_blocks(A, B, jnp.asarray(dt, dtype=A.dtype), method)


def lsim(
    A: Float[Array, "n_x n_x"],
    B: Float[Array, "n_x n_u"],
    u: Float[Array, "times n_u"],
    dt,
    *,
    x0: Float[Array, " n_x"] | None = None,
    hold: str = "foh",
) -> Float[Array, "times n_x"]:
    """Exact response of `x' = A x + B u` to input samples `u[k] = u(t_k)`.

    `dt` (s) is the sample time, a scalar for uniform samples, or one step per sample
    interval, shape `(len(u) - 1,)`, `t_{k+1} - t_k`, for non-uniform ones (each step is
    then discretised with its own `dt`: one matrix exponential per step instead of one
    in all). Between samples the input is held (`"zoh"`) or linearly interpolated
    (`"foh"`). Returns the states at the sample times, shape `(len(u), n_x)`,
    `x[0] = x0`. One `lax.scan` over the exact recurrence; jit, vmap and grad pass
    through.

    **Raises:** `ValueError` for bad shapes, and for a concrete `dt` that is not > 0 and
    finite (when there is a step to take).
    """
    A, B = _check_ab(A, B)
    u = jnp.asarray(u, dtype=A.dtype)
    if u.ndim != 2 or u.shape[1] != B.shape[1]:
        raise ValueError(f"`u` must have shape (times, n_u={B.shape[1]}); got {u.shape}")
    if hold not in ("zoh", "foh"):
        raise ValueError(f"`hold` must be 'zoh' or 'foh'; got {hold!r}")
    dt = jnp.asarray(dt, dtype=A.dtype)
    n_steps = max(u.shape[0] - 1, 0)
    if dt.ndim != 0 and dt.shape != (n_steps,):
        raise ValueError(
            "`dt` must be a scalar or one step per sample interval, shape "
            f"({n_steps},); got {dt.shape}"
        )
    if n_steps and not isinstance(dt, jax.core.Tracer):  # no step: `dt` is unused
        d = np.asarray(dt)
        if not np.all(np.isfinite(d) & (d > 0)):
            shown = repr(d.item()) if d.ndim == 0 else repr(d)
            raise ValueError(f"`dt` must be > 0 and finite; got {shown}")
    x0 = jnp.zeros(A.shape[0], A.dtype) if x0 is None else jnp.asarray(x0, A.dtype)
    return _lsim(A, B, u, dt, x0, hold)


@compiled_outside_jit(static_argnames="hold")
def _lsim(A, B, u, dt, x0, hold):
    """`lsim` once its arguments are checked: one compiled program for each shape."""

    def step(x, mats_u):
        (Ad, B0, B1), (uk, uk1) = mats_u
        xn = Ad @ x + B0 @ uk + B1 @ uk1
        return xn, xn

    if dt.ndim == 0:
        Ad, B0, B1 = c2d(A, B, dt, method=hold)

        def uniform(x, uu):
            return step(x, ((Ad, B0, B1), uu))

        _, xs = jax.lax.scan(uniform, x0, (u[:-1], u[1:]))
    else:
        mats = jax.vmap(lambda h: c2d(A, B, h, method=hold))(dt)
        _, xs = jax.lax.scan(step, x0, (mats, (u[:-1], u[1:])))
    return jnp.concatenate([x0[None], xs], axis=0)
