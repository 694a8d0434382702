"""Excitation signals for identification experiments (explicit `key`, shape `(n, n_u)`).

Like MATLAB's `idinput`: `prbs` (maximum-length binary sequence), `multisine`
(random-phase, flat spectrum on a band), `chirp` (swept sine), `random_steps`
(random levels held for random durations). Values are in the unit of the input they
drive; all return `jax` arrays of shape `(n, n_u)`.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._checks import require_ints

__all__ = ["prbs", "multisine", "chirp", "random_steps"]

# Feedback taps (1-based) of maximum-length Fibonacci LFSRs, order -> taps.
_TAPS = {
    2: (2, 1),
    3: (3, 2),
    4: (4, 3),
    5: (5, 3),
    6: (6, 5),
    7: (7, 6),
    8: (8, 6, 5, 4),
    9: (9, 5),
    10: (10, 7),
    11: (11, 9),
    12: (12, 11, 10, 4),
    13: (13, 12, 11, 8),
    14: (14, 13, 12, 2),
    15: (15, 14),
    16: (16, 15, 13, 4),
    17: (17, 14),
    18: (18, 11),
}


def _check_n(n, name="n"):
    require_ints((name, n, 2))


def _mls(order: int) -> np.ndarray:
    taps = _TAPS[order]
    state = [1] * order
    out = np.empty(2**order - 1, dtype=np.int8)
    for i in range(out.size):
        out[i] = state[-1]
        fb = 0
        for t in taps:
            fb ^= state[t - 1]
        state = [fb] + state[:-1]
    return out


def prbs(
    n: int,
    *,
    key: PRNGKeyArray,
    n_u: int = 1,
    clock: int = 1,
    low: float = -1.0,
    high: float = 1.0,
    order: int | None = None,
) -> Float[Array, "n n_u"]:
    """Maximum-length pseudo-random binary sequence, each bit held `clock` samples.

    The LFSR order defaults to the smallest whose period `2**order - 1` bits covers
    `n / clock` (capped at 18); channel `j` is the sequence circularly shifted by a
    random offset drawn from `key` (shifted m-sequences are nearly uncorrelated).
    """
    _check_n(n)
    if not isinstance(clock, (int, np.integer)) or clock < 1:
        raise ValueError(f"`clock` must be a positive int (samples per bit); got {clock!r}")
    if not isinstance(n_u, (int, np.integer)) or n_u < 1:
        raise ValueError(f"`n_u` must be a positive int; got {n_u!r}")
    bits = -(-n // clock)
    if order is None:
        order = int(min(max(2, np.ceil(np.log2(bits + 1))), 18))
    if order not in _TAPS:
        raise ValueError(f"`order` must be in 2..18; got {order!r}")
    seq = _mls(order)
    shifts = np.asarray(jr.randint(key, (n_u,), 0, seq.size))
    cols = []
    for j in range(n_u):
        s = np.roll(seq, -int(shifts[j]))
        s = np.resize(s, bits)
        cols.append(np.repeat(s, clock)[:n])
    b = np.stack(cols, axis=1).astype(float)
    return jnp.asarray(low + (high - low) * b)


def multisine(
    n: int,
    *,
    key: PRNGKeyArray,
    dt: float,
    band: tuple[float, float],
    n_u: int = 1,
    amplitude: float = 1.0,
) -> Float[Array, "n n_u"]:
    r"""Random-phase multisine $\sum_k \cos(2\pi f_k t + \phi_k)$ on the band (Hz).

    Frequencies are the DFT grid $k/(n\,dt)$ inside `band` (periodic over the record),
    phases uniform from `key` (independent per channel), scaled to peak `amplitude`.
    """
    _check_n(n)
    lo, hi = band
    if not (0 <= lo < hi <= 0.5 / dt):
        raise ValueError(
            f"`band` must satisfy 0 <= low < high <= Nyquist {0.5 / dt} Hz; got {band}"
        )
    k = np.arange(1, n // 2)
    f = k / (n * dt)
    f = f[(f >= lo) & (f <= hi)]
    if f.size == 0:
        raise ValueError(f"`band` {band} holds no DFT frequency for n={n}, dt={dt}")
    ph = np.asarray(jr.uniform(key, (n_u, f.size), maxval=2 * np.pi))
    t = np.arange(n) * dt
    cols = []
    for j in range(n_u):
        x = np.cos(2 * np.pi * np.outer(t, f) + ph[j]).sum(1)
        cols.append(amplitude * x / np.max(np.abs(x)))
    return jnp.asarray(np.stack(cols, axis=1))


def chirp(
    n: int, *, dt: float, f0: float, f1: float, amplitude: float = 1.0, method: str = "linear"
) -> Float[Array, "n 1"]:
    r"""Swept sine from `f0` to `f1` Hz over the record, peak `amplitude` (`scipy.signal.chirp`)."""
    # imported here: scipy.signal alone would add about 0.9 s to `import seajax.ident`
    import scipy.signal

    _check_n(n)
    if method not in ("linear", "logarithmic"):
        raise ValueError(f"`method` must be 'linear' or 'logarithmic'; got {method!r}")
    t = np.arange(n) * dt
    x = amplitude * scipy.signal.chirp(t, f0=f0, t1=t[-1], f1=f1, method=method)
    return jnp.asarray(x[:, None])


def random_steps(
    n: int,
    *,
    key: PRNGKeyArray,
    n_u: int = 1,
    min_hold: int = 10,
    max_hold: int = 100,
    low: float = -1.0,
    high: float = 1.0,
) -> Float[Array, "n n_u"]:
    """Levels uniform in `[low, high]`, each held a uniform random `min_hold..max_hold` samples."""
    _check_n(n)
    if not (isinstance(min_hold, (int, np.integer)) and 1 <= min_hold <= max_hold):
        raise ValueError(f"need 1 <= `min_hold` <= `max_hold`; got {min_hold!r}, {max_hold!r}")
    cols = []
    for kj in jr.split(key, n_u):
        kh, kl = jr.split(kj)
        m = n // min_hold + 1
        holds = np.asarray(jr.randint(kh, (m,), min_hold, max_hold + 1))
        levels = np.asarray(jr.uniform(kl, (m,), minval=low, maxval=high))
        cols.append(np.repeat(levels, holds)[:n])
    return jnp.asarray(np.stack(cols, axis=1))
