"""`compare`: a model's output on a data set and the per-output scores, horizon stated."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _metrics as mt
from ._data import IOData
from ._statespace import horizon_label, initial_label

__all__ = ["Scores", "Comparison", "compare", "score", "format_scores"]

SCORE_NAMES = (
    "fit",
    "mean",
    "sd",
    "mae",
    "rmse",
    "nrmse_mean",
    "nrmse_range",
    "nrmse_std",
    "pearson",
    "spearman",
)


class Scores(eqx.Module):
    r"""Per-output scores of `yhat` against measured `y` (each field shape `(n_y,)`).

    - `fit`: MATLAB fit %, $100(1 - \|y-\hat y\|/\|y-\bar y\|)$.
    - `mean`, `sd`: mean and standard deviation (`ddof=1`, MATLAB `std`) of the *model
      output* $\hat y$, as the paper's Table 6 lists them per model; `y_mean`, `y_sd` of
      the measured output.
    - `mae`, `rmse`: in output units. `nrmse_mean`, `nrmse_range`, `nrmse_std`: RMSE over
      |mean(y)|, range(y), std(y) (NOTES item 13: the paper names none).
    - `pearson`, `spearman` ($R_p$, $R_s$; Spearman with average ranks for ties).
    - `horizon` ("1-step", "k-step", "free-run"), `initial` (how the initial state was
      set), `n_scored` (samples scored), `skip` (leading samples not scored, the initial
      lags of a NARX model), `output_names`.
    """

    fit: Float[Array, " n_y"]
    mean: Float[Array, " n_y"]
    sd: Float[Array, " n_y"]
    y_mean: Float[Array, " n_y"]
    y_sd: Float[Array, " n_y"]
    mae: Float[Array, " n_y"]
    rmse: Float[Array, " n_y"]
    nrmse_mean: Float[Array, " n_y"]
    nrmse_range: Float[Array, " n_y"]
    nrmse_std: Float[Array, " n_y"]
    pearson: Float[Array, " n_y"]
    spearman: Float[Array, " n_y"]
    horizon: str = eqx.field(static=True)
    initial: str = eqx.field(static=True)
    n_scored: int = eqx.field(static=True)
    skip: int = eqx.field(static=True)
    output_names: tuple[str, ...] = eqx.field(static=True)

    def as_dict(self) -> dict:
        """Plain-Python scores `{output: {score: float}}`, with the horizon and initial state."""
        out = {
            "horizon": self.horizon,
            "initial": self.initial,
            "n_scored": self.n_scored,
            "skip": self.skip,
            "outputs": {},
        }
        for i, name in enumerate(self.output_names):
            out["outputs"][name] = {
                s: float(np.asarray(getattr(self, s))[i]) for s in SCORE_NAMES + ("y_mean", "y_sd")
            }
        return out


def score(
    y: Float[Array, "times n_y"],
    yhat: Float[Array, "times n_y"],
    *,
    horizon: str,
    initial: str,
    skip: int = 0,
    output_names: Sequence[str] | None = None,
) -> Scores:
    """All Table 6 scores of `yhat[skip:]` against `y[skip:]` (see `Scores`)."""
    y = jnp.asarray(y)
    yhat = jnp.asarray(yhat)
    if y.ndim == 1:
        y, yhat = y[:, None], yhat[:, None]
    if y.shape != yhat.shape:
        raise ValueError(f"`y` and `yhat` must have the same shape; got {y.shape} and {yhat.shape}")
    ys, hs = y[skip:], yhat[skip:]
    names = (
        tuple(output_names)
        if output_names is not None
        else tuple(f"y{i + 1}" for i in range(y.shape[1]))
    )
    return Scores(
        fit=mt.fit_percent(ys, hs),
        mean=jnp.mean(hs, axis=0),
        sd=jnp.std(hs, axis=0, ddof=1),
        y_mean=jnp.mean(ys, axis=0),
        y_sd=jnp.std(ys, axis=0, ddof=1),
        mae=mt.mae(ys, hs),
        rmse=mt.rmse(ys, hs),
        nrmse_mean=mt.nrmse(ys, hs, normalisation="mean"),
        nrmse_range=mt.nrmse(ys, hs, normalisation="range"),
        nrmse_std=mt.nrmse(ys, hs, normalisation="std"),
        pearson=mt.pearson(ys, hs),
        spearman=mt.spearman(ys, hs),
        horizon=horizon,
        initial=initial,
        n_scored=int(ys.shape[0]),
        skip=int(skip),
        output_names=names,
    )


class Comparison(eqx.Module):
    """Result of `compare`: the model output `yhat` (times, n_y) and its `scores`."""

    yhat: Float[Array, "times n_y"]
    scores: Scores
    name: str = eqx.field(static=True, default="")


def compare(
    model,
    data: IOData,
    *,
    horizon: int | None = None,
    x0=None,
    init_samples: int | None = None,
    name: str = "",
) -> Comparison:
    """Model output on `data` and its scores (MATLAB's `compare`), the horizon stated.

    **Arguments:**

    - `model`: a `StateSpaceModel`, `PolyModel` or `NNModel` (anything with
      `predict(data, horizon=, x0=)`).
    - `horizon`: `None` free run (simulation), `1` one-step-ahead, `k` k-step-ahead.
    - `x0`: linear models: `"estimate"` (default; least squares on `data`, MATLAB's
      default), `"zero"` or an array; NARX networks: `"data"` (the first lags measured;
      those samples are not scored).
    - `init_samples`: if given, linear models estimate `x0` on the first
      `init_samples` samples only, and those samples are not scored for *any* model
      (NARX networks then also skip them): the same information for every model class,
      which is how models of different classes should be ranked.

    **Returns:** a `Comparison` whose `scores.horizon` and `scores.initial` say what was
    measured.
    """
    label = horizon_label(horizon)
    if hasattr(model, "n_initial"):  # NNModel
        x0 = "data" if x0 is None else x0
        yhat = model.predict(data, horizon=horizon, x0=x0)
        skip = max(model.n_initial, init_samples or 0)
        init = (
            f"first {model.n_initial} measured samples as initial lags; first {skip} not scored"
            if model.n_initial
            else "static map (no state)"
        )
        if model.structure == "static":
            label = f"{label} (static network: no dynamics, all horizons equal)"
    else:
        x0 = "estimate" if x0 is None else x0
        init = initial_label(x0, init_samples if isinstance(x0, str) and x0 == "estimate" else None)
        yhat = model.predict(data, horizon=horizon, x0=x0, init_samples=init_samples)
        skip = init_samples or 0
    sc = score(data.y, yhat, horizon=label, initial=init, skip=skip, output_names=data.output_names)
    return Comparison(yhat=yhat, scores=sc, name=name)


def format_scores(comparisons: Sequence[Comparison], *, digits: int = 4) -> str:
    """A plain-text table, one row per (model, output), the horizon and initial state named."""
    cols = ("fit", "mean", "sd", "mae", "rmse", "nrmse_mean", "nrmse_range", "pearson", "spearman")
    head = (
        f"{'model':<14}{'output':<12}"
        + "".join(f"{c:>12}" for c in cols)
        + "  horizon / initial state"
    )
    lines = [head, "-" * len(head)]
    for c in comparisons:
        s = c.scores
        for i, out in enumerate(s.output_names):
            vals = "".join(f"{float(np.asarray(getattr(s, k))[i]):>12.{digits}g}" for k in cols)
            lines.append(f"{c.name:<14}{out:<12}{vals}  {s.horizon} / {s.initial}")
    return "\n".join(lines)
