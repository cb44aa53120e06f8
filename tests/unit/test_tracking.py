"""gcs.flight.tracking: the plan's path under the controller, on virtual time.

A kinematic vehicle (position += command x dt) at 10 Hz of virtual time; plans in local metres.
"""

from __future__ import annotations

import math

from gcs.core.geo import GeoReference
from gcs.flight.control import ReferenceSettings, SmcGains, WaypointEvent
from gcs.flight.tracking import Tracker, TrackStep
from gcs.planfile.read import FlyPlan

Vec2 = tuple[float, float]
DT_S = 0.1


def _plan(pts: list[Vec2], kinds: list[str], land: Vec2 = (0.0, 0.0)) -> FlyPlan:
    return FlyPlan(
        1,
        "aup-1",
        "px4",
        GeoReference(27.53, -80.35),
        (),
        tuple(pts),
        tuple(kinds),
        tuple(range(1, len(kinds) + 1)),
        7.0,
        5.0,
        land,
    )


def _tracker(plan: FlyPlan, start: Vec2) -> Tracker:
    return Tracker(plan, start, SmcGains(), ReferenceSettings(), "smc")


def _fly(
    tr: Tracker, pos: Vec2, t0_s: float = 0.0, until_s: float = 300.0, wind: Vec2 = (0.0, 0.0)
) -> tuple[Vec2, float, list[TrackStep]]:
    """Step a kinematic vehicle (drifting with `wind`) until the path is done or `until_s`."""
    steps: list[TrackStep] = []
    t = t0_s
    while t < until_s:
        st = tr.step(t, pos)
        steps.append(st)
        if st.diagnostics.done:
            break
        cmd = st.command_n_e_m_s
        pos = (pos[0] + (cmd[0] + wind[0]) * DT_S, pos[1] + (cmd[1] + wind[1]) * DT_S)
        t = round(t + DT_S, 6)
    return pos, t, steps


def _samples(steps: list[TrackStep]) -> list[WaypointEvent]:
    return [e for st in steps for e in st.samples]


def test_a_start_away_from_the_path_is_put_first_and_the_record_is_in_plan_indices() -> None:
    plan = _plan([(0.0, 40.0), (30.0, 40.0), (30.0, 0.0)], ["main", "sample", "observation"])
    tr = _tracker(plan, (-20.0, 0.0))
    assert tr.n_prefix == 1
    assert tr.controller.path.points_n_e_m[0] == (-20.0, 0.0)
    assert tr.controller.path.points_n_e_m[-1] == (0.0, 0.0)  # the landing point, appended
    pos, _, steps = _fly(tr, (-20.0, 0.0))
    assert steps[-1].diagnostics.done
    assert math.hypot(*pos) < ReferenceSettings().acceptance_m
    ev = tr.events()
    assert [(e.index, e.kind, e.reached) for e in ev] == [
        (0, "main", True),
        (1, "sample", True),
        (2, "observation", True),
    ]
    assert [(e.index, e.kind) for e in _samples(steps)] == [(1, "sample")]
    # Reported at the step it was reached, once.
    (at,) = [i for i, st in enumerate(steps) if st.samples]
    assert steps[at].samples[0].t_s == ev[1].t_s


def test_a_start_on_the_first_way_point_and_a_landing_on_the_last_add_nothing() -> None:
    plan = _plan([(0.0, 0.0), (0.0, 30.0)], ["main", "main"], land=(0.5, 30.0))
    tr = _tracker(plan, (0.5, 0.5))
    assert tr.n_prefix == 0
    assert tr.controller.path.points_n_e_m == ((0.0, 0.0), (0.0, 30.0))
    assert tr.controller.reference.cruise_m_s == plan.speed_m_s


def test_a_sample_the_vehicle_never_reaches_is_reported_missed() -> None:
    plan = _plan([(0.0, 0.0), (0.0, 30.0)], ["main", "sample"])
    tr = _tracker(plan, (0.0, 0.0))
    off_m = ReferenceSettings().acceptance_m + 1.0
    steps, pos = [], (0.0, 0.0)
    for i in range(int((ReferenceSettings().hold_timeout_s + 60) / DT_S)):
        steps.append(tr.step(round(i * DT_S, 6), pos))
        ref = steps[-1].diagnostics.ref_n_e_m
        pos = (ref[0] + off_m, ref[1])  # always beside the reference, never within acceptance
    (missed,) = _samples(steps)
    assert (missed.index, missed.kind, missed.reached) == (1, "sample", False)


def test_a_divert_flies_to_its_point_keeps_the_wind_estimate_and_freezes_the_record() -> None:
    plan = _plan([(0.0, 0.0), (0.0, 60.0), (40.0, 60.0)], ["main", "sample", "main"])
    tr = _tracker(plan, (0.0, 0.0))
    pos, t, _ = _fly(tr, (0.0, 0.0), until_s=6.0, wind=(0.0, 2.0))
    before = tr.events()
    w = tr.w_hat_n_e_m_s
    assert [e.index for e in before] == [0] and math.hypot(*w) > 0.3
    tr.divert(pos, (-25.0, 10.0))
    assert tr.diverted and tr.w_hat_n_e_m_s == w
    end, _, steps = _fly(tr, pos, t0_s=t, until_s=t + 120.0, wind=(0.0, 2.0))
    assert steps[-1].diagnostics.done
    assert math.hypot(end[0] + 25.0, end[1] - 10.0) < ReferenceSettings().acceptance_m
    assert tr.events() == before  # the plan's record as it stood; no sample from the new leg
    assert _samples(steps) == []


def test_a_divert_onto_the_vehicle_itself_is_a_short_leg_not_a_degenerate_path() -> None:
    plan = _plan([(0.0, 0.0), (0.0, 60.0)], ["main", "main"])
    tr = _tracker(plan, (0.0, 0.0))
    tr.divert((5.0, 5.0), (5.1, 5.0))
    pts = tr.controller.path.points_n_e_m
    assert pts[0] == (5.0, 5.0) and math.hypot(pts[1][0] - 5.0, pts[1][1] - 5.0) == 0.5
    _, _, steps = _fly(tr, (5.0, 5.0), until_s=60.0)
    assert steps[-1].diagnostics.done
