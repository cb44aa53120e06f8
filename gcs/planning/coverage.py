"""Exact minimum-width back-and-forth (BFP) coverage of one convex area, in local metres.

The paper's core (Algorithms 1-3): the convex hull, its antipodal pairs (Shamos), the minimum
width by rotating calipers, BFP lines parallel to the supporting edge that attains it, and the entry
and exit that minimise transit from take-off and to landing.

Rotating calipers, vectorised: on a counter-clockwise convex polygon the edge directions increase
monotonically through one turn. The vertex farthest from edge i (its antipodal vertex, where the
opposite caliper touches) is where the edge direction passes ``angle_i + pi``, so all calipers are
found by merging the edge-angle sequence with itself shifted by pi (one ``searchsorted``). The width
function of a convex polygon is minimised with a caliper flush with an edge, so the minimum over
edges of the distance to their antipodal vertex is the exact minimum width.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import LineString, Polygon

from gcs.core.errors import ParamError, PlanError
from gcs.core.frames import EastNorth, pairs_array

#: Points and lines are in the farm's local plane (`EastNorth`); hulls and other arrays are
#: (n, 2) of (east, north) too.
Array = NDArray[np.float64]

#: Directions whose line count ties with the best are compared by flight length (Algorithm 1);
#: at most this many of the narrowest are tried (a circle has thousands of near-equal edges).
MAX_DIRECTION_CANDIDATES = 8


# --- hull and calipers --------------------------------------------------------------------------


def _next(a: Array) -> Array:
    """``a`` shifted by one, wrapping (``np.roll(a, -1)``, which is ten times slower)."""
    return np.concatenate((a[1:], a[:1]))


def _prev(a: Array) -> Array:
    """``a`` shifted back by one, wrapping (``np.roll(a, 1)``)."""
    return np.concatenate((a[-1:], a[:-1]))


def convex_hull(points_m: Array) -> Array:
    """Convex hull of (n, 2) points as (m, 2) vertices, counter-clockwise, no collinear vertices."""
    pts = np.asarray(points_m, dtype=float)
    # The hull of one LineString through the points: GEOS builds one geometry, not n points.
    hull = shapely.convex_hull(shapely.linestrings(pts)) if len(pts) > 1 else Polygon()
    if not isinstance(hull, Polygon) or hull.area <= 0.0:
        raise PlanError(
            f"points span no area (hull is a {hull.geom_type}); give at least 3 corners"
        )
    ring = np.asarray(shapely.get_coordinates(hull))[:-1]
    x, y = ring[:, 0], ring[:, 1]
    # GEOS returns the hull without collinear vertices; its orientation is not promised.
    ring = ring if float(x @ _next(y) - _next(x) @ y) > 0 else ring[::-1]
    # Vertices a billionth of the hull's size apart are one vertex (their edge has no direction).
    step = np.hypot(*(_next(ring) - ring).T)
    keep = step > 1e-9 * float(np.ptp(ring, axis=0).max())
    return ring if keep.all() else ring[keep]


def caliper_widths(hull_m: Array) -> tuple[NDArray[np.int64], Array]:
    """For each edge i (hull[i] -> hull[i+1]): its antipodal vertex and the width across it."""
    n = len(hull_m)
    e = _next(hull_m) - hull_m
    ex, ey = e[:, 0], e[:, 1]
    # Edge directions relative to edge 0 increase through one turn on a counter-clockwise hull.
    angle = np.arctan2(ey, ex)
    rel = (angle - angle[0]) % (2.0 * math.pi)
    # Vertex j starts the first edge turned at least pi from edge i: the opposite caliper touches
    # it, so it is the vertex farthest from edge i. Where that edge is parallel to edge i (a
    # floating-point tie) both of its ends are equally far, so either is exact.
    j = np.searchsorted(np.concatenate((rel, rel + 2.0 * math.pi)), rel + math.pi) % n
    v = hull_m[j] - hull_m
    width = (ex * v[:, 1] - ey * v[:, 0]) / np.hypot(ex, ey)
    return j.astype(np.int64), width


def edge_calipers(hull_m: Array) -> NDArray[np.int64]:
    """For each edge i (hull[i] -> hull[i+1]) the index of its antipodal vertex (farthest away)."""
    return caliper_widths(hull_m)[0]


def _edge_distance(
    hull_m: Array, edge_idx: NDArray[np.int64], vert_idx: NDArray[np.int64]
) -> Array:
    """Distance of vertices from the supporting lines of edges (broadcasting index arrays)."""
    n = len(hull_m)
    a = hull_m[edge_idx]
    e = hull_m[(edge_idx + 1) % n] - a
    v = hull_m[vert_idx] - a
    cross = e[..., 0] * v[..., 1] - e[..., 1] * v[..., 0]
    return np.asarray(cross / np.hypot(e[..., 0], e[..., 1]), dtype=float)


def antipodal_pairs(hull_m: Array) -> set[tuple[int, int]]:
    """All antipodal vertex pairs (i < j) of a counter-clockwise convex polygon (Shamos).

    Two vertices are antipodal when parallel lines of support pass through them; every such pair
    is an end of an edge together with that edge's antipodal vertex, or two vertices of two
    parallel edges.
    """
    n = len(hull_m)
    anti, widths = caliper_widths(hull_m)
    edge = np.arange(n)
    pairs: set[tuple[int, int]] = set()
    for k in (0, 1, -1):  # the antipodal vertex, and the ends of a parallel opposite edge
        opposite = (anti + k) % n
        touching = np.abs(_edge_distance(hull_m, edge, opposite) - widths) <= 1e-9 * (
            1.0 + np.abs(widths)
        )
        for i, j in zip(edge[touching].tolist(), opposite[touching].tolist(), strict=True):
            for end in (i, (i + 1) % n):
                if end != j:
                    pairs.add((min(end, j), max(end, j)))
    return pairs


@dataclass(frozen=True, slots=True)
class EdgeWidth:
    """The width of a convex polygon measured across one of its edges."""

    edge_index: int
    width_m: float
    azimuth_deg: float  # direction of the edge, clockwise from north, folded to [0, 180)


def _edge_width(hull_m: Array, i: int, width_m: float) -> EdgeWidth:
    e = hull_m[(i + 1) % len(hull_m)] - hull_m[i]
    return EdgeWidth(i, width_m, math.degrees(math.atan2(e[0], e[1])) % 180.0)


def edge_widths(hull_m: Array) -> tuple[EdgeWidth, ...]:
    """The caliper width across every hull edge, narrowest first."""
    _, widths = caliper_widths(hull_m)
    return tuple(_edge_width(hull_m, int(i), float(widths[i])) for i in np.argsort(widths))


def min_width(hull_m: Array) -> EdgeWidth:
    """The exact minimum width of a convex polygon and the edge that attains it."""
    _, widths = caliper_widths(hull_m)
    i = int(np.argmin(widths))
    return _edge_width(hull_m, i, float(widths[i]))


# --- back-and-forth lines -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Sweep:
    """Back-and-forth lines across one area in one direction, in the order they are stacked."""

    azimuth_deg: float
    width_m: float
    spacing_m: float
    lines: tuple[tuple[EastNorth, EastNorth], ...]  # each line (start, end), all one way


def line_count(usable_width_m: float, swath_m: float) -> int:
    """``max(1, ceil(w / swath))``: the fewest lines whose strips span the width."""
    if swath_m <= 0 or not math.isfinite(swath_m):
        raise PlanError(f"swath_m={swath_m:g} must be a finite number > 0")
    ratio = usable_width_m / swath_m
    # A width that is an exact multiple of the swath up to rounding needs no extra line.
    return max(1, math.ceil(ratio - 1e-9))


def sweep_lines(area_m: Polygon, hull_m: Array, edge: EdgeWidth, swath_m: float) -> Sweep:
    """Lines parallel to ``edge``, evenly spread, first and last half a strip inside.

    Each line runs over the whole extent of the area inside its strip (the band of one spacing
    centred on it), so corners that poke out between lines are still covered.
    """
    n_hull = len(hull_m)
    a = hull_m[edge.edge_index]
    e = hull_m[(edge.edge_index + 1) % n_hull] - a
    u = e / np.hypot(e[0], e[1])  # along the lines
    nrm = np.array([-u[1], u[0]])  # inward normal of a counter-clockwise polygon's edge
    n_lines = line_count(edge.width_m, swath_m)
    spacing = edge.width_m / n_lines
    # The area in (s, t) coordinates: s along the lines, t across from the supporting edge.
    rot = np.array([u, nrm])
    coords = np.asarray(shapely.get_coordinates(area_m))
    st_ring = (coords - a) @ rot.T
    st_poly = Polygon(st_ring)
    t_mid: Array = (np.arange(n_lines, dtype=float) + 0.5) * spacing
    s_lo, s_hi = _band_extents(st_poly, t_mid - spacing / 2, t_mid + spacing / 2)
    lines = []
    for t, s0, s1 in zip(t_mid, s_lo, s_hi, strict=True):
        p0 = a + s0 * u + t * nrm
        p1 = a + s1 * u + t * nrm
        lines.append((EastNorth(float(p0[0]), float(p0[1])), EastNorth(float(p1[0]), float(p1[1]))))
    return Sweep(edge.azimuth_deg, edge.width_m, spacing, tuple(lines))


def _band_extents(st_poly: Polygon, t_lo: Array, t_hi: Array) -> tuple[Array, Array]:
    """Along-line extent of the polygon inside each band ``t_lo <= t <= t_hi``."""
    xmin, _, xmax, _ = st_poly.bounds
    pad = 1.0 + (xmax - xmin)
    # Bands are widened by a hair so the first and last (flush with the hull) keep their extent.
    eps = 1e-9 * pad
    boxes = shapely.box(xmin - pad, t_lo - eps, xmax + pad, t_hi + eps)
    parts = shapely.intersection(st_poly, boxes)
    bounds = shapely.bounds(parts)
    if np.isnan(bounds).any():
        raise PlanError("a coverage line found no area inside its strip (degenerate area)")
    return bounds[:, 0], bounds[:, 2]


# --- the path through one area ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AreaRoute:
    """One way to fly an area: main way-points in order (entry first, exit last) and its lines."""

    waypoints: tuple[EastNorth, ...]
    length_m: float
    lines: tuple[tuple[EastNorth, EastNorth], ...]  # the coverage lines, as flown
    azimuth_deg: float  # line direction, clockwise from north, folded to [0, 180)
    spacing_m: float
    cells: int = 1  # sweep cells the area was split into
    turning_rad: float = 0.0  # sum of the heading changes at the inner way-points

    @classmethod
    def of(
        cls,
        waypoints: Sequence[EastNorth],
        lines: Sequence[tuple[EastNorth, EastNorth]],
        azimuth_deg: float,
        spacing_m: float,
        cells: int = 1,
    ) -> AreaRoute:
        """A route with its length and turning measured from its way-points."""
        return cls(
            tuple(waypoints),
            polyline_length_m(waypoints),
            tuple(lines),
            azimuth_deg,
            spacing_m,
            cells,
            turning_rad(waypoints),
        )

    @property
    def entry(self) -> EastNorth:
        """The first main way-point."""
        return self.waypoints[0]

    @property
    def exit(self) -> EastNorth:
        """The last main way-point."""
        return self.waypoints[-1]

    @property
    def legs(self) -> tuple[tuple[EastNorth, EastNorth], ...]:
        """Every straight leg of the route, lines, turns and detours alike."""
        return tuple(itertools.pairwise(self.waypoints))

    def reversed(self) -> AreaRoute:
        """The same route flown backwards."""
        return AreaRoute(
            self.waypoints[::-1],
            self.length_m,
            tuple((b, a) for a, b in self.lines[::-1]),
            self.azimuth_deg,
            self.spacing_m,
            self.cells,
            self.turning_rad,
        )


def polyline_length_m(points: Sequence[tuple[float, float]]) -> float:
    """Length of a polyline, metres (of points in either axis order)."""
    arr = pairs_array(points)
    return float(np.hypot(*np.diff(arr, axis=0).T).sum()) if len(arr) > 1 else 0.0


def turning_rad(points: Sequence[tuple[float, float]]) -> float:
    """Sum of the heading changes along a polyline, radians (a U-turn is pi); of points in either
    axis order (the station measures its (north, east) sorties with it)."""
    arr = pairs_array(points)
    if len(arr) < 3:
        return 0.0
    d = np.diff(arr, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-9]
    if len(d) < 2:
        return 0.0
    a, b = d[:-1], d[1:]
    return float(np.abs(np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(1))).sum())


Connector = Callable[[EastNorth, EastNorth], Sequence[EastNorth]]


def _direct(a: EastNorth, b: EastNorth) -> Sequence[EastNorth]:
    return ()


def boustrophedon(
    rows: Sequence[Sequence[tuple[EastNorth, EastNorth]]],
    flip_first: bool,
    connect: Connector = _direct,
) -> tuple[list[EastNorth], list[tuple[EastNorth, EastNorth]]]:
    """Way-points and flown lines of a back-and-forth pass over ``rows`` in the given order.

    A row is one coverage line: its pieces in order along it, all pointing the same way (a line
    cut by a hole has several). ``connect(a, b)`` gives the via points from one piece's end to
    the next piece's start.
    """
    pts: list[EastNorth] = []
    flown: list[tuple[EastNorth, EastNorth]] = []
    for k, row in enumerate(rows):
        forward = (k % 2 == 0) != flip_first
        for p0, p1 in row if forward else [(q, p) for p, q in reversed(row)]:
            if pts:
                pts.extend(connect(pts[-1], p0))
            pts.extend((p0, p1))
            flown.append((p0, p1))
    return pts, flown


def route_options(sweep: Sweep) -> tuple[AreaRoute, ...]:
    """The four boustrophedon routes: from either end of the first or of the last line."""
    options = []
    for stack in (sweep.lines, sweep.lines[::-1]):
        for flip_first in (False, True):
            pts, flown = boustrophedon([[line] for line in stack], flip_first)
            options.append(AreaRoute.of(pts, flown, sweep.azimuth_deg, sweep.spacing_m))
    return tuple(options)


def distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Straight-line distance between two local points (both in one axis order), metres."""
    return math.hypot(a[0] - b[0], a[1] - b[1])


@dataclass(frozen=True, slots=True)
class AreaCoverage:
    """Everything the planner knows about covering one area."""

    hull_m: Array
    flight_area_m: Polygon  # the area the lines are planned over
    min_width: EdgeWidth  # of the flight area's hull
    pond_min_width_m: float  # of the pond's own hull (before the margin)
    candidates: tuple[tuple[AreaRoute, ...], ...]  # route options per tied direction
    method: str = "convex"  # convex | hull | cells
    reason: str = ""


def plan_area(pond_m: Polygon, swath_m: float, margin_m: float) -> AreaCoverage:
    """Hull, minimum width and the candidate BFP routes of one pond (convex or over its hull)."""
    if not math.isfinite(margin_m) or margin_m < 0:
        raise PlanError(f"margin_m={margin_m} must be >= 0")
    pond_hull = convex_hull(np.asarray(pond_m.exterior.coords))
    pond_width = min_width(pond_hull)
    inset = pond_m if margin_m == 0 else pond_m.buffer(-margin_m, join_style="mitre")
    if inset.is_empty or inset.area <= 0:
        raise ParamError(
            "margin_m",
            margin_m,
            f"leaves nothing to cover (the pond is {pond_width.width_m:.1f} m wide)",
            f"give {{name}} below half the pond's width ({pond_width.width_m / 2:.1f} m)",
        )
    hull = convex_hull(np.asarray(shapely.get_coordinates(inset)))
    flight_area = Polygon(hull)
    _, widths = caliper_widths(hull)
    order = np.argsort(widths)
    narrowest = _edge_width(hull, int(order[0]), float(widths[order[0]]))
    best_count = line_count(narrowest.width_m, swath_m)
    chosen: list[EdgeWidth] = []
    for i in order:  # narrowest first; skip near-parallel repeats of a direction already tried
        w = _edge_width(hull, int(i), float(widths[i]))
        if line_count(w.width_m, swath_m) != best_count or len(chosen) == MAX_DIRECTION_CANDIDATES:
            break
        if all(abs((w.azimuth_deg - c.azimuth_deg + 90.0) % 180.0 - 90.0) > 0.5 for c in chosen):
            chosen.append(w)
    candidates = tuple(route_options(sweep_lines(flight_area, hull, w, swath_m)) for w in chosen)
    return AreaCoverage(hull, flight_area, narrowest, pond_width.width_m, candidates)


def observation_points(
    waypoints: Sequence[EastNorth], per_leg: int
) -> tuple[tuple[EastNorth, str], ...]:
    """Main way-points with ``per_leg`` evenly spaced observation points between each two."""
    if per_leg < 0:
        raise PlanError(f"observation points per leg = {per_leg} must be >= 0")
    out: list[tuple[EastNorth, str]] = []
    for k, p in enumerate(waypoints):
        if k > 0:
            q = waypoints[k - 1]
            for i in range(1, per_leg + 1):
                f = i / (per_leg + 1)
                point = EastNorth(q[0] + f * (p[0] - q[0]), q[1] + f * (p[1] - q[1]))
                out.append((point, "observation"))
        out.append((p, "main"))
    return tuple(out)


def coverage_ratio(
    pond_m: Polygon, lines: Sequence[tuple[EastNorth, EastNorth]], swath_m: float
) -> float:
    """Share of the pond inside the union of the lines' strips (``swath_m`` wide, flat ends)."""
    strips = [LineString(line).buffer(swath_m / 2.0, cap_style="flat") for line in lines]
    # Snap to a micrometre grid: GEOS's union of strips that abut to within rounding can drop
    # whole strips (a 60 x 128 m pond at 1 degree came out 16 % uncovered). Finer for swaths
    # under a millimetre, so the snapping itself stays far below a strip's width.
    grid = min(1e-6, swath_m * 1e-3)
    union = shapely.union_all(strips, grid_size=grid)
    covered = shapely.intersection(union, pond_m, grid_size=grid).area
    return float(covered / pond_m.area)


def allowed_area(pond_m: Polygon, swath_m: float) -> Polygon:
    """Where the path may go: up to half a swath beyond the pond's outer edge (so a strip can
    reach the edge), never over a hole (islands, aerators)."""
    outer = Polygon(pond_m.exterior).buffer(swath_m / 2.0 + 1e-6, join_style="mitre")
    holes = [Polygon(r) for r in pond_m.interiors]
    return outer.difference(shapely.union_all(holes)) if holes else outer


def outside_length_m(pond_m: Polygon, waypoints: Sequence[EastNorth], swath_m: float) -> float:
    """Length of the path outside ``allowed_area``: more than half a swath off the pond, or over
    a hole."""
    if len(waypoints) < 2:
        return 0.0
    # A micrometre of slack: a leg along an island's shore is on the boundary, not over it.
    allowed = allowed_area(pond_m, swath_m).buffer(1e-6)
    return float(LineString(waypoints).difference(allowed).length)
