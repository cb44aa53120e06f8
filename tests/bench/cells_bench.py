"""Non-convex ponds and holes: flight length against hull sweeping and single directions, and
planning time for the 60-pond farm and for a pond with 20 holes.

Run: ``python tests/bench/cells_bench.py``; prints one JSON object (one process, one machine:
compare figures as ratios).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import Point, Polygon, box

from gcs.planning.coverage import allowed_area, coverage_ratio, outside_length_m, plan_area
from gcs.planning.decompose import _directions, _options, sweep_cells
from gcs.planning.farm import load_farm
from gcs.planning.plan import PlanParams
from gcs.planning.planner import cover_pond, estimated_time_s, plan_farm
from gcs.planning.visibility import SafePaths

ROOT = Path(__file__).resolve().parents[2]
PARAMS = PlanParams()


def pond_with_holes(n_holes: int, seed: int = 20) -> Polygon:
    """A 400 x 250 m pond with ``n_holes`` aerator and island holes, none touching."""
    rng = np.random.default_rng(seed)
    outer = box(0, 0, 400, 250)
    holes: list[Polygon] = []
    while len(holes) < n_holes:
        c = Point(rng.uniform(20, 380), rng.uniform(20, 230))
        r = rng.uniform(3, 12)
        hole = (
            c.buffer(r, quad_segs=2)
            if rng.random() < 0.5
            else box(c.x - r, c.y - r, c.x + r, c.y + r)
        )
        if all(hole.distance(h) > 10 for h in holes):
            holes.append(hole)
    return Polygon(outer.exterior, [h.exterior.coords for h in holes])


def compare(name: str, pond: Polygon) -> dict[str, Any]:
    """Hull sweep, every single direction, and the chosen plan for one pond."""
    swath = PARAMS.swath_m
    hull = plan_area(pond, swath, 0.0)
    hull_route = min((r for g in hull.candidates for r in g), key=lambda r: r.length_m)
    allowed = allowed_area(pond, swath)
    safe = SafePaths(allowed)
    singles = []
    for az in _directions(pond):
        spacing, _, rows = sweep_cells(pond, allowed, az, swath)
        best = min(_options(rows, az, spacing, safe), key=lambda r: estimated_time_s(r, PARAMS))
        singles.append((az, best))
    min_width_az = hull.min_width.azimuth_deg
    at_min_width = min(singles, key=lambda s: abs((s[0] - min_width_az + 90) % 180 - 90))[1]
    best_single = min((s[1] for s in singles), key=lambda r: estimated_time_s(r, PARAMS))
    t0 = time.perf_counter()
    cov = cover_pond(pond, PARAMS)
    plan_s = time.perf_counter() - t0
    chosen = min((r for g in cov.candidates for r in g), key=lambda r: estimated_time_s(r, PARAMS))

    def row(route: Any) -> dict[str, float]:
        return {
            "length_m": round(route.length_m, 1),
            "time_s": round(estimated_time_s(route, PARAMS), 1),
            "coverage_ratio": round(coverage_ratio(pond, route.legs, swath), 4),
            "outside_m": round(outside_length_m(pond, route.waypoints, swath), 1),
        }

    return {
        "pond": name,
        "hull_sweep": row(hull_route),
        "single_direction_at_min_width": row(at_min_width),
        "best_single_direction": row(best_single),
        "chosen": {**row(chosen), "method": cov.method, "cells": chosen.cells},
        "plan_s": round(plan_s, 3),
    }


def main() -> None:
    rows = []
    for name in ("al_auburn_l_shaped_pond", "tx_pond_with_island_and_aerator_holes"):
        pond = load_farm(ROOT / "missions" / f"{name}.geojson").ponds[0].polygon_m
        rows.append(compare(name, pond))
    holed = pond_with_holes(20)
    rows.append(compare("synthetic pond with 20 holes", holed))
    farm_path = ROOT / "missions" / "lh_farm_60_ponds.geojson"
    t0 = time.perf_counter()
    plan_farm(load_farm(farm_path), PARAMS)
    farm_s = time.perf_counter() - t0
    out = {
        "benchmark": "cells",
        "swath_m": PARAMS.swath_m,
        "rows": rows,
        "farm_60_ponds_plan_s": round(farm_s, 3),
        "targets": {
            "farm_60_ponds_under_2_s": farm_s < 2.0,
            "pond_20_holes_under_2_s": rows[-1]["plan_s"] < 2.0,
            "coverage_at_least_0_995_and_nothing_outside": all(
                r["chosen"]["coverage_ratio"] >= 0.995 and r["chosen"]["outside_m"] == 0
                for r in rows
            ),
        },
    }
    print(json.dumps(out, indent=1, allow_nan=False))


if __name__ == "__main__":
    main()
