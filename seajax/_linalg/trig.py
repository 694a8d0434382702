r"""`sincos`: sine and cosine in arithmetic XLA's CPU backend vectorises.

XLA's CPU backend calls a scalar routine for `jnp.sin` and `jnp.cos` (about 10 ns an
element in float64 on a 2-core x86 machine), which also keeps the loop around it from
being vectorised; in the stepper's vector field, evaluated 40 times per particle per
millisecond by the fast fitness, they were most of the time. `sincos` reduces the angle to
$|r| \le \pi/4$ (Cody-Waite, the three-part $\pi/2$ of fdlibm: exact for
$|x| < 2^{19}\pi/2$) and evaluates the Taylor polynomials of degree 17 and 16 (truncation
below $2\cdot10^{-17}$), then picks the quadrant: multiply-adds and selects only,
fused with the code around them. Agrees with `jnp.sin`/`jnp.cos` to a few ulp
(`tests/test_linalg.py`); `SEAJAX_PLAIN_JNP=1` (`seajax._linalg.config`) uses `jnp.sin`
and `jnp.cos` instead.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jaxtyping import Array, Float

from .config import plain_jnp_enabled

__all__ = ["sincos"]

_PIO2_1 = 1.57079632673412561417e00  # first 33 bits of pi/2 (fdlibm)
_PIO2_2 = 6.07710050630396597660e-11  # next 33 bits
_PIO2_3 = 2.02226624879595063154e-21  # the rest
_SIN = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(1, 9))
_COS = tuple((-1) ** k / math.factorial(2 * k) for k in range(1, 9))


def _horner(r2, coeffs):
    acc = jnp.zeros_like(r2) + coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = c + r2 * acc
    return acc


def sincos(x: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """`(sin(x), cos(x))` elementwise (module doc)."""
    if plain_jnp_enabled():
        return jnp.sin(x), jnp.cos(x)
    x = jnp.asarray(x)
    k = jnp.round(x * (2 / math.pi))
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r2 = r * r
    s = r + r * r2 * _horner(r2, _SIN)
    c = 1.0 + r2 * _horner(r2, _COS)
    q = k - 4 * jnp.floor(k / 4)  # 0, 1, 2, 3
    sin = jnp.where(q < 2, 1.0, -1.0) * jnp.where((q == 0) | (q == 2), s, c)
    cos = jnp.where((q == 1) | (q == 2), -1.0, 1.0) * jnp.where((q == 0) | (q == 2), c, s)
    return sin, cos
