"""Battery-sized sorties (`gcs.planning.sorties`): sampling rounds and coverage cut so every landing
keeps the reserve, checked against the time model recomputed here from the way-points."""

from __future__ import annotations

import itertools
import math

import pytest

from gcs.planning.coverage import turning_rad
from gcs.planning.farm import load_farm
from gcs.planning.plan import AupPlan, PlanParams
from gcs.planning.planner import coverage_flight_s, plan_farm
from gcs.planning.sampling import sortie_s
from gcs.station.work import Segment, cut_at
from tests.conftest import MISSIONS


def _path_m(aup: AupPlan, first: int, last: int) -> list[tuple[float, float]]:
    """A sortie's horizontal path: from home (the first sortie) or the landing point (where
    the battery was swapped), over way-points first..last, to the landing point."""
    launch = aup.home_m if first == 0 else aup.land_m
    return [launch, *(p for p, _ in aup.waypoints[first : last + 1]), aup.land_m]


def _length_m(path: list[tuple[float, float]]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(path))


def test_every_sampling_sortie_lands_with_the_reserve_and_the_round_counts_the_swaps() -> None:
    farm = load_farm(MISSIONS / "lh_farm_60_ponds.geojson")
    params = PlanParams(mode="sampling", aups=3, endurance_s=1500.0, reserve_pct=25.0,
                        swap_s=300.0)  # fmt: skip
    plan = plan_farm(farm, params)
    limit_s = params.battery.budget_s
    assert limit_s == 1125.0
    for aup in plan.aups:
        sorties = aup.sorties
        assert len(sorties) > 1  # 25 min batteries: no AUP samples its third of the farm at once
        # Contiguous over its ponds in visiting order, the first from the start, the last to
        # the end; a 5 min swap between two; the round ends at the last landing.
        assert sorties[0].first == 0 and sorties[-1].last == len(aup.visits) - 1
        assert all(b.first == a.last + 1 for a, b in itertools.pairwise(sorties))
        assert all(b.start_s - a.end_s == pytest.approx(300.0) for a, b in
                   itertools.pairwise(sorties))  # fmt: skip
        assert sorties[0].start_s == 0.0 and aup.duration_s == sorties[-1].end_s
        for n, so in enumerate(sorties):
            path = _path_m(aup, so.first, so.last)
            flight_s = sortie_s(_length_m(path), so.last - so.first + 1, params, aup.alt_m)
            assert so.flight_s == pytest.approx(flight_s)
            assert so.flight_s <= limit_s and so.energy_pct <= 75.0 + 1e-9
            assert so.energy_pct == pytest.approx(100.0 * flight_s / params.endurance_s)
            if n + 1 < len(sorties):  # greedy: one pond more would have cut into the reserve
                more = _path_m(aup, so.first, so.last + 1)
                assert sortie_s(_length_m(more), so.last - so.first + 2, params, aup.alt_m) > (
                    limit_s
                )
    s = plan.sampling
    assert s is not None and s.round_s == max(a.duration_s for a in plan.aups)
    assert s.sorties == sum(len(a.sorties) for a in plan.aups) and s.swaps == s.sorties - 3


def test_a_pond_too_big_for_one_battery_is_covered_in_sorties_resuming_where_one_stopped() -> None:
    farm = load_farm(MISSIONS / "fl_fort_pierce_single_pond.geojson")
    params = PlanParams(swath_m=2.0)  # ~92 min of lines for a 25 min battery
    (aup,) = plan_farm(farm, params).aups
    sorties = aup.sorties
    assert len(sorties) >= 5
    assert sorties[0].first == 0 and sorties[-1].last == len(aup.waypoints) - 1
    # The next sortie takes off again and flies on from the way-point where the last stopped.
    assert all(b.first == a.last for a, b in itertools.pairwise(sorties))
    for so in sorties:
        path = _path_m(aup, so.first, so.last)
        expected_s = coverage_flight_s(_length_m(path), turning_rad(path), params, aup.alt_m)
        assert so.flight_s == pytest.approx(expected_s)
        assert so.flight_s <= params.battery.budget_s
    # One battery for it all: one sortie, as long as the AUP's estimated flight.
    (whole,) = plan_farm(farm, PlanParams(swath_m=2.0, endurance_s=1e5)).aups
    assert len(whole.sorties) == 1
    assert whole.sorties[0].flight_s == pytest.approx(whole.duration_s)


def test_what_is_left_is_cut_where_the_plans_sorties_begin_and_end() -> None:
    left = [Segment("a", 0, 9), Segment("a", 12, 15)]
    # Sampling: places, a sortie of one pond is a piece.
    assert cut_at(left, [(0, 4), (5, 12), (13, 15)], places=True) == [
        Segment("a", 0, 4), Segment("a", 5, 9), Segment("a", 12, 12), Segment("a", 13, 15)
    ]  # fmt: skip
    # Coverage: sorties share their end way-point; a piece needs a leg.
    assert cut_at(left, [(0, 4), (4, 12), (12, 15)], places=False) == [
        Segment("a", 0, 4), Segment("a", 4, 9), Segment("a", 12, 15)
    ]  # fmt: skip
    assert cut_at(left, [], places=False) == left
