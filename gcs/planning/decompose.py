"""Exact coverage of non-convex ponds and ponds with no-fly holes, without leaving the pond.

Boustrophedon cell decomposition along a sweep direction: the coverage lines are stacked across
the pond as in the convex case, and each line is cut where it leaves the pond or meets a hole.
Going from one line to the next, a run of pieces that overlap one-to-one forms a cell, which is
covered back and forth; where pieces split or merge (at a hole, a notch or a bay) new cells begin,
as at the critical points of Choset's decomposition. Each piece is stretched along its line over
the pond's extent inside its own strip, never into a hole, so corners are covered. Cells are
ordered and entered by the same nearest-neighbour, 2-opt and exact dynamic programme as ponds,
with every turn and transit routed inside the pond by a visibility-graph shortest path. Several
directions are tried (the pond's edges and its minimum-width direction); the shortest flight wins.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry

from gcs.core.errors import ParamError
from gcs.core.frames import EastNorth
from gcs.planning.coverage import (
    AreaRoute,
    allowed_area,
    boustrophedon,
    convex_hull,
    coverage_ratio,
    line_count,
    min_width,
)
from gcs.planning.routing import best_routes, visit_order
from gcs.planning.visibility import SafePaths

Line = tuple[EastNorth, EastNorth]
#: At most this many sweep directions are tried per pond.
MAX_DIRECTIONS = 10
#: A plan covering less than this share of the pond is taken only if none covers more.
MIN_COVERAGE = 0.995


@dataclass(frozen=True, slots=True)
class _Frame:
    """Rotation into (s, t): s along the lines, t across them."""

    u: tuple[float, float]
    n: tuple[float, float]

    @classmethod
    def at(cls, azimuth_deg: float) -> _Frame:
        a = math.radians(azimuth_deg)
        return cls((math.sin(a), math.cos(a)), (-math.cos(a), math.sin(a)))

    def to_st(self, geom: Polygon) -> Polygon:
        m = np.array([self.u, self.n]).T
        return shapely.transform(geom, lambda xy: xy @ m)

    def to_xy(self, s: float, t: float) -> EastNorth:
        return EastNorth(s * self.u[0] + t * self.n[0], s * self.u[1] + t * self.n[1])


def _intervals(geom: object) -> list[tuple[float, float]]:
    """The s-ranges of the line pieces of an intersection result."""
    parts = getattr(geom, "geoms", [geom])
    out = []
    for g in parts:
        if isinstance(g, LineString) and g.length > 1e-9:
            xs = np.asarray(g.coords)[:, 0]
            out.append((float(xs.min()), float(xs.max())))
    return sorted(out)


def _polygons(geom: object) -> list[Polygon]:
    parts = getattr(geom, "geoms", [geom])
    return [g for g in parts if isinstance(g, Polygon) and g.area > 1e-9]


def sweep_cells(
    region_m: Polygon, allowed_m: Polygon, azimuth_deg: float, swath_m: float
) -> tuple[float, list[list[Line]], list[list[Line]]]:
    """Back-and-forth lines over ``region_m`` at ``azimuth_deg``, cut where they meet a hole or
    leave the region, grouped two ways.

    Returns ``(spacing_m, cells, rows)``: ``cells`` are the decomposition's cells, each its lines
    in stacking order; ``rows`` are the pieces of each line in order along it. All pieces point
    the same way. Their ends may reach into ``allowed_m`` beyond the region, never out of it.
    """
    frame = _Frame.at(azimuth_deg)
    region = frame.to_st(region_m)
    allowed = frame.to_st(allowed_m)
    s0, t0, s1, t1 = region.bounds
    n_lines = line_count(t1 - t0, swath_m)
    d = (t1 - t0) / n_lines
    pad = 1.0 + (s1 - s0)
    rows: list[list[tuple[float, float, float, float]]] = []  # per line: (ea, eb, oa, ob)
    for k in range(n_lines):
        t = t0 + (k + 0.5) * d
        centre = region.intersection(LineString([(s0 - pad, t), (s1 + pad, t)]))
        band = _polygons(region.intersection(shapely.box(s0 - pad, t - d / 2, s1 + pad, t + d / 2)))
        row = []
        touched: set[int] = set()
        for a, b in _intervals(centre):
            mid = Point((a + b) / 2, t)
            lo, hi = a, b
            for i, comp in enumerate(band):
                if comp.distance(mid) < 1e-7:
                    touched.add(i)
                    cs0, _, cs1, _ = comp.bounds
                    lo, hi = min(lo, cs0), max(hi, cs1)
            row.append((*_clip(allowed, t, lo, hi, (a + b) / 2), a, b))
        for i, comp in enumerate(band):  # a bump between lines that no line crosses
            if i not in touched:
                cs0, _, cs1, _ = comp.bounds
                pieces = _intervals(allowed.intersection(LineString([(cs0, t), (cs1, t)])))
                if pieces:
                    a, b = max(pieces, key=lambda p: p[1] - p[0])
                    row.append((a, b, a, b))
        rows.append(sorted(row))
    cells = _chain(rows, allowed, t0, d)
    out = [[(frame.to_xy(a, t), frame.to_xy(b, t)) for a, b, t in cell] for cell in cells]
    lines = [
        [(frame.to_xy(a, t), frame.to_xy(b, t)) for a, b, _, _ in row]
        for row, t in ((r, t0 + (k + 0.5) * d) for k, r in enumerate(rows))
        if row
    ]
    return d, out, lines


def _clip(allowed: Polygon, t: float, lo: float, hi: float, s_mid: float) -> tuple[float, float]:
    """The piece of the stretched line [lo, hi] at t inside ``allowed`` that holds ``s_mid``."""
    for a, b in _intervals(allowed.intersection(LineString([(lo, t), (hi, t)]))):
        if a - 1e-7 <= s_mid <= b + 1e-7:
            return a, b
    return s_mid, s_mid


def _chain(
    rows: list[list[tuple[float, float, float, float]]], allowed: Polygon, t0: float, d: float
) -> list[list[tuple[float, float, float]]]:
    """Group line pieces into cells: runs that overlap one-to-one from line to line."""
    down: list[list[list[int]]] = []
    for k in range(len(rows) - 1):
        links: list[list[int]] = [[] for _ in rows[k]]
        ta, tb = t0 + (k + 0.5) * d, t0 + (k + 1.5) * d
        for i, (_, _, a0, a1) in enumerate(rows[k]):
            for j, (_, _, b0, b1) in enumerate(rows[k + 1]):
                lo, hi = max(a0, b0), min(a1, b1)
                if lo <= hi and allowed.buffer(1e-6).covers(
                    LineString([((lo + hi) / 2, ta), ((lo + hi) / 2, tb)])
                ):
                    links[i].append(j)
        down.append(links)
    up_count = [[0] * len(r) for r in rows]
    for k, links in enumerate(down):
        for js in links:
            for j in js:
                up_count[k + 1][j] += 1
    cell_of: dict[tuple[int, int], int] = {}
    cells: list[list[tuple[float, float, float]]] = []
    for k, row in enumerate(rows):
        t = t0 + (k + 0.5) * d
        for j, (ea, eb, _, _) in enumerate(row):
            parent = None
            if k > 0 and up_count[k][j] == 1:
                i = next(i for i, js in enumerate(down[k - 1]) if j in js)
                if len(down[k - 1][i]) == 1:
                    parent = cell_of[(k - 1, i)]
            if parent is None:
                parent = len(cells)
                cells.append([])
            cell_of[(k, j)] = parent
            cells[parent].append((ea, eb, t))
    return cells


def _directions(region_m: Polygon) -> list[float]:
    """Candidate line azimuths: the minimum-width one, then the directions of the outline's
    longest edges (lines along an edge leave no slivers there; holes' edges are not tried)."""
    hull = convex_hull(np.asarray(shapely.get_coordinates(region_m)))
    found = [min_width(hull).azimuth_deg]
    e = np.diff(np.asarray(region_m.exterior.coords), axis=0)
    edges = [
        (float(length), math.degrees(math.atan2(dx, dy)) % 180.0)
        for (dx, dy), length in zip(e, np.hypot(e[:, 0], e[:, 1]), strict=True)
    ]
    for _, az in sorted(edges, reverse=True):
        if len(found) == MAX_DIRECTIONS:
            break
        if all(abs((az - f + 90.0) % 180.0 - 90.0) > 1.0 for f in found):
            found.append(az)
    return found


def cell_routes(
    pond_m: Polygon,
    swath_m: float,
    margin_m: float,
    u_turn_cost_m: float,
    no_fly_m: BaseGeometry | None = None,
) -> tuple[AreaRoute, ...]:
    """Route options over the pond's cells at the best direction (entries at its four corners).

    Every way-point and leg stays within ``allowed_area`` of the margin-inset pond.
    """
    region = pond_m if margin_m == 0 else pond_m.buffer(-margin_m, join_style="mitre")
    if not isinstance(region, Polygon) or region.is_empty:
        raise ParamError(
            "margin_m", margin_m, "splits or removes the pond", "give a smaller {name}"
        )
    allowed = allowed_area(region, swath_m)
    if no_fly_m is not None:  # holes of the whole pond next to this part of it
        free = allowed.difference(no_fly_m)
        allowed = max(_polygons(free), key=lambda g: g.area) if _polygons(free) else allowed
    safe = SafePaths(allowed)
    x0, y0, x1, y1 = region.bounds
    corners = [_nearest_inside(allowed, c) for c in ((x0, y0), (x1, y1), (x0, y1), (x1, y0))]
    best: tuple[tuple[bool, float], tuple[AreaRoute, ...]] | None = None
    for az in _directions(region):
        spacing, cells, rows = sweep_cells(region, allowed, az, swath_m)
        # The cells flown one after the other, each at this direction or its own minimum-width
        # one; or every line whole, around what cuts it (one cell: cheaper where holes are small).
        cell_options = [
            _options([[line] for line in c], az, spacing, safe)
            + _own_direction_options(c, region, allowed, spacing, swath_m, az, safe)
            for c in cells
        ]
        candidates = [list(_options(rows, az, spacing, safe))]
        if len(cells) > 1:
            for start, end in ((corners[0], corners[1]), (corners[2], corners[3])):
                order = visit_order([_centre(c) for c in cells], start, end)
                # Straight-line transits in the search (a lower bound); the chosen ones are then
                # routed inside the pond.
                chosen = best_routes([cell_options[i] for i in order], start, end)
                route = _join(chosen, safe, az, spacing)
                candidates.append([route, route.reversed()])
        for routes in candidates:
            cost = min(r.length_m + u_turn_cost_m * r.turning_rad / math.pi for r in routes)
            # A decomposition that leaves more than half a percent uncovered (cells ending on a
            # hole's edge can) only wins when nothing better covers: coverage before length.
            covered = coverage_ratio(region, routes[0].legs, swath_m)
            key = (covered < MIN_COVERAGE, cost)
            if best is None or key < best[0]:
                best = (key, tuple(routes))
    assert best is not None
    return best[1]


def _own_direction_options(
    cell: list[Line],
    region: Polygon,
    allowed: Polygon,
    spacing: float,
    swath_m: float,
    az: float,
    safe: SafePaths,
) -> list[AreaRoute]:
    """The cell swept again along its own minimum-width direction, where that differs."""
    strips = [LineString(line).buffer(spacing / 2, cap_style="flat") for line in cell]
    cell_area = shapely.union_all(strips).intersection(region)
    if not isinstance(cell_area, Polygon) or cell_area.area <= 0:
        return []
    own = min_width(convex_hull(np.asarray(shapely.get_coordinates(cell_area)))).azimuth_deg
    if abs((own - az + 90.0) % 180.0 - 90.0) <= 1.0:
        return []
    inside = allowed.intersection(cell_area.buffer(swath_m / 2.0, join_style="mitre"))
    if not isinstance(inside, Polygon):
        return []
    own_spacing, _, rows = sweep_cells(cell_area, inside, own, swath_m)
    return _options(rows, own, own_spacing, safe)


def _nearest_inside(area: Polygon, p: tuple[float, float]) -> EastNorth:
    q = shapely.ops.nearest_points(area, Point(p))[0]
    return EastNorth(float(q.x), float(q.y))


def _centre(cell: Sequence[Line]) -> EastNorth:
    pts = np.asarray([p for line in cell for p in line])
    return EastNorth(float(pts[:, 0].mean()), float(pts[:, 1].mean()))


def _options(rows: list[list[Line]], az: float, spacing: float, safe: SafePaths) -> list[AreaRoute]:
    """The four back-and-forth routes over rows of pieces, turns routed inside the area."""
    if not rows:
        return []
    out = []
    for stack in (rows, rows[::-1]):
        for flip in (False, True):
            pts, flown = boustrophedon(stack, flip, safe.via)
            out.append(AreaRoute.of(pts, flown, az, spacing))
    return out


def _join(parts: Sequence[AreaRoute], safe: SafePaths, az: float, spacing: float) -> AreaRoute:
    pts: list[EastNorth] = []
    lines: list[Line] = []
    for r in parts:
        if pts:
            pts.extend(safe.via(pts[-1], r.entry))
        pts.extend(r.waypoints)
        lines.extend(r.lines)
    return AreaRoute.of(pts, lines, az, spacing, len(parts))
