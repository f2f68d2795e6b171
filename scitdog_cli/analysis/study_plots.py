"""Figures of the parameter studies (issue 21): Morris ``mu*`` against ``sigma``, Sobol indices
with their intervals, and the controller families' Pareto fronts with the paper's controllers.

Each function takes the command's result (``scitdog sensitivity`` / ``scitdog design``, as in
their JSON) and writes one PNG; the figure is returned by the ``*_fig`` functions for tests.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .plots import CONTROLLER_COLORS, color_for

#: what each verdict quantity is, for axis titles (scale, unit)
QUANTITY_TEXT = {
    "diff_knee_load_avg_peak_Nm": ("knee-load peak: nonlinear - best linear", 1.0, "Nm"),
    "diff_com_drop_from_ref_max_m": ("COM drop: nonlinear - best linear", 1e3, "mm"),
    "diff_com_dip_below_stand_m": ("COM dip: nonlinear - best linear", 1e3, "mm"),
    "c4_margin": ("C4 margin (< 0: C4 holds)", 1.0, "-"),
}


def quantity_text(q: str) -> tuple[str, float, str]:
    if q in QUANTITY_TEXT:
        return QUANTITY_TEXT[q]
    return q, 1.0, ""


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def morris_fig(res: dict):
    """One panel per verdict quantity: each parameter at (``mu*``, ``sigma``), ``mu*``'s bootstrap
    interval as a horizontal bar, labelled; the 1:1 line (sigma > mu*: the parameter's effect
    depends on the others or is not monotone)."""
    m = res["morris"]
    qs = list(m["indices"])
    fig = _figure(4.6 * len(qs), 4.4)
    axs = fig.subplots(1, len(qs), squeeze=False)[0]
    for ax, q in zip(axs, qs, strict=True):
        ind = m["indices"][q]
        title, sc, unit = quantity_text(q)
        mu = np.asarray(ind["mu_star"], float) * sc
        ci = np.asarray(ind["mu_star_conf"], float) * sc
        sg = np.asarray(ind["sigma"], float) * sc
        ok = np.isfinite(mu) & np.isfinite(sg)
        ax.errorbar(mu[ok], sg[ok], xerr=np.nan_to_num(ci[ok]), fmt="o", color="tab:blue", ms=5, capsize=2, lw=0.8)
        top = float(np.nanmax(np.concatenate([mu[ok] + np.nan_to_num(ci[ok]), sg[ok]]))) if ok.any() else 1.0
        ax.plot([0, top], [0, top], ":", color="grey", lw=0.8)
        order = np.argsort(-np.nan_to_num(mu))
        for rank, i in enumerate(order):
            if not ok[i]:
                continue
            if rank < 6 or mu[i] > 0.1 * top:
                ax.annotate(ind["names"][i], (mu[i], sg[i]), textcoords="offset points", xytext=(4, 4), fontsize=7)
        u = f" [{unit}]" if unit and unit != "-" else ""
        ax.set_xlabel(f"mu* (mean |effect| over the range){u}")
        ax.set_ylabel(f"sigma{u}")
        ax.set_title(title, fontsize=9)
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Morris screening: {m['trajectories']} trajectories x {len(m['names']) + 1} points, "
                 f"{m['levels']} levels (bars: 95 % bootstrap interval of mu*)", fontsize=10)
    return fig


def morris_figure(res: dict, path: Path) -> Path:
    return _save(morris_fig(res), path)


def sobol_fig(res: dict):
    """One panel per verdict quantity: first-order (S1) and total-order (ST) index of every
    parameter of the Sobol phase with its bootstrap interval."""
    s = res["sobol"]
    qs = list(s["indices"])
    names = s["names"]
    fig = _figure(max(4.2, 0.55 * len(names) + 1.8) * len(qs) / 1.4, 4.4)
    axs = fig.subplots(1, len(qs), squeeze=False, sharey=True)[0]
    x = np.arange(len(names))
    for ax, q in zip(axs, qs, strict=True):
        ind = s["indices"][q]
        for off, k, col in ((-0.19, "S1", "tab:blue"), (0.19, "ST", "tab:red")):
            v = np.asarray(ind[k], float)
            e = np.asarray(ind[f"{k}_conf"], float)
            ax.bar(x + off, np.nan_to_num(v), width=0.38, color=col, alpha=0.8,
                   label="first order S1" if k == "S1" else "total order ST")
            ax.errorbar(x + off, np.nan_to_num(v), yerr=np.nan_to_num(e), fmt="none", ecolor="k", lw=0.8, capsize=2)
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=45, ha="right", fontsize=8)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(quantity_text(q)[0] + f"\n({ind.get('base_samples_used', '?')} of {ind.get('base_samples', '?')} "
                     "base samples)", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axs[0].set_ylabel("Sobol index (share of the variance)")
    h, lab = axs[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    fig.suptitle(f"Sobol indices with {100 * s['level']:g} % bootstrap intervals ({s['base_samples']} base samples, "
                 f"{s['points']} points)", fontsize=10)
    return fig


def sobol_figure(res: dict, path: Path) -> Path:
    return _save(sobol_fig(res), path)


FAMILY_COLORS = {"linear": "#1f77b4", "nonlinear": "#555555"}


def pareto_fig(res: dict):
    """Every trial of every family (small markers), each family's front (steps), the paper's
    five controllers (their colours, labelled); lower left is better."""
    fig = _figure(7.6, 6.0)
    ax = fig.subplots()
    mx, my = res["metrics"][0], res["metrics"][1]
    sx, ux = (1e3, "mm") if mx.endswith("_m") else (1.0, "Nm")
    sy, uy = (1e3, "mm") if my.endswith("_m") else (1.0, "Nm")
    for i, (fam, f) in enumerate(res["families"].items()):
        col = FAMILY_COLORS.get(fam, color_for(fam, i))
        pts = np.asarray([t["values"] for t in f["trials"] if t.get("values")], float).reshape(-1, 2)
        if len(pts):
            ax.scatter(pts[:, 0] * sx, pts[:, 1] * sy, s=10, color=col, alpha=0.35, lw=0,
                       label=f"{fam} family: {len(pts)} trials")
        fr = np.asarray(f["front"], float).reshape(-1, 2)
        if len(fr):
            xs = np.repeat(fr[:, 0], 2)[1:]
            ys = np.repeat(fr[:, 1], 2)[:-1]
            ax.plot(xs * sx, ys * sy, "-", color=col, lw=1.6, label=f"{fam} front ({len(fr)} points)")
            ax.scatter(fr[:, 0] * sx, fr[:, 1] * sy, s=22, color=col, edgecolors="k", lw=0.4, zorder=4)
    named = [(c, v) for c, v in res.get("paper_controllers", {}).items() if v.get("values")]
    for c, v in named:
        ax.scatter([v["values"][0] * sx], [v["values"][1] * sy], marker="*", s=230,
                   color=CONTROLLER_COLORS.get(c, "tab:purple"), edgecolors="k", lw=0.6, zorder=6)
    ax.margins(x=0.15, y=0.12)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    for c, v in named:
        px, py = v["values"][0] * sx, v["values"][1] * sy
        right, up = px < 0.5 * (x0 + x1), py < 0.5 * (y0 + y1)
        ax.annotate(c, (px, py), textcoords="offset points", xytext=(9 if right else -9, 7 if up else -7),
                    ha="left" if right else "right", va="bottom" if up else "top", fontsize=8)
    ax.set_xlabel(f"{mx} [{ux}] (mean over {res['seeds']} seeds)")
    ax.set_ylabel(f"{my} [{uy}]")
    ax.set_title(f"{res['study']}: the controller families under one budget ({res['budget']} trials each), "
                 "lower left is better", fontsize=9)
    ax.grid(alpha=0.3)
    h, lab = ax.get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=2, fontsize=8, frameon=False,
               title="stars: the paper's five controllers", title_fontsize=8)
    return fig


def pareto_figure(res: dict, path: Path) -> Path:
    return _save(pareto_fig(res), path)


def finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)
