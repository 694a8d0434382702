r"""Early stopping on a validation block (MATLAB `trainlm` rules), shared by every training loop.

After each epoch the loop records its training and validation criteria; the parameters
with the lowest validation criterion so far are kept, and training stops after
`patience` consecutive epochs without a new best (or when the loop itself gives up:
see `STOP_CODES`). The Levenberg-Marquardt loop (`_lm.trainlm`, used by `nn` and `nss`)
and the Adam loop of `nn` carry the same `EarlyStopping` state through their
`lax.while_loop`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int, PyTree

__all__ = ["EarlyStopping", "TrainingResult", "STOP_CODES"]

STOP_CODES = ("max_epochs", "validation", "mu_max", "min_grad")  # by stop code 0-3


class EarlyStopping(eqx.Module):
    """The early-stopping record of a training loop (a `lax.while_loop` carry).

    **Fields:** `epoch` (epochs run), `best` (the parameters with the best validation
    criterion so far), `best_val`, `best_epoch` (1-based; 0 before any improvement),
    `fails` (epochs since the last improvement), `code` (-1 while running, then an
    index into `STOP_CODES`), `train`, `val` (per-epoch histories, NaN after the stop).
    """

    epoch: Int[Array, ""]
    best: PyTree
    best_val: Float[Array, ""]
    best_epoch: Int[Array, ""]
    fails: Int[Array, ""]
    code: Int[Array, ""]
    train: Float[Array, " epochs"]
    val: Float[Array, " epochs"]

    @classmethod
    def start(cls, params: PyTree, epochs: int, dtype, best_val=None) -> EarlyStopping:
        """Before the first epoch: `params` the best so far, at `best_val` (default inf)."""
        nan = jnp.full(epochs, jnp.nan, dtype)
        best_val = jnp.asarray(jnp.inf, dtype) if best_val is None else best_val
        zero = jnp.asarray(0)
        return cls(zero, params, best_val, zero, zero, jnp.asarray(-1), nan, nan)

    def running(self, epochs: int) -> Array:
        """`while_loop` condition: fewer than `epochs` epochs and no stop yet."""
        return (self.epoch < epochs) & (self.code < 0)

    def record(self, params: PyTree, train, val, *, patience, use_val) -> EarlyStopping:
        """After an epoch that left `params` with criteria `train`, `val`: keep the best,
        count the epochs without improvement, stop ("validation") after `patience` of them
        when `use_val`."""
        improved = val < self.best_val
        fails = jnp.where(improved, 0, self.fails + 1)
        return EarlyStopping(
            epoch=self.epoch + 1,
            best=jax.tree_util.tree_map(lambda a, b: jnp.where(improved, a, b), params, self.best),
            best_val=jnp.where(improved, val, self.best_val),
            best_epoch=jnp.where(improved, self.epoch + 1, self.best_epoch),
            fails=fails,
            code=jnp.where(use_val & (fails >= patience), 1, -1),
            train=self.train.at[self.epoch].set(train),
            val=self.val.at[self.epoch].set(val),
        )

    def stop(self, condition, code: int) -> EarlyStopping:
        """Stop with `code` (an index into `STOP_CODES`) where `condition` holds."""
        return eqx.tree_at(lambda s: s.code, self, jnp.where(condition, code, self.code))

    def result_fields(self) -> dict:
        """`epochs_run`, `best_epoch`, `stop_code`: the fields of a `TrainingResult`."""
        return dict(epochs_run=self.epoch, best_epoch=self.best_epoch, stop_code=self.code)

    def finish(self) -> EarlyStopping:
        """After the loop: a run that used up its epochs gets code 0 ("max_epochs")."""
        return eqx.tree_at(lambda s: s.code, self, jnp.where(self.code < 0, 0, self.code))


class TrainingResult(eqx.Module):
    """Base of the results of an early-stopped training (`NNFit`, `NSSFit`): each declares
    `epochs_run`, `best_epoch` and `stop_code` (from its `EarlyStopping` record) and reads
    the code as `stop_reason`, one of `STOP_CODES`."""

    epochs_run: eqx.AbstractVar[Array]
    best_epoch: eqx.AbstractVar[Array]
    stop_code: eqx.AbstractVar[Array]

    @property
    def stop_reason(self) -> str:
        return STOP_CODES[int(self.stop_code)]
