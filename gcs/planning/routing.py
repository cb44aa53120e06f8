"""Visiting order and entries: a short tour through areas, then the exact best route for it.

Nearest neighbour over the area centres from the start, improved by 2-opt with both ends fixed;
then, for that order, a dynamic programme over every area's route options that minimises the
whole length: from the start, through each area, between areas, and to the end.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from gcs.core.frames import EastNorth, pairs_array
from gcs.planning.coverage import AreaRoute, distance_m

Distance = Callable[[EastNorth, EastNorth], float]


def visit_order(centres: Sequence[EastNorth], start: EastNorth, end: EastNorth) -> list[int]:
    """A short order of visiting points from ``start`` to ``end``: nearest neighbour, then 2-opt."""
    n = len(centres)
    if n <= 1:
        return list(range(n))
    pts = pairs_array([start, *centres, end])
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    tour = [0]
    left = set(range(1, n + 1))
    while left:
        nxt = min(left, key=lambda j: (dist[tour[-1], j], j))
        tour.append(nxt)
        left.remove(nxt)
    tour.append(n + 1)
    improved = True
    while improved:
        improved = False
        for i in range(1, n):
            for j in range(i + 1, n + 1):
                a, b, c, d = tour[i - 1], tour[i], tour[j], tour[j + 1]
                if dist[a, c] + dist[b, d] < dist[a, b] + dist[c, d] - 1e-9:
                    tour[i : j + 1] = tour[i : j + 1][::-1]
                    improved = True
    return [k - 1 for k in tour[1:-1]]


def best_routes(
    options: Sequence[Sequence[AreaRoute]],
    start: EastNorth,
    end: EastNorth,
    dist: Distance = distance_m,
) -> list[AreaRoute]:
    """For areas visited in this order, the option of each that minimises the total length.

    Exact over the options (dynamic programming over areas; each area's state is its route);
    ``dist`` is the transit length between two points.
    """
    cost = [dist(start, r.entry) + r.length_m for r in options[0]]
    back: list[list[int]] = []
    for k in range(1, len(options)):
        prev = options[k - 1]
        new_cost, new_back = [], []
        for r in options[k]:
            arrive = [cost[p] + dist(prev[p].exit, r.entry) for p in range(len(prev))]
            p_best = int(np.argmin(arrive))
            new_cost.append(arrive[p_best] + r.length_m)
            new_back.append(p_best)
        cost, back = new_cost, [*back, new_back]
    total = [cost[i] + dist(options[-1][i].exit, end) for i in range(len(options[-1]))]
    i = int(np.argmin(total))
    chosen = [i]
    for b in reversed(back):
        i = b[i]
        chosen.append(i)
    chosen.reverse()
    return [options[k][chosen[k]] for k in range(len(options))]
