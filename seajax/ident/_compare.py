"""`compare`: a model's output on a data set and the per-output scores, horizon stated."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._jit import compiled_outside_jit
from . import _metrics as mt
from ._checks import UndefinedScoreWarning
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
      |mean(y)|, range(y), std(y) (paper_notes.md item 13: the paper names none).
    - `pearson`, `spearman` ($R_p$, $R_s$; Spearman with average ranks for ties).
    - `horizon` ("1-step", "k-step", "free-run"), `initial` (how the initial state was
      set), `n_scored` (samples scored), `skip` (leading samples not scored, the initial
      lags of a NARX model), `output_names`.
    - `undefined`: `(output, score, reason)` for every score that is undefined: the fit %,
      normalised RMSEs and correlations of a measured output that is constant over the
      scored samples (they divide by its variation; `rmse`, `mae` stay defined), the
      correlations of a constant model output, `nrmse_mean` of a zero-mean output, and
      every score of a model output that is not finite (a diverged simulation). The
      arrays hold NaN there; `as_dict` and `format_scores` show `None` / "n/a" and the
      reason, never NaN.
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
    undefined: tuple[tuple[str, str, str], ...] = eqx.field(static=True, default=())

    def value(self, name: str, output: int | str = 0) -> float | None:
        """One score as a Python float, or `None` where it is undefined (see `reason`)."""
        i = output if isinstance(output, int) else self.output_names.index(output)
        v = float(np.asarray(getattr(self, name))[i])
        if not np.isfinite(v) or self.reason(name, i) is not None:
            return None
        return v

    def reason(self, name: str, output: int | str = 0) -> str | None:
        """Why score `name` of `output` is undefined, or `None` if it is defined."""
        out = output if isinstance(output, str) else self.output_names[output]
        for o, sc, why in self.undefined:
            if o == out and sc == name:
                return why
        v = float(np.asarray(getattr(self, name))[self.output_names.index(out)])
        return None if np.isfinite(v) else f"not finite ({v})"

    def as_dict(self) -> dict:
        """JSON-safe scores `{output: {score: float | None, "undefined": {score: reason}}}`
        with the horizon, initial state and `n_scored`: an undefined score is `None` and
        its reason is under `"undefined"` (`json.dumps(..., allow_nan=False)` works)."""
        out = {
            "horizon": self.horizon,
            "initial": self.initial,
            "n_scored": self.n_scored,
            "skip": self.skip,
            "outputs": {},
        }
        for i, name in enumerate(self.output_names):
            row: dict = {}
            why: dict = {}
            for sc in SCORE_NAMES + ("y_mean", "y_sd"):
                row[sc] = self.value(sc, i)
                if row[sc] is None:
                    why[sc] = self.reason(sc, i)
            row["undefined"] = why
            out["outputs"][name] = row
        return out


def _undefined(ys: np.ndarray, hs: np.ndarray, skip: int, names, values: dict) -> tuple:
    """`(output, score, reason)` of every undefined score (see `Scores.undefined`)."""
    n = ys.shape[0]
    rows = []
    for i, name in enumerate(names):
        y, h = ys[:, i], hs[:, i]
        why: dict[str, str] = {}
        bad = np.flatnonzero(~np.isfinite(h))
        if bad.size:
            r = (
                f"the model output is not finite ({h[bad[0]]} at sample {bad[0] + skip}): "
                "the simulation diverged"
            )
            why = {sc: r for sc in SCORE_NAMES}
        else:
            if np.ptp(y) == 0:
                r = (
                    f"the measured output {name!r} is constant ({y[0]:g}) over the {n} scored "
                    "samples: fit %, normalised RMSE and correlations divide by its variation "
                    "(rmse and mae stay defined)"
                )
                why.update(
                    {sc: r for sc in ("fit", "nrmse_range", "nrmse_std", "pearson", "spearman")}
                )
            elif np.ptp(h) == 0:
                r = (
                    f"the model output is constant ({h[0]:g}) over the {n} scored samples: "
                    "its correlation with the measured output is undefined"
                )
                why.update({sc: r for sc in ("pearson", "spearman")})
            if np.mean(y) == 0:
                why["nrmse_mean"] = f"the mean of the measured output {name!r} is 0"
        for sc in SCORE_NAMES + ("y_mean", "y_sd"):
            v = float(values[sc][i])
            if not np.isfinite(v) and sc not in why:
                why[sc] = f"not finite ({v})"
        rows += [(name, sc, r) for sc, r in why.items()]
    return tuple(rows)


def by_reason(undefined, where: str = "") -> dict:
    """`(output, score, reason)` rows -> `{reason: [(output, score, where), ...]}`."""
    groups: dict = {}
    for output, name, reason in undefined:
        groups.setdefault(reason, []).append((output, name, where))
    return groups


def undefined_message(groups: dict) -> str:
    """One line per reason: `{reason: [(output, score, where), ...]}` -> text."""
    parts = []
    for reason, items in groups.items():
        scores = list(dict.fromkeys(sc for _, sc, _ in items))
        where = list(dict.fromkeys(w for _, _, w in items if w))
        at = f" ({', '.join(where)})" if where else ""
        parts.append(f"{', '.join(scores)} undefined{at}, reported as None: {reason}")
    return "; ".join(parts)


def score(
    y: Float[Array, "times n_y"],
    yhat: Float[Array, "times n_y"],
    *,
    horizon: str,
    initial: str,
    skip: int = 0,
    output_names: Sequence[str] | None = None,
    warn: bool = True,
) -> Scores:
    """All Table 6 scores of `yhat[skip:]` against `y[skip:]` (see `Scores`).

    Undefined scores (a constant measured output, a constant or non-finite model output)
    are listed in `Scores.undefined` and, with `warn=True`, announced by one
    `UndefinedScoreWarning`.
    """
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
    if len(names) != y.shape[1]:
        raise ValueError(
            f"`output_names` must have {y.shape[1]} entries; got {len(names)}: {names}"
        )
    values = _score_values(ys, hs)
    undefined = _undefined(
        np.asarray(ys),
        np.asarray(hs),
        int(skip),
        names,
        {k: np.asarray(v) for k, v in values.items()},
    )
    if warn and undefined:
        warnings.warn(
            f"{horizon} scores: {undefined_message(by_reason(undefined))}",
            UndefinedScoreWarning,
            stacklevel=2,
        )
    return Scores(
        **values,
        horizon=horizon,
        initial=initial,
        n_scored=int(ys.shape[0]),
        skip=int(skip),
        output_names=names,
        undefined=undefined,
    )


@compiled_outside_jit
def _score_values(ys, hs) -> dict:
    """The numbers of `score`, one compiled program for each shape."""
    return dict(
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
    warn: bool = True,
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
    - `warn`: issue an `UndefinedScoreWarning` for undefined scores (see `Scores`).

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
    if skip > data.n_samples - 2:
        raise ValueError(
            f"`data` ({data.source or 'record'}) has {data.n_samples} samples; scoring needs "
            f"at least {skip + 2} (the first {skip} are initial samples, not scored)"
        )
    sc = score(
        data.y,
        yhat,
        horizon=label,
        initial=init,
        skip=skip,
        output_names=data.output_names,
        warn=False,
    )
    if warn and sc.undefined:
        who = f"{name}: " if name else ""
        groups = by_reason(sc.undefined)
        warnings.warn(
            f"{who}{label} scores on {data.source or 'the data'}: {undefined_message(groups)}",
            UndefinedScoreWarning,
            stacklevel=2,
        )
    return Comparison(yhat=yhat, scores=sc, name=name)


def format_scores(comparisons: Sequence[Comparison], *, digits: int = 4) -> str:
    """A plain-text table, one row per (model, output), the horizon and initial state named.

    `n_scored` is the number of samples each score is computed on. An undefined score
    (see `Scores.undefined`) shows as "n/a", its reason in a note below the table.
    """
    cols = ("fit", "mean", "sd", "mae", "rmse", "nrmse_mean", "nrmse_range", "pearson", "spearman")
    head = (
        f"{'model':<14}{'output':<12}"
        + "".join(f"{c:>12}" for c in cols)
        + f"{'n_scored':>10}"
        + "  horizon / initial state"
    )
    lines = [head, "-" * len(head)]
    notes: dict = {}
    for c in comparisons:
        s = c.scores
        for i, out in enumerate(s.output_names):
            vals = ""
            for k in cols:
                v = s.value(k, i)
                vals += f"{'n/a':>12}" if v is None else f"{v:>12.{digits}g}"
                if v is None:
                    notes.setdefault(s.reason(k, i), []).append((out, k, f"{c.name} {s.horizon}"))
            lines.append(f"{c.name:<14}{out:<12}{vals}{s.n_scored:>10}  {s.horizon} / {s.initial}")
    if notes:
        lines.append("n/a: " + undefined_message(notes))
    return "\n".join(lines)
