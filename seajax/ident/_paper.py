r"""The paper's model comparison: Table 6 and Figs. 7, 8 and 10, reproduced side by side.

Three model families are identified from the same simulated SEA experiment
(`sea_dataset`, paper_notes.md item 10), split 70/15/15 in time order (Table 4), and scored on the
last 15 % in free-run simulation (MATLAB `compare`'s default, which the paper's fits
appear to be): the subspace state-space model (Sec. 3.1, `n4sid`, 4 states as the
paper's A), ARMAX (Sec. 4.1; orders not given, paper_notes.md item 11: `na = nb = nc = 2`,
`nk = 1` per output), and the network (Sec. 4.2): the paper's static 2-15-2 net
trained by Levenberg-Marquardt for up to 3000 epochs with early stopping (Table 4),
plus a NARX 8-15-2 net (paper_notes.md item 12). The paper's numbers are kept *only* as the
reference column (`PAPER_TABLE6`, `PAPER_SS_FIT`); nothing is fitted to them.
Mapping of outputs: the paper's "M2 velocity" is the carriage velocity `v1`, its "M3
velocity" the output velocity `v2` (paper_notes.md item 10).
"""

from __future__ import annotations

import equinox as eqx
import jax.random as jr
import numpy as np
from jaxtyping import PRNGKeyArray

from ._arx import armax
from ._compare import SCORE_NAMES, Comparison, compare
from ._data import IOData, split
from ._generate import sea_dataset
from ._nn import nn
from ._subspace import n4sid

__all__ = [
    "paper_table6",
    "Table6Result",
    "plot_comparison",
    "paper_figures",
    "PAPER_TABLE6",
    "PAPER_SS_FIT",
]

# Paper Table 6 (reference column only): (model, output) -> scores
_TABLE6_SCORES = ("mean", "sd", "mae", "rmse", "nrmse", "pearson", "spearman")
PAPER_TABLE6 = {
    key: dict(zip(_TABLE6_SCORES, row))
    for key, row in (
        (("ANN", "v1"), (1.1494, 0.6980, 0.1882, 0.2684, 0.2376, 0.9330, 0.8881)),
        (("ANN", "v2"), (1.1737, 0.6242, 0.0335, 0.0612, 0.0612, 0.9952, 0.8929)),
        (("ARMAX", "v1"), (1.1298, 0.7449, 0.2762, 0.3689, 0.3242, 0.8686, 0.6797)),
        (("ARMAX", "v2"), (1.1745, 0.6183, 0.0422, 0.0603, 0.0511, 0.9953, 0.8197)),
    )
}
PAPER_SS_FIT = {"v1": 53.0, "v2": 72.8}  # %, Sec. 3.1 (quoted as 0.530 and 0.728)

FAMILY = {"ss": "SS", "armax": "ARMAX", "nn_static": "ANN", "nn_narx": "ANN"}


class Table6Result(eqx.Module):
    """Result of `paper_table6`.

    - `free_run`: `{name: Comparison}` on the test block, free-run simulation, names
      `"ss"`, `"armax"`, `"nn_static"`, `"nn_narx"` (those fitted).
    - `one_step`: the same models' one-step-ahead comparisons.
    - `models`: the identified models; `test`: the scored block (`IOData`).
    - `settings`: what was run (orders, sample time, epochs, seeds), plain Python.
    """

    free_run: dict
    one_step: dict
    models: dict
    test: IOData
    settings: dict = eqx.field(static=True)

    def rows(self) -> list[dict]:
        """One row per (model, output): seajax's scores and the paper's, where it has them."""
        out = []
        for name, comp in self.free_run.items():
            s = comp.scores
            for i, o in enumerate(s.output_names):
                row = {"model": name, "output": o, "horizon": s.horizon, "initial": s.initial}
                row.update({k: float(np.asarray(getattr(s, k))[i]) for k in SCORE_NAMES})
                row["fit_1step"] = float(np.asarray(self.one_step[name].scores.fit)[i])
                ref = PAPER_TABLE6.get((FAMILY[name], o))
                if name == "nn_narx":
                    ref = None  # the paper's network is the static one
                row["paper"] = dict(ref) if ref else None
                row["paper_fit"] = PAPER_SS_FIT[o] if name == "ss" else None
                out.append(row)
        return out

    def to_markdown(self) -> str:
        """Table 6 as Markdown: seajax (free run on the test block) next to the paper."""
        cols = ("fit", "mean", "sd", "mae", "rmse", "nrmse_mean", "pearson", "spearman")
        lines = [
            "| model | output | " + " | ".join(cols) + " | paper (RMSE, NRMSE, Rp, Rs / fit) |",
            "|" + "---|" * (len(cols) + 3),
        ]
        for r in self.rows():
            p = r["paper"]
            ref = (
                f"{p['rmse']:.4f}, {p['nrmse']:.4f}, {p['pearson']:.4f}, {p['spearman']:.4f}"
                if p
                else (f"fit {r['paper_fit']:.1f} %" if r["paper_fit"] else "-")
            )
            vals = " | ".join(f"{r[c]:.4g}" for c in cols)
            lines.append(f"| {r['model']} | {r['output']} | {vals} | {ref} |")
        lines.append("")
        lines.append(
            f"Scores: {self.rows()[0]['horizon']} on the last 15 % "
            f"({self.test.n_samples} samples, dt = {self.test.dt} s); fit in %, "
            "velocities in m/s; the paper's units are not stated (paper_notes.md item 13)."
        )
        return "\n".join(lines)


def paper_table6(
    data: IOData | None = None,
    *,
    key: PRNGKeyArray,
    params=None,
    model: str = "stepper",
    n_samples: int = 4000,
    dt: float = 1e-3,
    ss_order: int = 4,
    armax_orders: tuple[int, int, int, int] = (2, 2, 2, 1),
    nn_epochs: int = 3000,
    narx: bool = True,
) -> Table6Result:
    """Identify the SEA three ways and score the models as the paper's Table 6.

    **Arguments:**

    - `data`: an identification record; default: `sea_dataset(params, key=..., model=model,
      n_samples=n_samples, dt=dt)` (stepper, microstep drive, inputs speed command and
      duty, outputs `v1`, `v2`).
    - `key`: randomness for the data (when generated) and the network initialisation.
    - `ss_order`: subspace model order (4, as the paper's A); `armax_orders`:
      `(na, nb, nc, nk)`; `nn_epochs`: Levenberg-Marquardt epochs (3000, Table 4);
      `narx`: also fit the NARX network.

    **Returns:** a `Table6Result` (`to_markdown()`, `rows()`, and `paper_figures`).
    """
    k_data, k_nn, k_narx = jr.split(key, 3)
    if data is None:
        data = sea_dataset(params, key=k_data, model=model, n_samples=n_samples, dt=dt)
    tr, va, te = split(data)
    na, nb, nc, nk = armax_orders
    models = {
        "ss": n4sid(tr, ss_order),
        "armax": armax(tr, na=na, nb=nb, nc=nc, nk=nk),
        "nn_static": nn(tr, va, key=k_nn, structure="static", hidden=15, epochs=nn_epochs).model,
    }
    if narx:
        models["nn_narx"] = nn(
            tr, va, key=k_narx, structure="narx", na=2, nb=2, hidden=15, epochs=nn_epochs
        ).model
    free = {k: compare(m, te, horizon=None, name=k) for k, m in models.items()}
    one = {k: compare(m, te, horizon=1, name=k) for k, m in models.items()}
    settings = dict(
        source=data.source,
        dt=data.dt,
        n_samples=data.n_samples,
        split=[tr.n_samples, va.n_samples, te.n_samples],
        ss_order=ss_order,
        armax_orders=dict(na=na, nb=nb, nc=nc, nk=nk),
        nn_epochs=nn_epochs,
        nn_hidden=15,
        narx_lags=dict(na=2, nb=2, nk=1),
    )
    return Table6Result(free_run=free, one_step=one, models=models, test=te, settings=settings)


def plot_comparison(comparison: Comparison, data: IOData, *, title: str = ""):
    """Measured and model outputs over time, one panel per output (Figs. 7, 8, 10).

    **Returns:** a `matplotlib.figure.Figure` (nothing is written to disk).
    """
    # imported here: matplotlib (about 0.5 s) only for figures, not for `import seajax.ident`
    from matplotlib.figure import Figure

    n_y = data.n_y
    fig = Figure(figsize=(8, 2.6 * n_y), constrained_layout=True)
    axes = fig.subplots(n_y, 1, squeeze=False)[:, 0]
    t = np.asarray(data.t)
    y, yh = np.asarray(data.y), np.asarray(comparison.yhat)
    s = comparison.scores
    for i, ax in enumerate(axes):
        unit = data.output_units[i]
        ax.plot(t, y[:, i], color="0.3", lw=1.0, label="measured")
        ax.plot(
            t,
            yh[:, i],
            color="C0",
            lw=1.0,
            label=f"{comparison.name or 'model'} (fit {float(s.fit[i]):.1f} %)",
        )
        ax.set_ylabel(f"{data.output_names[i]} ({unit})" if unit else data.output_names[i])
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(title or f"{comparison.name}: {s.horizon}, {s.initial}", fontsize=9)
    return fig


def paper_figures(result: Table6Result) -> dict:
    """`{"fig7": SS, "fig8": ARMAX, "fig10": network}` figures on the test block (free run)."""
    nn_name = "nn_static" if "nn_static" in result.free_run else "nn_narx"
    spec = {
        "fig7": ("ss", "Fig. 7: state-space model (n4sid)"),
        "fig8": ("armax", "Fig. 8: ARMAX model"),
        "fig10": (nn_name, "Fig. 10: neural network (static 2-15-2, LM)"),
    }
    return {
        k: plot_comparison(result.free_run[n], result.test, title=f"{t}, free run")
        for k, (n, t) in spec.items()
    }
