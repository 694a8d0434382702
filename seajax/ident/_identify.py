"""`identify`: every model family on one record, scored on validation data (for the CLI).

The library side of `seajax identify DATA [--validate DATA2] ...`: it fits the requested
families on the estimation data, picks orders on a validation block, and scores every
model on the validation data in free run and one step ahead. Files and printing stay in
the CLI.

**What it checks and how it says so** (the error contract; see also `_checks`):

- `ValueError` (nothing is fitted): a bad argument; an input column that is exactly
  constant (or zero) over the record or over its estimation block (it cannot identify
  anything; the column is named); a record too short for the requested families and
  orders (the message gives the record length, the minimum and what needs it); a
  `validation` record of another shape or sample time, or too short to score.
- Warnings (the models are fitted and scored; each warning is also recorded in
  `IdentifyResult.warnings`, per family in `scores()[family]["warnings"]`, and printed
  by `table()`): `ExcitationWarning` (an input, or the inputs jointly, not persistently
  exciting of the order a fitted model needs), `ConstantOutputWarning` (an output
  constant over the estimation block), `UndefinedScoreWarning` (a score that is
  undefined, e.g. the fit % of a constant output: `None` with its reason, never NaN),
  `ShortRecordWarning` (fewer than `MIN_SCORED` = 50 scored samples, or fewer than 10
  estimation samples per model parameter).
- `scores()` is JSON-safe: `json.dumps(res.scores(), allow_nan=False)` always works.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import numpy as np
from jaxtyping import PRNGKeyArray

from .._precision import warn_if_float32
from ._checks import (
    MIN_SCORED,
    SAMPLES_PER_PARAMETER,
    ConstantOutputWarning,
    ExcitationWarning,
    ShortRecordWarning,
    UndefinedScoreWarning,
    excitation_order,
    is_int,
    require_ints,
)
from ._compare import Comparison, compare, format_scores, undefined_message
from ._data import IOData, min_record, split, split_sizes
from ._select import NSS_STRUCTURES, fit_families, mean_nrmse, nss_orders

__all__ = ["identify", "IdentifyResult", "MODEL_FAMILIES", "FAMILIES"]

MODEL_FAMILIES = ("ss", "arx", "armax", "nn")
"""The families `identify` fits by default (`seajax identify --model all`)."""
FAMILIES = (*MODEL_FAMILIES, "nss")
"""Every family `identify` knows: the defaults and the neural state space (on request)."""
_NN = dict(na=2, nb=2, hidden=10)  # the NARX network `identify` trains


class IdentifyResult(eqx.Module):
    """Models and scores of `identify`.

    `models`: `{family: model}`; `free_run`, `one_step`: `{family: Comparison}` on the
    validation data; `validation_source`: which data were scored; `orders`: `{family:
    {order: value}}` of the fitted models; `excitation`: the persistent-excitation
    orders of the estimation block's inputs (`{"inputs": {name: order}, "joint": order,
    "checked_up_to": k, "needed": {family: order}, "why": {family: str}, "block": str}`);
    `warnings`: every warning `identify` issued, as `"Category: message"`;
    `family_warnings`: those that concern each family. `table()`: plain text with all of
    it; `scores()`: JSON-safe plain Python; `best()`: the family of the best free run.
    """

    models: dict
    free_run: dict
    one_step: dict
    validation_source: str = eqx.field(static=True)
    orders: dict = eqx.field(static=True, default_factory=dict)
    excitation: dict = eqx.field(static=True, default_factory=dict)
    warnings: tuple[str, ...] = eqx.field(static=True, default=())
    family_warnings: dict = eqx.field(static=True, default_factory=dict)

    def _excitation_check(self, family: str) -> dict | None:
        e = self.excitation
        if not e or family not in e.get("needed", {}):
            return None
        found = min(list(e["inputs"].values()) + [e["joint"]])
        need = e["needed"][family]
        return {"needed": int(need), "found": int(found), "ok": bool(found >= need)}

    def table(self) -> str:
        """The scores (with `n_scored`), the excitation check and the warnings, as text."""
        rows: list[Comparison] = list(self.free_run.values()) + list(self.one_step.values())
        lines = [format_scores(rows)]
        e = self.excitation
        if e:
            k = e["checked_up_to"]

            def order(n):
                return f">= {n}" if n >= k else f"{n}"

            ins = ", ".join(
                f"input {nm!r} persistently exciting of order {order(n)}"
                for nm, n in e["inputs"].items()
            )
            if len(e["inputs"]) > 1:
                ins += f"; jointly of order {order(e['joint'])}"
            lines.append(f"excitation of the {e['block']}: {ins} (checked up to {k})")
            need = []
            for fam in e["needed"]:
                c = self._excitation_check(fam)
                need.append(
                    f"{fam} {c['needed']} ({e['why'][fam]}): {'met' if c['ok'] else 'NOT met'}"
                )
            lines.append("  orders needed: " + "; ".join(need))
        if self.warnings:
            lines.append("warnings:")
            lines += [f"  {w}" for w in self.warnings]
        return "\n".join(lines)

    def best(self) -> str | None:
        """The family whose free run on the validation data is best: the lowest RMSE over
        each output's standard deviation (`nrmse_std`), averaged over the outputs; `None`
        when no family has that score defined (e.g. every simulation diverged)."""
        errors = {fam: mean_nrmse(c.scores) for fam, c in self.free_run.items()}
        finite = {fam: e for fam, e in errors.items() if np.isfinite(e)}
        return min(finite, key=finite.get) if finite else None

    def scores(self) -> dict:
        """`{family: {"free-run": ..., "1-step": ..., "orders", "excitation", "warnings"}}`.

        Plain Python, JSON-safe (undefined scores are `None` with a reason under
        `"undefined"`; `n_scored` is each score's sample count): `json.dumps(...,
        allow_nan=False)` works for every result.
        """
        out = {}
        for k in self.free_run:
            out[k] = {
                "free-run": self.free_run[k].scores.as_dict(),
                "1-step": self.one_step[k].scores.as_dict(),
                "orders": dict(self.orders.get(k, {})),
                "excitation": self._excitation_check(k),
                "warnings": list(self.family_warnings.get(k, ())),
            }
        return out


def _nn_params(n_u: int, n_y: int) -> int:
    n_in = _NN["na"] * n_y + _NN["nb"] * n_u
    h = _NN["hidden"]
    return n_in * h + h + h * n_y + n_y + n_y * n_in  # MLP + linear bypass


def _needs(models, n_u: int, n_y: int, max_order: int, o: int) -> dict:
    """Minimum estimation samples per family: `{family: (samples, why)}`.

    Each family needs more regression equations than parameters (ARX/ARMAX/NARX), or
    the Hankel matrices of N4SID.
    """
    need = {}
    if "ss" in models:
        s = 2 * max_order
        need["ss"] = (
            2 * s + max_order + 2,
            f"n4sid, max_order={max_order}, block_rows={s}: 2 block_rows + max_order + 2",
        )
    if "arx" in models:
        p = o * (1 + n_u)
        need["arx"] = (o + p + 1, f"na = nb = {o}: {p} parameters per output after {o} lags")
    if "armax" in models:
        p = o * (1 + n_u) + 1
        need["armax"] = (o + p + 1, f"na = nb = {o}, nc = 1: {p} parameters after {o} lags")
    if "nn" in models:
        p = _nn_params(n_u, n_y)
        need["nn"] = (2 + p + 1, f"NARX 2-{_NN['hidden']}-{n_y} with bypass: {p} parameters")
    if "nss" in models:
        need["nss"] = (2 * 2 * 4 + 4 + 2 + 20, "neural state space: n4sid of order 4 and a "
                       "simulation of at least 20 samples")  # fmt: skip
    return need


def _init_samples(n: int) -> int:
    return int(min(10, max(n // 10, 1)))


def _min_scored_record(nn_family: bool) -> int:
    n = 2
    while n - max(_init_samples(n), 2 if nn_family else 0) < 2:
        n += 1
    return n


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
    progress: Callable[[str], None] | None = None,
    nss_structure: str = "general",
) -> IdentifyResult:
    """Identify `data` with each family in `models` and score it on the validation data.

    Without `validation`, `data` is split 70/15/15 in time order: the models are fitted
    on the first 70 %, orders and early stopping use the next 15 %, and the scores are on
    the last 15 % (held back). With `validation` (a second record), `data` is split
    85/15 (fit / early stopping) and the scores are on `validation`.

    Families, each chosen for free-run use on the order-selection block (`_select.py`):
    `"ss"` (`n4sid` with stable A, the order in `1..max_order` that simulates that block
    best), `"arx"` (orders by validation fit, na and nb from `orders`), `"armax"` (na = nb
    = the ARX choice, nc = 1), `"nn"` (NARX, 10 neurons with a linear bypass, trained by
    LM on the simulation error with early stopping; the structures of
    `_select.NARX_CANDIDATES` (na, nb up to 2 and 4, the network on every regressor or
    on the output lags only) and three starts from `key`, the best free run on that
    block); on request `"nss"` (`_select.select_nss`: `nss_structure="general"`, a state
    network of the output on n4sid's model, `ident.neural_ss(nonlinear="outputs")`, or
    `"full"`, the network on the state and the input, each the median of the seven best of
    nine fits (`MedianEnsemble`); or `"cascade"`, the two-tank `ident.nss`, SISO, the best
    of six; its 1-step row is its free run). Linear models estimate `x0` on
    the first 10 scored samples, NARX takes them as initial lags, nss models estimate
    their state there; those samples are not scored.

    `progress`: called with a line as each family's fit starts and ends (with the
    seconds it took), and for each network the NARX selection trains.

    **Raises** `ValueError` (naming the argument, column or record) for bad arguments,
    an input column that is exactly constant (or zero) over the record or its estimation
    block, a record too short for the requested families and orders, or an unusable
    `validation` record. **Warns** (`ExcitationWarning`, `ConstantOutputWarning`,
    `UndefinedScoreWarning`, `ShortRecordWarning`; all `IdentificationWarning`) when the
    data identify or score less than they appear to; every warning is also in the
    result (`warnings`, `scores()[family]["warnings"]`, `table()`). See the module
    docstring.
    """
    # ------------------------------------------------------------------ arguments
    warn_if_float32("identify")
    if not isinstance(data, IOData):
        raise ValueError(f"`data` must be an IOData; got {type(data).__name__}")
    if validation is not None and not isinstance(validation, IOData):
        raise ValueError(f"`validation` must be an IOData or None; got {type(validation).__name__}")
    if isinstance(models, str):
        raise ValueError(
            f"`models` must be a sequence of family names from {FAMILIES}, e.g. "
            f"[{models!r}]; got the string {models!r}"
        )
    models = list(dict.fromkeys(models))
    bad = [m for m in models if m not in FAMILIES]
    if bad or not models:
        raise ValueError(f"`models` must be a non-empty subset of {FAMILIES}; got {list(models)}")
    if nss_structure not in NSS_STRUCTURES:
        raise ValueError(f"`nss_structure` must be one of {NSS_STRUCTURES}; got {nss_structure!r}")
    if "nss" in models and nss_structure == "cascade" and (data.n_u, data.n_y) != (1, 1):
        raise ValueError(
            f"`nss_structure='cascade'` (two tanks in series) needs one input and one output; "
            f"{data.source or '`data`'} has {data.n_u} and {data.n_y}"
        )
    try:
        orders = tuple(orders)
    except TypeError:
        orders = (orders,)
    if not orders or not all(is_int(v, 1) for v in orders):
        raise ValueError(f"`orders` must be a non-empty sequence of ints >= 1; got {orders!r}")
    orders = tuple(int(v) for v in orders)
    require_ints(("max_order", max_order, 1), ("nn_epochs", nn_epochs, 1))
    if not isinstance(detrend, (bool, np.bool_)):
        raise ValueError(f"`detrend` must be True or False; got {detrend!r}")
    src = data.source or "`data`"

    # ------------------------------------------------------------------ lengths
    needs = _needs(models, data.n_u, data.n_y, int(max_order), max(orders))
    tr_need = max(n for n, _ in needs.values())
    va_need = 2 + (_NN["na"] + 2 if "nn" in models else 0)
    te_need = _min_scored_record("nn" in models)
    fractions = (0.7, 0.15, 0.15) if validation is None else (0.85, 0.15)
    if validation is not None:
        if (validation.n_u, validation.n_y) != (data.n_u, data.n_y):
            raise ValueError(
                f"`validation` must have n_u={data.n_u}, n_y={data.n_y}; got "
                f"{validation.n_u}, {validation.n_y}"
            )
        if not np.isclose(validation.dt, data.dt, rtol=1e-9):
            raise ValueError(
                f"`validation` must have the sample time of `data` (dt={data.dt:g} s); got "
                f"dt={validation.dt:g} s ({validation.source or 'validation'}): the models "
                "are discrete-time at the estimation sample time"
            )
        if validation.n_samples < te_need:
            raise ValueError(
                f"`validation` ({validation.source or 'record'}) has {validation.n_samples} "
                f"samples; scoring needs at least {te_need} (the first initialise the "
                "models and are not scored, then at least 2 are scored)"
            )
    sizes = split_sizes(data.n_samples, fractions)
    short = (
        sizes is None
        or sizes[0] < tr_need
        or sizes[1] < va_need
        or (validation is None and sizes[2] < te_need)
    )
    if short:
        n_min = min_record(fractions, tr_need, va_need, te_need if validation is None else None)
        split_txt = "/".join(f"{round(100 * f)}" for f in fractions)
        what = "; ".join(
            f"{fam} needs {n} estimation samples ({why})" for fam, (n, why) in needs.items()
        )
        raise ValueError(
            f"{src}: the record has {data.n_samples} samples; identify needs at least {n_min} "
            f"for models {models} (split {split_txt}: estimation, order selection"
            f"{', scoring' if validation is None else ''}): {what}; the order-selection block "
            f"needs {va_need}"
            + (f" and the scored block {te_need}" if validation is None else "")
            + ". Use a longer record or lower `max_order` / `orders`."
        )

    # ------------------------------------------------------------------ split, constant inputs
    if validation is None:
        tr, va, te = split(data)
        n = data.n_samples
        block = f"held-back test block (samples {n - te.n_samples}:{n} of {src})"
    else:
        tr, va = split(data, fractions)
        te = validation
        block = "`validation` record" + (f" ({te.source})" if te.source else "")
    tr_where = f"estimation block (samples 0:{tr.n_samples} of {data.n_samples})"
    u_all, u_tr = np.asarray(data.u), np.asarray(tr.u)
    for j, name in enumerate(data.input_names):
        for u, where in ((u_all, f"all {data.n_samples} samples"), (u_tr, f"the {tr_where}")):
            if np.ptp(u[:, j]) == 0:
                raise ValueError(
                    f"{src}: input column {name!r} is constant ({u[0, j]:g}) over {where}: it "
                    "excites nothing, so no model can be identified from it; drop the column "
                    "or use a record in which it varies"
                )

    issued: list[tuple[type, str, tuple]] = []

    def warn(msg: str, cat: type, fams) -> None:
        warnings.warn(msg, cat, stacklevel=3)
        issued.append((cat, msg, tuple(fams)))

    y_tr = np.asarray(tr.y)
    for i, name in enumerate(data.output_names):
        if np.ptp(y_tr[:, i]) == 0:
            warn(
                f"{src}: output column {name!r} is constant ({y_tr[0, i]:g}) over the "
                f"{tr_where}: there is no response to identify; the models can only predict "
                "that constant",
                ConstantOutputWarning,
                models,
            )

    # ------------------------------------------------------------------ fit
    out = fit_families(tr, va, models=models, orders=orders, max_order=max_order,
                       detrend=detrend, key=key, nn_epochs=nn_epochs, hidden=_NN["hidden"],
                       init_samples=_init_samples(va.n_samples), nss_structure=nss_structure,
                       progress=progress)  # fmt: skip
    out = {k: out[k] for k in models}

    # ------------------------------------------------------------------ orders, excitation
    fitted: dict = {}
    need_pe: dict = {}
    why_pe: dict = {}
    n_params: dict = {}
    for fam, m in out.items():
        if fam == "ss":
            nx = m.n_x
            fitted[fam] = {"n_x": nx}
            need_pe[fam], why_pe[fam] = 2 * nx, f"2 n_x, n_x = {nx}"
            n_params[fam] = nx * (nx + data.n_u + 2 * data.n_y)
        elif fam == "nss":
            fitted[fam] = nss_orders(m)
            nx = fitted[fam]["n_x"]
            need_pe[fam], why_pe[fam] = 2 * nx, f"2 n_x, n_x = {nx}, necessary only"
            n_params[fam] = fitted[fam]["n_params"]
        elif fam in ("arx", "armax"):
            fitted[fam] = {k: int(v) for k, v in m.orders.items()}
            nb = fitted[fam]["nb"]
            need_pe[fam], why_pe[fam] = nb, f"nb = {nb}"
            n_params[fam] = int(m.n_params)
        else:
            fitted[fam] = {"na": m.na, "nb": m.nb, "nk": m.nk, "hidden": _NN["hidden"]}
            need_pe[fam], why_pe[fam] = m.nb, f"nb = {m.nb}, necessary only"
            leaves = jax.tree_util.tree_leaves(eqx.filter((m.mlp, m.linear), eqx.is_inexact_array))
            n_params[fam] = int(sum(x.size for x in leaves))
    exc = excitation_order(tr, max_order=max(need_pe.values()), detrend=bool(detrend))
    k_checked = exc["checked_up_to"]
    for j, name in enumerate(data.input_names):
        got = exc["inputs"][name]
        fails = {f: n for f, n in need_pe.items() if got < n}
        if fails:
            need_txt = "; ".join(f"{f} needs {n} ({why_pe[f]})" for f, n in fails.items())
            if got >= k_checked:
                detail = (
                    "the record is too short for more: a Hankel matrix of more rows has more "
                    "rows than windows"
                )
            else:
                detail = (
                    f"smallest / largest singular value of its {got + 1}-row Hankel matrix "
                    f"{exc['ratio'][name]:.1e}"
                )
            warn(
                f"{src}: input column {name!r} is not persistently exciting of order "
                f"{min(fails.values())}: on the {tr_where} it is of order {got} ({detail}), "
                f"and {need_txt}: the input-dependent parameters "
                "of those models are not determined by the data; excite with a richer "
                "signal (e.g. `prbs`, `multisine`) or lower the orders",
                ExcitationWarning,
                fails,
            )
    if data.n_u > 1:
        ok_each = min(exc["inputs"].values())
        got = exc["joint"]
        fails = {f: n for f, n in need_pe.items() if got < n <= ok_each}
        if fails:
            need_txt = "; ".join(f"{f} needs {n} ({why_pe[f]})" for f, n in fails.items())
            warn(
                f"{src}: inputs {data.input_names!r} jointly are not persistently exciting of "
                f"order {min(fails.values())}: on the {tr_where} they are jointly of order "
                f"{got} (one input is, or nearly is, a combination of the others' samples), "
                f"and {need_txt}: the models cannot tell the inputs' effects apart; excite "
                "the inputs independently",
                ExcitationWarning,
                fails,
            )
    excitation = dict(
        inputs=dict(exc["inputs"]),
        joint=int(exc["joint"]),
        checked_up_to=int(k_checked),
        needed=need_pe,
        why=why_pe,
        block=f"{tr_where}{', detrended' if detrend else ''}",
    )
    few = {f: p for f, p in n_params.items() if tr.n_samples < SAMPLES_PER_PARAMETER * p}
    for fam, p in few.items():
        warn(
            f"{src}: {fam} ({p} parameters) is fitted on {tr.n_samples} estimation samples "
            f"(fewer than {SAMPLES_PER_PARAMETER} per parameter): its parameters are poorly "
            "determined and its scores optimistic or erratic; use a longer record"
            + (" or lower orders" if fam != "nn" else ""),
            ShortRecordWarning,
            [fam],
        )

    # ------------------------------------------------------------------ score
    init = _init_samples(te.n_samples)
    free = {
        k: compare(m, te, horizon=None, init_samples=init, name=k, warn=False)
        for k, m in out.items()
    }
    one = {  # an output-error model (nss) has no predictor: its free run stands there
        k: compare(m, te, horizon=None if k == "nss" else 1, init_samples=init, name=k,
                   warn=False)
        for k, m in out.items()
    }  # fmt: skip
    groups: dict = {}
    fams_of: dict = {}
    for comps in (free, one):
        for fam, c in comps.items():
            for o, sc, r in c.scores.undefined:
                groups.setdefault(r, []).append((o, sc, f"{fam} {c.scores.horizon}"))
                fams_of.setdefault(r, set()).add(fam)
    for r, items in groups.items():
        warn(
            f"{src}: scores on the {block}: {undefined_message({r: items})}",
            UndefinedScoreWarning,
            [f for f in models if f in fams_of[r]],
        )
    by_n: dict = {}
    for fam, c in free.items():
        for s in (c.scores, one[fam].scores):
            if s.n_scored < MIN_SCORED:
                by_n.setdefault(s.n_scored, set()).add(fam)
    for n, fams in sorted(by_n.items()):
        fams = [f for f in models if f in fams]
        warn(
            f"{src}: scores are computed on {n} samples (fewer than {MIN_SCORED}) of the "
            f"{block} for {', '.join(fams)}: the relative standard error of an RMS over n "
            f"independent samples is about 1/sqrt(2n) ({100 / np.sqrt(2 * n):.0f} % here), so "
            "these fits say little; use a longer record or a `validation` record",
            ShortRecordWarning,
            fams,
        )
    all_w = tuple(f"{c.__name__}: {m}" for c, m, _ in issued)
    fam_w = {f: tuple(f"{c.__name__}: {m}" for c, m, fs in issued if f in fs) for f in out}
    return IdentifyResult(
        models=out,
        free_run=free,
        one_step=one,
        validation_source=te.source,
        orders=fitted,
        excitation=excitation,
        warnings=all_w,
        family_warnings=fam_w,
    )
