"""Splitting a farm among several AUPs with balanced flight time.

Many ponds: one short tour through all areas (``gcs.planning.routing``) is cut into K contiguous
runs by an exact dynamic programme that minimises the longest run's estimated time (transit from the
AUP's own take-off point, the areas, transit to its own landing point). The AUPs are put in an
order in which neighbouring ones have neighbouring bases, and the tour runs from the first one's
take-off to the last one's landing, so each run lies next to the base of the AUP that flies it.
Contiguous runs of a short tour are compact groups of neighbouring ponds, so the AUPs' areas stay
apart. Fewer areas than AUPs: the largest areas are cut into equal-area strips by parallel cuts
(across or along their minimum-width direction, whichever plans quicker), each strip then planned
at its own minimum-width direction (the paper's Fig. 6, done automatically). Different AUPs fly
at different altitudes (layers ``layer_m`` apart), so transits that cross another AUP's path are
separated vertically.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from gcs.core.frames import EastNorth
from gcs.planning.coverage import convex_hull, distance_m, min_width
from gcs.planning.routing import visit_order
from gcs.planning.sorties import Battery

Base = tuple[EastNorth, EastNorth]  # an AUP's take-off and landing points


def split_polygon(
    poly: Polygon, parts: int, azimuth_deg: float, shares: Sequence[float] | None = None
) -> list[Polygon]:
    """``parts`` pieces cut by lines along ``azimuth_deg``, of equal area or of the given area
    ``shares``; together exactly the polygon, without overlap. A cut through a notch can leave a
    piece in several polygons: they are returned separately (each part's polygons in turn)."""
    if parts < 1:
        raise ValueError(f"parts={parts} must be >= 1")
    weights = [1.0] * parts if shares is None else [float(w) for w in shares]
    if len(weights) != parts or min(weights) <= 0:
        raise ValueError(f"shares={shares} must be {parts} positive numbers")
    if parts == 1:
        return [poly]
    a = math.radians(azimuth_deg)
    nrm = (-math.cos(a), math.sin(a))  # across the cut lines
    coords = shapely.get_coordinates(poly)
    t = coords @ nrm
    lo, hi = float(t.min()), float(t.max())
    along = (math.sin(a), math.cos(a))
    reach = 2.0 * (float(abs(coords).max()) + 1.0)

    def slab(t0: float, t1: float) -> BaseGeometry:
        # The polygon between the cut lines t = t0 and t = t1, as one intersection (differences
        # of half-planes leave zero-width spikes along shared edges).
        pts = [
            (nrm[0] * t + along[0] * r, nrm[1] * t + along[1] * r)
            for t, r in ((t0, reach), (t0, -reach), (t1, -reach), (t1, reach))
        ]
        return poly.intersection(Polygon(pts))

    total = poly.area
    levels = [lo - 1.0]
    bounds = list(itertools.accumulate(weights))
    for i in range(1, parts):
        target = total * bounds[i - 1] / bounds[-1]
        a_lo, a_hi = max(levels[-1], lo), hi
        for _ in range(60):  # bisection to far below a millimetre
            mid = (a_lo + a_hi) / 2
            if slab(lo - 1.0, mid).area < target:
                a_lo = mid
            else:
                a_hi = mid
        levels.append((a_lo + a_hi) / 2)
    levels.append(hi + 1.0)
    pieces: list[Polygon] = []
    for k in range(parts):
        pieces.extend(_polygons(slab(levels[k], levels[k + 1])))
    return pieces


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [geom] if geom.area > 1e-6 else []
    if isinstance(geom, MultiPolygon):
        return [g for g in geom.geoms if g.area > 1e-6]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and g.area > 1e-6]


def split_directions(poly: Polygon) -> tuple[float, float]:
    """The two cut directions worth trying: along and across the minimum-width direction."""
    az = min_width(convex_hull(shapely.get_coordinates(poly))).azimuth_deg
    return az, (az + 90.0) % 180.0


def partition_run(cost: Callable[[int, int, int], float], n: int, k: int) -> list[tuple[int, int]]:
    """Cut items 0..n-1 (in tour order) into ``k`` contiguous runs minimising the largest
    ``cost(r, i, j)``: the estimated time of run ``r`` (0..k-1, in order) flying items i..j-1.
    Exact DP, O(k n^2)."""
    if not 1 <= k <= n:
        raise ValueError(f"cannot cut {n} areas into {k} runs")
    inf = math.inf
    best = [[inf] * (n + 1) for _ in range(k + 1)]
    cut = [[0] * (n + 1) for _ in range(k + 1)]
    best[0][0] = 0.0
    for r in range(1, k + 1):
        for j in range(r, n - (k - r) + 1):
            for i in range(r - 1, j):
                if best[r - 1][i] == inf:
                    continue
                v = max(best[r - 1][i], cost(r - 1, i, j))
                if v < best[r][j]:
                    best[r][j], cut[r][j] = v, i
    runs = []
    j = n
    for r in range(k, 0, -1):
        i = cut[r][j]
        runs.append((i, j))
        j = i
    return runs[::-1]


def base_order(bases: Sequence[Base]) -> list[int]:
    """The AUPs in an order in which neighbours have neighbouring bases: a short closed tour
    through the bases (each the midpoint of take-off and landing), opened at its longest gap.
    AUPs that share one base keep their numbering."""
    k = len(bases)
    mids = [EastNorth((h[0] + d[0]) / 2, (h[1] + d[1]) / 2) for h, d in bases]
    cycle = [0] + [m + 1 for m in visit_order(mids[1:], mids[0], mids[0])]
    gaps = [distance_m(mids[cycle[i]], mids[cycle[(i + 1) % k]]) for i in range(k)]
    # On a tie (e.g. one shared base) the closing gap wins, which keeps the order as it is.
    cut = max(range(k), key=lambda i: (gaps[i], i == k - 1))
    return cycle[cut + 1 :] + cycle[: cut + 1]


def split_tour(
    points: Sequence[EastNorth],
    work_s: Sequence[Sequence[float]],
    bases: Sequence[Base],
    speed_m_s: float,
    fixed_s: Sequence[float] | None = None,
    battery: Battery | None = None,
) -> list[list[int]]:
    """The points each AUP visits (list ``a`` for the AUP with base ``bases[a]``, in tour order),
    balancing estimated time: transit at ``speed_m_s`` from the AUP's own take-off point, between
    its points and to its own landing point, the time ``work_s[a][p]`` AUP ``a`` spends at each of
    its points ``p``, and its ``fixed_s[a]`` (e.g. take-off and landing; default 0). One short
    tour from the first AUP's take-off to the last one's landing (AUPs in `base_order`) is cut
    into one contiguous run per AUP by `partition_run`, so the longest AUP's time is smallest.
    With a ``battery``, each run is counted as flown in sorties of at most its ``budget_s``
    (cut greedily in tour order, each from the landing point after the first, with its own
    ``fixed_s``), its swaps included."""
    order = base_order(bases)
    tour = visit_order(points, bases[order[0]][0], bases[order[-1]][1])
    pts = [points[t] for t in tour]
    prefix_w = [list(itertools.accumulate((w[t] for t in tour), initial=0.0)) for w in work_s]
    hop = [0.0] + [distance_m(a, b) for a, b in itertools.pairwise(pts)]
    prefix_h = list(itertools.accumulate(hop))
    fixed = [0.0] * len(bases) if fixed_s is None else fixed_s

    def flight_s(a: int, launch: EastNorth, i: int, j: int) -> float:
        """AUP ``a`` from ``launch`` over tour points i..j-1 to its landing point."""
        transit = distance_m(launch, pts[i]) + prefix_h[j - 1] - prefix_h[i]
        transit += distance_m(pts[j - 1], bases[a][1])
        return fixed[a] + prefix_w[a][j] - prefix_w[a][i] + transit / speed_m_s

    rows: dict[tuple[int, int], list[float]] = {}
    from_land: dict[int, list[float]] = {}  # by AUP: time from its landing point to each point

    def in_sorties_s(a: int, i: int, j: int) -> float:
        """Tour points i..j-1 flown by AUP ``a`` in greedy sorties, swaps included. Every run
        from one start at once: whether a sortie closes before a point does not depend on
        where the run ends."""
        assert battery is not None
        if (a, i) not in rows:
            longest_s, swap_s = battery.budget_s, battery.swap_s
            home, land = bases[a]
            w, f = prefix_w[a], fixed[a]
            if a not in from_land:
                from_land[a] = [distance_m(land, p) / speed_m_s for p in pts]
            back = from_land[a]
            row = [0.0] * (len(pts) + 1)
            first, closed, out_s = i, 0.0, distance_m(home, pts[i]) / speed_m_s
            for end in range(i + 1, len(pts) + 1):
                # the sortie first..end-1: out, along, back, its work and fixed time
                t = f + out_s + (prefix_h[end - 1] - prefix_h[first]) / speed_m_s
                t += back[end - 1] + w[end] - w[first]
                if t > longest_s and end - 1 > first:
                    closed = row[end - 1] + swap_s
                    first, out_s = end - 1, back[end - 1]
                    t = f + 2.0 * out_s + w[end] - w[first]
                row[end] = closed + t
            rows[a, i] = row
        return rows[a, i][j]

    def cost(r: int, i: int, j: int) -> float:
        a = order[r]
        if battery is not None:
            return in_sorties_s(a, i, j)
        return flight_s(a, bases[a][0], i, j)

    runs = partition_run(cost, len(points), len(bases))
    members: list[list[int]] = [[] for _ in bases]
    for r, (i, j) in enumerate(runs):
        members[order[r]] = tour[i:j]
    return members


def imbalance(durations_s: Sequence[float]) -> float:
    """(longest - shortest) / longest of the AUPs' flight times."""
    longest = max(durations_s)
    return (longest - min(durations_s)) / longest if longest > 0 else 0.0


def min_separation_m(paths: Sequence[Sequence[EastNorth]]) -> float:
    """The smallest horizontal distance between any two AUPs' paths (0 where they cross)."""
    lines = [shapely.linestrings(list(p)) for p in paths if len(p) > 1]
    best = math.inf
    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            best = min(best, float(shapely.distance(lines[i], lines[j])))
    return best
