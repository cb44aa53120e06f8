"""``plan.png``: ponds, lines (or sample points), way-points, start and end, a scale bar and a
north arrow."""

from __future__ import annotations

import io
import math

import matplotlib

matplotlib.use("Agg")  # files only; never a window

import matplotlib.pyplot as plt
from matplotlib.patches import PathPatch
from matplotlib.path import Path as MplPath

from gcs.planner import FarmPlan

AUP_COLOURS = ("tab:red", "tab:purple", "tab:orange", "tab:green", "tab:brown", "tab:pink")


def _nice_length(span_m: float) -> float:
    """A round scale-bar length of about a fifth of the span (1, 2 or 5 x 10^k metres)."""
    target = max(span_m / 5.0, 1.0)
    exp = 10 ** math.floor(math.log10(target))
    return float(min((m * exp for m in (1, 2, 5, 10)), key=lambda v: abs(v - target)))


def plan_png(plan: FarmPlan, *, dpi: int = 110) -> bytes:
    """Render the plan as PNG bytes."""
    fig, ax = plt.subplots(figsize=(9, 7), dpi=dpi)
    try:
        for pond in plan.farm.ponds:
            rings = [pond.polygon_m.exterior, *pond.polygon_m.interiors]
            verts, codes = [], []
            for ring in rings:
                pts = list(ring.coords)
                verts += pts
                codes += [MplPath.MOVETO] + [MplPath.LINETO] * (len(pts) - 2) + [MplPath.CLOSEPOLY]
            ax.add_patch(
                PathPatch(MplPath(verts, codes), facecolor="#cfe8f7", edgecolor="#1f5f8b", lw=0.8)
            )
        for k, aup in enumerate(plan.aups):
            colour = AUP_COLOURS[k % len(AUP_COLOURS)]
            path = aup.path_m
            xs, ys = zip(*path, strict=True)
            ax.plot(xs, ys, "-", color=colour, lw=0.9, label=f"{aup.name} path", zorder=3)
            obs = [xy for a in aup.areas for xy, kind in a.waypoints if kind == "observation"]
            if obs:
                ox, oy = zip(*obs, strict=True)
                ax.plot(ox, oy, ".", color="0.35", ms=2, label="observation points", zorder=4)
            mx, my = zip(*path[1:-1], strict=True)
            if aup.visits:
                ax.plot(mx, my, "*", color=colour, ms=8, label="sample points", zorder=4)
            else:
                size = 2.5 if len(mx) < 400 else 1.2  # a big farm's way-points would hide lines
                ax.plot(mx, my, "o", color=colour, ms=size, label="main way-points", zorder=4)
            ax.plot(*aup.home_m, "^", color="green", ms=10, label="take-off", zorder=5)
            ax.plot(*aup.land_m, "v", color="black", ms=9, mfc="none", label="landing", zorder=5)
            tags = [(a.area_id, a.route.entry) for a in aup.areas]
            tags += [(v.area_id, v.point_m) for v in aup.visits]
            for text, xy in tags:
                ax.annotate(text, xy, fontsize=7, color=colour, zorder=6)
        ax.set_aspect("equal")
        ax.autoscale_view()
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        span = max(x1 - x0, y1 - y0)
        bar = _nice_length(x1 - x0)
        bx, by = x0 + 0.05 * (x1 - x0), y0 + 0.05 * (y1 - y0)
        white = {"facecolor": "white", "edgecolor": "0.6", "alpha": 0.9, "boxstyle": "round"}
        ax.plot([bx, bx + bar], [by, by], "k-", lw=3, zorder=8)
        label = f"{bar / 1000:g} km" if bar >= 1000 else f"{bar:g} m"
        ax.text(
            bx + bar / 2,
            by + 0.015 * span,
            label,
            ha="center",
            va="bottom",
            fontsize=8,
            zorder=8,
            bbox=white,
        )
        ax.annotate(
            "N",
            xy=(0.95, 0.96),
            xytext=(0.95, 0.86),
            xycoords="axes fraction",
            ha="center",
            va="center",
            fontsize=11,
            fontweight="bold",
            bbox=white,
            arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.5},
            zorder=8,
        )
        ax.set_title(_title(plan), fontsize=10)
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles, strict=True))
        ax.legend(unique.values(), unique.keys(), loc="upper left", fontsize=7, framealpha=0.85)
        ax.grid(True, lw=0.3, alpha=0.5)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", bbox_inches="tight")
        return buf.getvalue()
    finally:
        plt.close(fig)


def _title(plan: FarmPlan) -> str:
    ponds = len(plan.farm.ponds)
    s = plan.sampling
    if s is not None:
        verdict = "met" if s.met else "not met"
        return (
            f"{ponds} pond(s) sampled ({plan.params.sample}, {plan.params.dwell_s:g} s) by "
            f"{len(plan.aups)} AUP(s): round ~{s.round_s / 60:.0f} min, revisit "
            f"{plan.params.revisit_s / 60:g} min {verdict}"
        )
    a0 = plan.aups[0]
    return (
        f"{ponds} pond(s), swath {plan.params.swath_m:g} m, "
        f"{sum(len(a.route.lines) for a in a0.areas)} lines, "
        f"{a0.path_length_m / 1000:.2f} km, ~{a0.duration_s / 60:.0f} min"
    )
