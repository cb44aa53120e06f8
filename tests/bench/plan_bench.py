"""Planning time against hull size, beside a brute-force O(n^2) width and a 1-degree angle search.

Run: ``python tests/bench/plan_bench.py [--quick]``; prints one JSON object. Every figure of one
run comes from the same process on the same machine, so compare them as ratios.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.affinity
from shapely.geometry import Polygon

from gcs.planning.coverage import convex_hull, min_width, plan_area
from gcs.planning.farm import load_farm
from gcs.planning.plan import PlanParams
from gcs.planning.planner import plan_farm

ROOT = Path(__file__).resolve().parents[2]
BRUTE_MAX_N = 10_000  # beyond this the O(n^2) brute force takes minutes


def best_time_s(fn: Callable[[], object], repeats: int) -> float:
    """Fastest of ``repeats`` runs, seconds."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def noisy_ellipse(n: int, rng: np.random.Generator) -> np.ndarray:
    """n points on a 260 x 200 m ellipse at random angles: a convex hull of exactly n vertices."""
    t = np.sort(rng.uniform(0, 2 * math.pi, n))
    pts = np.column_stack([130.0 * np.cos(t), 100.0 * np.sin(t)])
    a = rng.uniform(0, math.pi)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return pts @ rot.T + rng.uniform(-1000, 1000, 2)


def brute_width(hull: np.ndarray) -> float:
    """Minimum over edges of the farthest vertex from the edge's line: O(n^2)."""
    n = len(hull)
    best = math.inf
    for i in range(n):
        a, e = hull[i], hull[(i + 1) % n] - hull[i]
        v = hull - a
        best = min(best, float(np.max(np.abs(e[0] * v[:, 1] - e[1] * v[:, 0]))) / math.hypot(*e))
    return best


def sampled_width(hull: np.ndarray, step_deg: float = 1.0) -> float:
    """What common planners do: try directions every ``step_deg`` and keep the narrowest."""
    ang = np.radians(np.arange(0.0, 180.0, step_deg))
    normals = np.column_stack([np.cos(ang), np.sin(ang)])
    proj = hull @ normals.T
    return float(np.min(proj.max(axis=0) - proj.min(axis=0)))


def rotated_bbox_width(points: np.ndarray, step_deg: float = 1.0) -> float:
    """The same search as planners usually write it: rotate the polygon, take its bounding box."""
    poly = Polygon(points).convex_hull if len(points) > 2 else Polygon(points)
    best = math.inf
    for deg in np.arange(0.0, 180.0, step_deg):
        _, y0, _, y1 = shapely.affinity.rotate(poly, -deg, origin=(0, 0)).bounds
        best = min(best, y1 - y0)
    return best


def run(sizes: list[int], repeats: int) -> dict[str, Any]:
    rng = np.random.default_rng(7946)
    rows = []
    for n in sizes:
        pts = noisy_ellipse(n, rng)
        hull = convex_hull(pts)
        exact = min_width(hull).width_m
        row: dict[str, Any] = {"n": n, "hull_vertices": len(hull)}
        row["exact_direction_s"] = best_time_s(lambda pts=pts: min_width(convex_hull(pts)), repeats)
        pond = Polygon(hull)
        row["plan_area_s"] = best_time_s(lambda pond=pond: plan_area(pond, 10.0, 0.0), repeats)
        # The sampled search needs no hull: the polygon's vertices give the same widths.
        row["sampled_1deg_s"] = best_time_s(lambda pts=pts: sampled_width(pts), repeats)
        row["sampled_1deg_width_excess_m"] = sampled_width(pts) - exact
        row["rotate_bbox_1deg_s"] = best_time_s(lambda pts=pts: rotated_bbox_width(pts), 1)
        if n <= BRUTE_MAX_N:
            row["brute_force_s"] = best_time_s(lambda hull=hull: brute_width(hull), 1)
            row["brute_force_minus_exact_m"] = brute_width(hull) - exact
        else:
            row["brute_force_s"] = None
        row["speedup_vs_sampled"] = row["sampled_1deg_s"] / row["exact_direction_s"]
        row["speedup_vs_rotate_bbox"] = row["rotate_bbox_1deg_s"] / row["exact_direction_s"]
        rows.append(row)
    big = [r for r in rows if r["n"] >= 1000]
    slope = None
    if len(big) >= 2:
        slope = float(
            np.polyfit(
                np.log([r["n"] for r in big]), np.log([r["exact_direction_s"] for r in big]), 1
            )[0]
        )
    farm_path = ROOT / "missions" / "lh_farm_60_ponds.geojson"
    farm_s = best_time_s(lambda: plan_farm(load_farm(farm_path), PlanParams()), repeats)
    return {
        "benchmark": "plan",
        "python": sys.version.split()[0],
        "rows": rows,
        "exact_time_growth_exponent_n_ge_1000": slope,
        "farm_60_ponds_load_and_plan_s": farm_s,
        "targets": {
            "exact_direction_n_100000_under_0_2_s": next(
                (r["exact_direction_s"] < 0.2 for r in rows if r["n"] == 100_000), None
            ),
            "faster_than_vectorised_sampled_for_n_ge_100": all(
                r["speedup_vs_sampled"] > 1 for r in rows if r["n"] >= 100
            ),
            "faster_than_rotate_bbox_sampled_for_n_ge_100": all(
                r["speedup_vs_rotate_bbox"] > 1 for r in rows if r["n"] >= 100
            ),
            "growth_no_worse_than_n_log_n": None if slope is None else slope < 1.2,
            "farm_60_ponds_under_1_s": farm_s < 1.0,
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="sizes up to 10,000, one repeat")
    args = parser.parse_args()
    sizes = [10, 100, 1_000, 10_000] if args.quick else [10, 100, 1_000, 10_000, 100_000]
    print(json.dumps(run(sizes, 1 if args.quick else 5), indent=1))


if __name__ == "__main__":
    main()
