"""Shortest paths that stay inside an allowed area (around holes, inside concave ponds).

The standard visibility graph: the shortest path between two points inside a polygon with holes
is a polyline whose inner vertices are vertices of the polygon, so Dijkstra over the vertices
that see each other (the segment between them lies in the area) gives it exactly. Straight
segments that already lie inside are answered without building the graph.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

from gcs.core.errors import PlanError
from gcs.core.frames import EastNorth


class SafePaths:
    """Shortest paths inside ``area_m`` (a Polygon with holes), in the farm's local plane."""

    def __init__(self, area_m: Polygon, tolerance_m: float = 1e-6) -> None:
        self._area = area_m
        # A hair of slack so a path along the boundary counts as inside.
        self._check = area_m.buffer(tolerance_m)
        shapely.prepare(self._check)
        self._nodes: np.ndarray | None = None
        self._node_xy: list[EastNorth] = []
        self._adj: list[list[tuple[int, float]]] = []
        self._via: dict[tuple[EastNorth, EastNorth], tuple[EastNorth, ...]] = {}

    def inside(self, a: EastNorth, b: EastNorth) -> bool:
        """True when the straight segment a-b stays in the area."""
        return bool(self._seen(np.asarray([a], dtype=float), np.asarray([b], dtype=float))[0])

    def _seen(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """For arrays of points, whether each segment a[i]-b[i] stays in the area (vectorised)."""
        segs = shapely.linestrings(np.stack([a, b], axis=1))
        return np.asarray(shapely.covers(self._check, segs), dtype=bool)

    def via(self, a: EastNorth, b: EastNorth) -> tuple[EastNorth, ...]:
        """The inner vertices of the shortest path from a to b (empty when a-b is straight)."""
        if (a, b) not in self._via:
            path = () if self.inside(a, b) else tuple(self._dijkstra(a, b)[1:-1])
            self._via[(a, b)], self._via[(b, a)] = path, path[::-1]
        return self._via[(a, b)]

    def length_m(self, a: EastNorth, b: EastNorth) -> float:
        """Length of the shortest path from a to b inside the area, metres."""
        pts = [a, *self.via(a, b), b]
        return float(sum(math.dist(p, q) for p, q in itertools.pairwise(pts)))

    def _graph(self) -> np.ndarray:
        if self._nodes is None:
            rings = [self._area.exterior, *self._area.interiors]
            nodes = np.vstack([np.asarray(r.coords)[:-1] for r in rings])
            n = len(nodes)
            i, j = np.triu_indices(n, 1)
            ok = self._seen(nodes[i], nodes[j])
            self._adj = [[] for _ in range(n)]
            for u, v in zip(i[ok].tolist(), j[ok].tolist(), strict=True):
                d = math.dist(nodes[u], nodes[v])
                self._adj[u].append((v, d))
                self._adj[v].append((u, d))
            self._nodes = nodes
            self._node_xy = [EastNorth(float(x), float(y)) for x, y in nodes]
        return self._nodes

    def _dijkstra(self, a: EastNorth, b: EastNorth) -> Sequence[EastNorth]:
        nodes = self._graph()
        n = len(nodes)
        src, dst = n, n + 1
        pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        from_a = np.flatnonzero(self._seen(np.broadcast_to(pa, nodes.shape), nodes))
        to_b = np.flatnonzero(self._seen(nodes, np.broadcast_to(pb, nodes.shape)))
        seen_a = [(int(i), math.dist(a, nodes[i])) for i in from_a]
        seen_b = {int(i): math.dist(nodes[i], b) for i in to_b}
        dist = {src: 0.0}
        prev: dict[int, int] = {}
        heap = [(0.0, src)]
        while heap:
            d, u = heapq.heappop(heap)
            if u == dst:
                break
            if d > dist.get(u, math.inf):
                continue
            edges = seen_a if u == src else self._adj[u]
            steps = [*edges, (dst, seen_b[u])] if u in seen_b else edges
            for v, w in steps:
                nd = d + w
                if nd < dist.get(v, math.inf):
                    dist[v] = nd
                    prev[v] = u
                    heapq.heappush(heap, (nd, v))
        if dst not in dist:
            raise PlanError(
                f"no path inside the pond from ({a[0]:.1f}, {a[1]:.1f}) m to ({b[0]:.1f}, "
                f"{b[1]:.1f}) m: the area is split; fix: give the parts as separate ponds"
            )
        path = [dst]
        while path[-1] != src:
            path.append(prev[path[-1]])
        pts = [*self._node_xy, a, b]
        return [pts[i] for i in reversed(path)]
