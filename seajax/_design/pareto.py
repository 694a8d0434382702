r"""The Pareto front of co-designs: stiffness against tracking against interaction force.

`pareto_sweep` runs the gradient co-design (`optimise_codesign`) for every (stiffness,
force cap) pair of a grid in one `vmap` (stiffness fixed per run), and
`ParetoFront.nondominated` marks the safe designs that no other safe design beats in all
of stiffness, ISE and peak interaction force. `pareto_figure` draws the front with the
paper's Table 2 trials (`paper_trials`) placed in it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .codesign import CoDesignTask, TrialPoints, optimise_codesign

__all__ = ["ParetoFront", "pareto_sweep", "pareto_figure"]


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


class ParetoFront(eqx.Module):
    """`pareto_sweep` output, one entry per (stiffness, cap) run, flattened.

    **Fields:** `stiffness` (N/m per spring), `cap` (N), `lead` (m), `z` `(n, 8)`, `ise`
    (m^2 s), `peak_force` (N), `ok` (safe), `margins` `(n, 8)`. **Property:**
    `nondominated` (eager): safe designs that no other safe design beats in stiffness,
    ISE and peak force at once (all three minimised); `rows()` a list of dicts.
    """

    stiffness: Float[Array, " n"]  # N/m, per spring
    cap: Float[Array, " n"]  # N, interaction-force limit of the run
    lead: Float[Array, " n"]  # m
    z: Float[Array, "n 8"]  # design vectors
    ise: Float[Array, " n"]  # m^2 s
    peak_force: Float[Array, " n"]  # N, interaction
    ok: Bool[Array, " n"]
    margins: Float[Array, "n 8"]  # in the order of `CONSTRAINTS`

    @property
    def nondominated(self) -> np.ndarray:
        F = np.stack([np.asarray(self.stiffness), np.asarray(self.ise),
                      np.asarray(self.peak_force)], axis=1)  # fmt: skip
        ok = np.asarray(self.ok)
        nd = ok.copy()
        for i in np.flatnonzero(ok):
            others = F[ok]
            dom = np.all(others <= F[i], axis=1) & np.any(others < F[i], axis=1)
            nd[i] = not dom.any()
        return nd

    def rows(self) -> list[dict]:
        nd = self.nondominated
        return [
            {
                "k_N_per_mm": float(self.stiffness[i]) / 1e3,
                "cap_N": float(self.cap[i]),
                "lead_mm": float(self.lead[i]) * 1e3,
                "ise_m2s": float(self.ise[i]),
                "peak_force_N": float(self.peak_force[i]),
                "ok": bool(self.ok[i]),
                "pareto": bool(nd[i]),
            }  # fmt: skip
            for i in range(self.ise.shape[0])
        ]


def pareto_sweep(
    task: CoDesignTask,
    stiffness: Float[Array, " n_k"],
    caps: Float[Array, " n_c"],
    *,
    n_steps: int = 150,
    learning_rate: float = 0.05,
    z0: Float[Array, " 8"] | None = None,
) -> ParetoFront:
    """Gradient co-design for every (stiffness, force cap) pair, in one `vmap`.

    Each run fixes the stiffness (N/m per spring) and optimises lead and weights under
    the cap (N) from the baseline `task.z0(k)` (or `z0` with its stiffness replaced).
    """
    ks = _f(stiffness).ravel()
    cs = _f(caps).ravel()
    K, Cc = jnp.meshgrid(ks, cs, indexing="ij")
    K, Cc = K.ravel(), Cc.ravel()
    base = task.z0() if z0 is None else _f(z0)
    Z0 = jax.vmap(lambda k: base.at[0].set(jnp.log(k)))(K)
    run = jax.jit(
        jax.vmap(
            lambda z, c: optimise_codesign(
                task, z, cap=c, fix_stiffness=True, n_steps=n_steps, learning_rate=learning_rate
            )
        )
    )
    res = run(Z0, Cc)
    ev = res.evaluation
    return ParetoFront(stiffness=res.stiffness, cap=Cc, lead=res.lead, z=res.z, ise=ev.ise,
                       peak_force=ev.peak_force, ok=res.ok, margins=ev.report.margins)  # fmt: skip


def pareto_figure(front: ParetoFront, trials: TrialPoints | None = None, *, chosen=None):
    """Figure of the front: ISE vs stiffness and peak force vs ISE (matplotlib `Figure`).

    Safe designs are filled circles coloured by peak interaction force, unsafe ones grey
    crosses, non-dominated ones ringed; the paper's trials are blue diamonds (safe) or red
    squares (outside the envelope); `chosen` `(k N/m, ise, peak N)` a star.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    k = np.asarray(front.stiffness) / 1e3
    J = np.asarray(front.ise)
    F = np.asarray(front.peak_force)
    ok = np.asarray(front.ok)
    nd = front.nondominated
    fig = Figure(figsize=(11, 4.2), constrained_layout=True)
    ax1, ax2 = fig.subplots(1, 2)
    sc = None
    for ax, (x, y) in ((ax1, (k, J)), (ax2, (J, F))):
        ax.scatter(x[~ok], y[~ok], marker="x", c="0.6", label="unsafe")
        sc = ax.scatter(x[ok], y[ok], c=F[ok], cmap="viridis", s=28, label="safe")
        ax.scatter(x[nd], y[nd], facecolors="none", edgecolors="k", s=90, label="Pareto")
    if trials is not None:
        tk = np.asarray(trials.stiffness) / 1e3
        tJ, tF, tok = np.asarray(trials.ise), np.asarray(trials.peak_force), np.asarray(trials.ok)
        notes = []
        for i in range(tk.shape[0]):
            lab = f"T{i + 1}: {tk[i]:.0f} N/mm, {float(trials.speed_rpm[i]):.0f} rpm"
            lab += "" if tok[i] else " (unsafe)"
            kw = dict(
                marker="s" if not tok[i] else "D",
                s=60 if not tok[i] else 40,
                facecolors="w",
                edgecolors="tab:red" if not tok[i] else "tab:blue",
            )
            ax1.scatter([tk[i]], [tJ[i]], **kw)
            ax2.scatter([tJ[i]], [tF[i]], **kw)
            ax1.annotate(
                f"T{i + 1}", (tk[i], tJ[i]), fontsize=7, textcoords="offset points",
                xytext=(6 if i % 2 else -16, -10),
            )  # fmt: skip
            notes.append(lab)
        ax1.text(0.98, 0.7, "\n".join(notes), transform=ax1.transAxes, fontsize=7,
                 ha="right", va="top")  # fmt: skip
    if chosen is not None:
        ck, cJ, cF = chosen
        ax1.scatter([ck / 1e3], [cJ], marker="*", s=200, c="tab:orange", label="chosen")
        ax2.scatter([cJ], [cF], marker="*", s=200, c="tab:orange")
    ax1.set(xlabel="spring stiffness k per spring (N/mm)", ylabel="tracking ISE (m$^2$ s)",
            yscale="log", title="tracking vs stiffness")  # fmt: skip
    ax2.set(xlabel="tracking ISE (m$^2$ s)", ylabel="peak interaction force (N)", xscale="log",
            title="safety vs tracking")  # fmt: skip
    ax1.legend(fontsize=7)
    if sc is not None:
        fig.colorbar(sc, ax=ax2, label="peak interaction force (N)")
    return fig
