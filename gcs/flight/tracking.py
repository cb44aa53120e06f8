"""The plan's path as the offboard loop tracks it, sans I/O: the controller and its state, the
lean governor's pace cap, a divert to a point, and the way-point record in the plan's indices.

`Tracker.step` is fed one vehicle position (vehicle seconds, local north/east metres) and
returns what to command and what it resolved; the flight (`gcs.flight.fly`) sends the setpoint
and stops for the samples reached. Unit tests: tests/unit/test_tracking.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from gcs.flight.control import (
    ControlState,
    PathController,
    ReferencePath,
    ReferenceSettings,
    SmcGains,
    StepDiagnostics,
    Variant,
    WaypointEvent,
)
from gcs.flight.lean import LeanGovernor
from gcs.planfile.read import FlyPlan

__all__ = ["TrackStep", "Tracker"]

Vec2 = tuple[float, float]  # (north, east)


@dataclass(frozen=True, slots=True)
class TrackStep:
    """One step's outcome: the law's command (m/s), what the controller saw (the reference point
    among it), and the plan's sample way-points resolved at this step, reached or missed, in
    order (plan indices; none once diverted)."""

    command_n_e_m_s: Vec2
    diagnostics: StepDiagnostics
    samples: tuple[WaypointEvent, ...]


class Tracker:
    """The path ``[start] + way-points + [landing point]`` under a `PathController`.

    The start point is put first when the vehicle is farther than the acceptance radius from the
    first way-point, the landing point last when it is that far from the last one; every sample
    way-point is a stop of the reference, like a main one."""

    def __init__(
        self,
        plan: FlyPlan,
        start_n_e_m: Vec2,
        gains: SmcGains,
        reference: ReferenceSettings,
        variant: Variant,
        lean: LeanGovernor | None = None,
    ) -> None:
        acc = reference.acceptance_m
        pts: list[Vec2] = list(plan.waypoints_n_e_m)
        kinds = ["main" if k == "sample" else k for k in plan.kinds]
        self.n_prefix = 0  # 1 when the start point was put before the plan's way-points
        if math.hypot(start_n_e_m[0] - pts[0][0], start_n_e_m[1] - pts[0][1]) > acc:
            pts.insert(0, start_n_e_m)
            kinds.insert(0, "main")
            self.n_prefix = 1
        land = plan.land_n_e_m
        if math.hypot(land[0] - pts[-1][0], land[1] - pts[-1][1]) > acc:
            pts.append(land)
            kinds.append("main")
        self.kinds = plan.kinds
        ref = replace(reference, cruise_m_s=plan.speed_m_s)
        self.controller = PathController(ReferencePath.build(pts, kinds), gains, ref, variant)
        self.state: ControlState = self.controller.initial_state()
        self.lean = lean
        self.diverted = False
        self._plan_events: tuple[WaypointEvent, ...] | None = None  # frozen when diverted

    @property
    def w_hat_n_e_m_s(self) -> Vec2:
        """The adaptive wind estimate (m/s)."""
        return self.state.w_hat_n_e_m_s

    def step(self, t_s: float, pos_n_e_m: Vec2) -> TrackStep:
        """One control step on the position stamped ``t_s`` (vehicle seconds)."""
        c = self.controller
        cap = math.inf
        if self.lean is not None:
            _, leg = c.path.point_at(self.state.ref_arc_m)
            last = self.state.t_s
            dt_s = min(t_s - last if last is not None else 0.0, c.gains.max_dt_s)
            cap = self.lean.step(dt_s, c.path.tangents[leg])
        cmd, self.state, d = c.step(t_s, pos_n_e_m, self.state, pace_cap_m_s=cap)
        samples = () if self.diverted else self._in_plan(d.resolved, "sample")
        return TrackStep(cmd, d, samples)

    def divert(self, pos_n_e_m: Vec2, point_n_e_m: Vec2) -> None:
        """Replace the rest of the path by a leg to ``point_n_e_m``, keeping the wind estimate;
        the plan's way-point record stays as it was at this moment."""
        self._plan_events = self.events()
        self.diverted = True
        far = math.hypot(point_n_e_m[0] - pos_n_e_m[0], point_n_e_m[1] - pos_n_e_m[1]) > 0.5
        end = point_n_e_m if far else (pos_n_e_m[0] + 0.5, pos_n_e_m[1])
        path = ReferencePath.build([pos_n_e_m, end], ["main", "main"])
        self.controller = replace(self.controller, path=path)
        self.state = self.controller.initial_state(w_hat_n_e_m_s=self.state.w_hat_n_e_m_s)

    def events(self) -> tuple[WaypointEvent, ...]:
        """The plan's way-points resolved so far, in plan indices and kinds."""
        if self._plan_events is not None:
            return self._plan_events
        return self._in_plan(self.state.events)

    def _in_plan(
        self, events: tuple[WaypointEvent, ...], kind: str | None = None
    ) -> tuple[WaypointEvent, ...]:
        """The controller's events of the plan's way-points (of `kind`, if given), in plan
        indices and kinds."""
        out = []
        for e in events:
            i = e.index - self.n_prefix
            if 0 <= i < len(self.kinds) and kind in (None, self.kinds[i]):
                out.append(replace(e, index=i, kind=self.kinds[i]))
        return tuple(out)
