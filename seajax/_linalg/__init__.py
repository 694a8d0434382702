"""Dense linear-algebra kernels of seajax; they know nothing of control.

- `solve`: small solves and inverses (Gauss-Jordan, LU, the one `linsolve` choice).
- `batched`: particle-last kernels (products, the sweep inverse) for many small matrices.
- `expm`: the matrix exponential family (one balancing, one matrix, a batch, hold blocks).
- `lyapunov`: Lyapunov and Stein equations, the stability test, doubling sums.
- `trig`: `sincos`, sine and cosine in arithmetic that XLA vectorises.
- `config`: the measured thresholds and the plain-`jnp` switch (DESIGN.md).
"""
