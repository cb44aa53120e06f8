"""``plan.png``: ponds, lines (or sample points), way-points, start and end, a scale bar and a
north arrow; and the helpers the report's pictures share (`thin_labels`, `save_png`).

Contract
--------
`plan_figure(plan)` draws the plan (east, north metres in the plan's frame): the title is the
fleet's (farm, ponds, AUPs, length in all, the longest AUP's time; a sampling plan's round
and verdict), the legend beside the map has one entry per AUP (its lines, length and time, or
ponds and round) and one per kind of marker. Coverage is drawn solid, transit (take-off to the
first area, area to area, to landing) dashed. The scale bar and the north arrow sit together in
a corner of the map that holds no marker, line or pond outline; when every corner holds some,
the map is extended below the farm and they go into that empty band. `plan_png(plan)` renders
it as PNG bytes.

`thin_labels(texts, fig)` hides every label whose box overlaps a label kept before it (first
come, first kept; the plan's area ids are thinned so too); `save_png(fig, path)` writes a
figure and closes it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never a window

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import PathPatch
from matplotlib.path import Path as MplPath
from matplotlib.text import Text

from gcs.planning.plan import AupPlan, FarmPlan

__all__ = [
    "AUP_COLOURS",
    "DPI",
    "farm_name",
    "plan_figure",
    "plan_png",
    "plt",
    "save_png",
    "thin_labels",
]

AUP_COLOURS = ("tab:red", "tab:purple", "tab:orange", "tab:green", "tab:brown", "tab:pink")
DPI = 110  # figures are drawn at the resolution they are saved at: label boxes stay true
_FURNITURE_GID = "map-furniture"  # the scale bar, its label and the north arrow


def _nice_length(span_m: float) -> float:
    """A round scale-bar length of about a fifth of the span (1, 2 or 5 x 10^k metres)."""
    target = max(span_m / 5.0, 1.0)
    exp = 10 ** math.floor(math.log10(target))
    return float(min((m * exp for m in (1, 2, 5, 10)), key=lambda v: abs(v - target)))


def thin_labels(texts: Sequence[Text], fig: Figure, pad_px: float = 1.0) -> list[Text]:
    """Hide each label of `texts` (in that order of priority) whose box on `fig`'s canvas,
    grown by `pad_px` pixels, overlaps the box of a label kept before it; returns the kept
    ones. Call it once the figure is laid out (a layout engine's figure is drawn first)."""
    if not texts:
        return []
    if fig.get_layout_engine() is not None:
        fig.draw_without_rendering()
    else:
        for ax in fig.axes:  # an equal aspect settles the axes' box (no drawing needed)
            ax.apply_aspect()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    boxes = [t.get_window_extent(renderer).padded(pad_px) for t in texts]
    cell = max(max(b.width for b in boxes), max(b.height for b in boxes), 1.0)
    grid: dict[tuple[int, int], list[Any]] = {}  # kept boxes by the grid cells they touch
    kept: list[Text] = []
    for text, box in zip(texts, boxes, strict=True):
        cells = [
            (i, j)
            for i in range(math.floor(box.x0 / cell), math.floor(box.x1 / cell) + 1)
            for j in range(math.floor(box.y0 / cell), math.floor(box.y1 / cell) + 1)
        ]
        if any(box.overlaps(other) for c in cells for other in grid.get(c, ())):
            text.set_visible(False)
            continue
        kept.append(text)
        for c in cells:
            grid.setdefault(c, []).append(box)
    return kept


def save_png(fig: Figure, path: Path | None = None) -> bytes:
    """Render `fig` as PNG (at its own dpi, cropped to what it draws), write it to `path` when
    given, close the figure; returns the bytes."""
    try:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=fig.dpi, bbox_inches="tight")
        data = buf.getvalue()
        if path is not None:
            path.write_bytes(data)
        return data
    finally:
        plt.close(fig)


def farm_name(plan: FarmPlan) -> str:
    """What the farm is called in a title: its file's name without the suffix."""
    source = plan.farm.source
    return Path(source).stem if source and not source.startswith("<") else "farm"


def plan_png(plan: FarmPlan, *, dpi: int = DPI) -> bytes:
    """Render the plan as PNG bytes (see the module docstring)."""
    return save_png(plan_figure(plan, dpi=dpi))


def plan_figure(plan: FarmPlan, *, dpi: int = DPI) -> Figure:
    """The plan picture as a matplotlib figure (see the module docstring); the caller closes
    it (`save_png`)."""
    fig, ax = plt.subplots(figsize=(9, 7), dpi=dpi)
    obstacles: list[np.ndarray] = []  # everything drawn, as points, for the furniture's corner
    for pond in plan.farm.ponds:
        rings = [pond.polygon_m.exterior, *pond.polygon_m.interiors]
        verts, codes = [], []
        for ring in rings:
            pts = list(ring.coords)
            verts += pts
            codes += [MplPath.MOVETO] + [MplPath.LINETO] * (len(pts) - 2) + [MplPath.CLOSEPOLY]
            obstacles.append(_densify(pts))
        ax.add_patch(
            PathPatch(MplPath(verts, codes), facecolor="#cfe8f7", edgecolor="#1f5f8b", lw=0.8)
        )
    many = sum(len(a.path_m) for a in plan.aups) > 400  # a big farm's way-points hide lines
    tags: list[Text] = []
    for k, aup in enumerate(plan.aups):
        colour = AUP_COLOURS[k % len(AUP_COLOURS)]
        _draw_aup(ax, aup, colour, small=many)
        path = np.asarray(aup.path_m, dtype=float)
        obstacles.append(_densify(path))
        where = [(a.area_id, a.route.entry) for a in aup.areas]
        where += [(v.area_id, v.point_m) for v in aup.visits]
        tags += [ax.annotate(text, xy, fontsize=7, color=colour, zorder=6) for text, xy in where]
    ax.set_aspect("equal")
    ax.autoscale_view()
    _add_furniture(ax, np.vstack(obstacles))
    ax.set_title(_title(plan), fontsize=10)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(
        handles=_legend_handles(plan, many),
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        fontsize=7.5,
        borderaxespad=0.0,
    )
    ax.grid(True, lw=0.3, alpha=0.5)
    thin_labels(tags, fig)
    return fig


def _densify(points: Any, n: int = 24) -> np.ndarray:
    """The vertices of a polyline and `n` points on each of its segments."""
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return p.reshape(-1, 2)
    f = np.linspace(0.0, 1.0, n, endpoint=False)[None, :, None]
    inner = p[:-1, None, :] + f * (p[1:, None, :] - p[:-1, None, :])
    return np.vstack([inner.reshape(-1, 2), p[-1:]])


def _draw_aup(ax: Any, aup: AupPlan, colour: str, *, small: bool) -> None:
    """One AUP's coverage (solid), transit (dashed), way-points, take-off and landing."""
    if aup.visits:  # sampling: the path is the sample points in order
        xs, ys = zip(*aup.path_m, strict=True)
        ax.plot(xs, ys, "-", color=colour, lw=0.9, zorder=3)
        sx, sy = zip(*(v.point_m for v in aup.visits), strict=True)
        ax.plot(sx, sy, "*", color=colour, ms=8, ls="none", zorder=4)
    else:
        gap = (math.nan, math.nan)  # one line per kind, broken between areas
        coverage: list[tuple[float, float]] = []
        transit: list[tuple[float, float]] = [aup.home_m]
        for a in aup.areas:
            coverage += [*a.route.waypoints, gap]
            transit += [a.route.waypoints[0], gap, a.route.waypoints[-1]]
        transit.append(aup.land_m)
        xs, ys = zip(*coverage, strict=True)
        ax.plot(xs, ys, "-", color=colour, lw=0.9, zorder=3)
        ax.plot(xs, ys, "o", color=colour, ms=1.2 if small else 2.5, ls="none", zorder=4)
        ax.plot(*zip(*transit, strict=True), "--", color=colour, lw=0.9, alpha=0.8, zorder=3)
        obs = [xy for a in aup.areas for xy, kind in a.waypoints if kind == "observation"]
        if obs:
            ox, oy = zip(*obs, strict=True)
            ax.plot(ox, oy, ".", color="0.35", ms=2, ls="none", zorder=4)
    ax.plot(*aup.home_m, "^", color="green", ms=10, ls="none", zorder=5, gid="take-off")
    ax.plot(*aup.land_m, "v", color="black", ms=9, mfc="none", ls="none", zorder=5, gid="landing")


def _legend_handles(plan: FarmPlan, small: bool) -> list[Line2D]:
    """One entry per AUP (colour, with its figures), then one per kind of line and marker."""
    handles = []
    sampling = plan.sampling
    for k, aup in enumerate(plan.aups):
        if sampling is not None:
            detail = (
                f"{len(aup.visits)} pond(s), {aup.path_length_m / 1000:.2f} km, "
                f"round ~{aup.duration_s / 60:.0f} min"
            )
        else:
            lines = sum(len(a.route.lines) for a in aup.areas)
            detail = (
                f"{lines} lines, {aup.path_length_m / 1000:.2f} km, ~{aup.duration_s / 60:.0f} min"
            )
        handles.append(
            Line2D(
                [], [], color=AUP_COLOURS[k % len(AUP_COLOURS)], lw=2, label=f"{aup.name}: {detail}"
            )
        )
    grey = "0.3"
    if sampling is not None:
        handles.append(
            Line2D(
                [], [], color=grey, marker="*", ms=8, ls="none", label="sample points (AUP colour)"
            )
        )
    else:
        handles += [
            Line2D([], [], color=grey, lw=0.9, label="coverage lines"),
            Line2D(
                [],
                [],
                color=grey,
                lw=0.9,
                ls="--",
                label="transit: take-off, area to area, landing",
            ),
            Line2D(
                [],
                [],
                color=grey,
                marker="o",
                ms=1.2 if small else 2.5,
                ls="none",
                label="main way-points (AUP colour)",
            ),
            Line2D(
                [], [], color="0.35", marker=".", ms=4, ls="none", label="observation way-points"
            ),
        ]
    handles += [
        Line2D([], [], color="green", marker="^", ms=8, ls="none", label="take-off"),
        Line2D([], [], color="black", marker="v", mfc="none", ms=8, ls="none", label="landing"),
        Line2D(
            [],
            [],
            color=grey,
            marker="$A1$",
            ms=9,
            ls="none",
            label="area (pond or part) id, at its entry",
        ),
    ]
    return handles


def _add_furniture(ax: Any, obstacles: np.ndarray) -> None:
    """The scale bar and the north arrow, together, in the first corner of the map (lower
    left, lower right, upper left, upper right) where their box holds none of `obstacles`
    ((N, 2) points in data metres); with none free, in a band added below the map."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    width, height = x1 - x0, y1 - y0
    span = max(width, height)
    bar = _nice_length(width)
    box_w = bar + 0.10 * span  # the bar, then the arrow at its right
    box_h = 0.10 * span
    gap = 0.02 * span
    corners = [
        (x0 + gap, y0 + gap),
        (x1 - gap - box_w, y0 + gap),
        (x0 + gap, y1 - gap - box_h),
        (x1 - gap - box_w, y1 - gap - box_h),
    ]
    pad = 0.01 * span
    for bx, by in corners:
        inside = (
            (obstacles[:, 0] >= bx - pad)
            & (obstacles[:, 0] <= bx + box_w + pad)
            & (obstacles[:, 1] >= by - pad)
            & (obstacles[:, 1] <= by + box_h + pad)
        )
        if not inside.any():
            break
    else:
        bottom = float(obstacles[:, 1].min()) if len(obstacles) else y0
        by = bottom - 2 * pad - box_h
        bx = x0 + gap
        ax.set_ylim(by - gap, y1)
    white = {"facecolor": "white", "edgecolor": "0.6", "alpha": 0.9, "boxstyle": "round"}
    bar_y = by + 0.25 * box_h
    ax.plot(
        [bx, bx + bar],
        [bar_y, bar_y],
        "k-",
        lw=3,
        zorder=8,
        gid=_FURNITURE_GID,
        solid_capstyle="butt",
    )
    label = f"{bar / 1000:g} km" if bar >= 1000 else f"{bar:g} m"
    ax.text(
        bx + bar / 2,
        bar_y + 0.12 * box_h,
        label,
        ha="center",
        va="bottom",
        fontsize=8,
        zorder=8,
        bbox=white,
        gid=_FURNITURE_GID,
    )
    ax_x = bx + bar + 0.05 * span
    ax.annotate(
        "N",
        xy=(ax_x, by + box_h),
        xytext=(ax_x, by + 0.2 * box_h),
        ha="center",
        va="center",
        fontsize=11,
        fontweight="bold",
        bbox=white,
        zorder=8,
        arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.5},
        gid=_FURNITURE_GID,
    )


def _title(plan: FarmPlan) -> str:
    """The fleet's title: farm, ponds, AUPs, and the whole plan's figures."""
    ponds = len(plan.farm.ponds)
    k = len(plan.aups)
    head = f"{farm_name(plan)}: {ponds} pond(s), {k} AUP(s)"
    s = plan.sampling
    if s is not None:
        verdict = "met" if s.met else "NOT met"
        return (
            f"{head}, sampling ({plan.params.sample}, {plan.params.dwell_s:g} s per pond)\n"
            f"round ~{s.round_s / 60:.0f} min (the longest AUP's); revisit every "
            f"{plan.params.revisit_s / 60:g} min {verdict}"
        )
    longest = max(plan.aups, key=lambda a: a.duration_s)
    total_km = sum(a.path_length_m for a in plan.aups) / 1000
    who = "" if k == 1 else f" for the longest AUP ({longest.name})"
    return (
        f"{head}, swath {plan.params.swath_m:g} m\n"
        f"{total_km:.2f} km of flight in all; ~{longest.duration_s / 60:.0f} min{who}"
    )
