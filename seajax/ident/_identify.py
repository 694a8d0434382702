"""`identify`: every model family on one record, scored on validation data (for the CLI).

The library side of `seajax identify DATA [--validate DATA2] ...`: it fits the requested
families on the estimation data, picks orders on a validation block, and scores every
model on the validation data in free run and one step ahead. Files and printing stay in
the CLI.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
from jaxtyping import PRNGKeyArray

from ._arx import armax, select_order
from ._compare import Comparison, compare, format_scores
from ._data import IOData, split
from ._nn import nn
from ._subspace import n4sid

__all__ = ["identify", "IdentifyResult", "MODEL_FAMILIES"]

MODEL_FAMILIES = ("ss", "arx", "armax", "nn")


class IdentifyResult(eqx.Module):
    """Models and scores of `identify`.

    `models`: `{family: model}`; `free_run`, `one_step`: `{family: Comparison}` on the
    validation data; `validation_source`: which data were scored; `table()`: plain text.
    """

    models: dict
    free_run: dict
    one_step: dict
    validation_source: str = eqx.field(static=True)

    def table(self) -> str:
        rows: list[Comparison] = list(self.free_run.values()) + list(self.one_step.values())
        return format_scores(rows)

    def scores(self) -> dict:
        """`{family: {"free-run": ..., "1-step": ...}}` as plain Python (JSON-ready)."""
        return {
            k: {
                "free-run": self.free_run[k].scores.as_dict(),
                "1-step": self.one_step[k].scores.as_dict(),
            }
            for k in self.free_run
        }


def identify(
    data: IOData,
    validation: IOData | None = None,
    *,
    key: PRNGKeyArray,
    models: Sequence[str] = MODEL_FAMILIES,
    detrend: bool = True,
    max_order: int = 8,
    nn_epochs: int = 3000,
    orders: Sequence[int] = (1, 2, 3, 4),
) -> IdentifyResult:
    """Identify `data` with each family in `models` and score it on the validation data.

    Without `validation`, `data` is split 70/15/15 in time order: the models are fitted
    on the first 70 %, orders and early stopping use the next 15 %, and the scores are on
    the last 15 % (held back). With `validation` (a second record), `data` is split
    85/15 (fit / early stopping) and the scores are on `validation`.

    Families: `"ss"` (`n4sid`, order from the singular values up to `max_order`, stable A),
    `"arx"` (orders by validation fit, na and nb from `orders`), `"armax"` (na = nb = the ARX
    choice, nc = 1), `"nn"` (NARX na = nb = 2, 10 neurons with a linear bypass, LM, early
    stopping). Linear models estimate `x0` on the first 10 scored samples, NARX takes them
    as initial lags; those samples are not scored.
    """
    bad = [m for m in models if m not in MODEL_FAMILIES]
    if bad or not models:
        raise ValueError(
            f"`models` must be a non-empty subset of {MODEL_FAMILIES}; got {list(models)}"
        )
    if validation is None:
        tr, va, te = split(data)
    else:
        tr, va = split(data, (0.85, 0.15))
        te = validation
        if (te.n_u, te.n_y) != (data.n_u, data.n_y):
            raise ValueError(
                f"`validation` must have n_u={data.n_u}, n_y={data.n_y}; got {te.n_u}, {te.n_y}"
            )
    out = {}
    arx_orders = None
    if "arx" in models or "armax" in models:
        search = select_order(
            tr, va, na=tuple(orders), nb=tuple(orders), criterion="fit", detrend=detrend
        )
        arx_orders = search.orders
        if "arx" in models:
            out["arx"] = search.model
    if "ss" in models:
        out["ss"] = n4sid(tr, max_order=max_order, stable=True, detrend=detrend)
    if "armax" in models:
        o = arx_orders
        out["armax"] = armax(tr, na=o["na"], nb=o["nb"], nc=1, nk=o["nk"], detrend=detrend)
    if "nn" in models:
        out["nn"] = nn(
            tr, va, key=key, na=2, nb=2, hidden=10, linear_bypass=True, epochs=nn_epochs
        ).model
    init = int(min(10, max(te.n_samples // 10, 1)))
    free = {k: compare(m, te, horizon=None, init_samples=init, name=k) for k, m in out.items()}
    one = {k: compare(m, te, horizon=1, init_samples=init, name=k) for k, m in out.items()}
    return IdentifyResult(models=out, free_run=free, one_step=one, validation_source=te.source)
