"""Sanity checks of `haucs plan`: inputs a sensor could have, work bounded, missions that fit.

Before planning (`check_inputs`): a swath outside what a downward sensor at the flight altitude
can see is refused, and so is a farm whose estimated line or mission-item count would make
planning slow or its files huge (the estimate is cheap: one oriented rectangle per pond). After
planning (`mission_problems`): each AUP's mission against what its autopilot holds and its
estimated flight against the battery; the command line warns, or with ``--strict`` refuses.

Every limit, with its source:

- swath: at least `MIN_SWATH_M` (0.5 m): lines closer than that are closer than the vehicle
  holds a line (0.3 m RMS cross-track in wind, README), so strips could not be told apart; at
  most `MAX_SWATH_PER_ALT_M` (4) times the altitude: a nadir sensor at height h covers
  2 h tan(FOV / 2), and 4 h needs a field of view of 127 degrees, beyond any mapping lens.
- work: `MAX_LINE_WORK` line-equivalents (a line over a convex pond is 1, one over a non-convex
  pond or one with holes `NONCONVEX_LINE_COST`, as the cell decomposition costs about ten times
  more per line; measured here, 0.7 ms against 4-8 ms), about 10 s of planning on one core;
  `MAX_ITEMS` estimated mission items over the whole plan.
- mission items: `DEFAULT_MAX_ITEMS`: ArduCopter 4.7 SITL accepted at most 650 items, home
  included (measured); PX4 keeps 2,000 (``NUM_MISSIONS_SUPPORTED`` in
  ``src/modules/navigator/navigation.h`` for flight controllers with an SD card; PX4 SITL holds
  65,534).
- battery: the defaults are `gcs.planning.sorties`' (25 min, 25 % reserve, 5 min swaps).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from gcs.core.errors import ParamError

if TYPE_CHECKING:  # the command line imports the limits before it needs the planner
    from gcs.planning.farm import Farm
    from gcs.planning.plan import PlanParams

MIN_SWATH_M = 0.5
MAX_SWATH_PER_ALT_M = 4.0
MAX_LINE_WORK = 10_000
NONCONVEX_LINE_COST = 10
MAX_ITEMS = 100_000
DEFAULT_MAX_ITEMS = {"ardupilot": 650, "px4": 2000}


def check_inputs(farm: Farm, params: PlanParams) -> None:
    """Refuse (`ParamError`) a coverage plan whose swath no sensor at ``params.alt_m`` has, or
    whose estimated work exceeds `MAX_LINE_WORK` line-equivalents or `MAX_ITEMS` items."""
    if params.mode != "coverage":
        return  # sampling flies no lines: the swath only spaces the AUPs' altitude layers
    swath, alt = params.swath_m, params.alt_m
    widest = MAX_SWATH_PER_ALT_M * alt
    if not MIN_SWATH_M <= swath <= widest:
        raise ParamError(
            "swath_m",
            swath,
            f"outside {MIN_SWATH_M:g}..{widest:g} m, what a downward sensor at {alt:g} m can "
            f"cover (under {MIN_SWATH_M:g} m lines are closer than the AUP holds them; over "
            f"{MAX_SWATH_PER_ALT_M:g} x the altitude needs a field of view over 127 degrees)",
            f"give {{name}} within {MIN_SWATH_M:g}..{widest:g}, or raise --alt-m for a wider one",
        )
    lines, work = estimated_lines(farm, swath)
    if work > MAX_LINE_WORK:
        needed = swath * work / MAX_LINE_WORK
        raise ParamError(
            "swath_m",
            swath,
            f"the farm would need about {lines:,} lines ({work:,} line-equivalents, counting a "
            f"line over a non-convex pond as {NONCONVEX_LINE_COST}), more than the "
            f"{MAX_LINE_WORK:,} one planning run is bounded to",
            f"give {{name}} of at least {math.ceil(needed * 100) / 100:g}, or plan the ponds in "
            "several files",
        )
    items = lines * 2 * (params.observation_points + 1)
    if items > MAX_ITEMS:
        most = max(0, MAX_ITEMS // (2 * max(lines, 1)) - 1)
        raise ParamError(
            "observation_points",
            params.observation_points,
            f"the plan would hold about {items:,} mission items ({lines:,} lines), more than "
            f"{MAX_ITEMS:,}",
            f"give {{name}} of at most {most}, or a wider --swath-m",
        )


def estimated_lines(farm: Farm, swath_m: float) -> tuple[int, int]:
    """The farm's coverage lines at ``swath_m`` m, estimated from each pond's oriented bounding
    rectangle (its short side for a convex pond; its long side for a non-convex pond or one with
    holes, whose other sweep directions are tried too), and the planning work in
    line-equivalents. Cheap: no lines are made."""
    lines = work = 0
    for pond in farm.ponds:
        rect = pond.polygon_m.oriented_envelope
        xy = list(rect.exterior.coords) if rect.geom_type == "Polygon" else []
        sides = sorted(math.dist(xy[k], xy[k + 1]) for k in range(2)) if xy else [0.0, 0.0]
        poly = pond.polygon_m
        convex = not pond.has_holes and poly.convex_hull.area - poly.area <= 1e-6 * poly.area
        n = max(1, math.ceil((sides[0] if convex else sides[1]) / swath_m))
        lines += n
        work += n if convex else n * NONCONVEX_LINE_COST
    return lines, work


def mission_problems(
    aups: Sequence[Mapping[str, Any]],
    max_items: int | None,
    endurance_min: float,
    reserve_pct: float,
) -> list[str]:
    """One line per AUP of a plan document (``doc["aups"]``) whose mission has more items than
    ``max_items`` (None: `DEFAULT_MAX_ITEMS` of its flavour) or whose work takes more than one
    battery (``endurance_min`` minutes less the ``reserve_pct`` reserve): more than one sortie."""
    problems = []
    for aup in aups:
        items = len(aup["items"])
        flavour = str(aup.get("flavour") or "px4")
        limit = max_items if max_items is not None else DEFAULT_MAX_ITEMS[flavour]
        source = "given" if max_items is not None else f"the {flavour} default"
        if items > limit:
            problems.append(
                f"{aup['name']}: {items} mission items; more than --max-items {limit} ({source}), "
                "the vehicle would refuse the upload; fix: share the farm among more AUPs "
                "(--aups), widen --swath-m or lower --observation-points"
            )
        sorties = aup["sorties"]
        if len(sorties) > 1:
            problems.append(
                f"{aup['name']}: ~{float(aup['duration_s']) / 60.0:.1f} min estimated flight; "
                f"more than one battery (--endurance-min {endurance_min:g} with a {reserve_pct:g} "
                f"% reserve): {len(sorties)} sorties, ~{float(sorties[-1]['end_s']) / 60:.1f} "
                "min with the ways home and out again and a battery swap between each two (haucs "
                "station flies them; haucs fly or an AUTO mission flies it at once and would run "
                "the battery out); fix: share the farm among more AUPs (--aups), or give "
                "--endurance-min for a bigger battery"
            )
    return problems
