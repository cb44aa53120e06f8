"""Who took the vehicle out of the commanded mode, sans I/O, on the link's clock.

A vehicle leaves OFFBOARD / GUIDED for one of three reasons, and the flight reacts to each
differently:

- its own failsafe after our setpoints paused longer than ``stall_s`` (the vehicle's
  COM_OF_LOSS_T, 1.0 s), because this process stalled: positions kept arriving but we did not
  answer them (`Cause.FAILSAFE`);
- its own failsafe after a link outage: the heartbeats paused longer than ``outage_s``, the
  link was declared lost, or our setpoints paused because positions stopped arriving
  (`Cause.LINK_LOST`);
- the operator (a pilot's switch, or another ground station), when neither happened in the
  last ``recent_s`` (`Cause.OPERATOR`).

`GapWatch.sent` is told of every setpoint gap as the setpoint that ends it goes out, with the
vehicle-time step of the position it answers. A small step means positions waited for us
(our stall); a step as long as the gap means they did not arrive (the link's).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Cause(str, enum.Enum):
    """Why the vehicle left the commanded mode (the value is the flight's outcome)."""

    OPERATOR = "operator"
    FAILSAFE = "failsafe"
    LINK_LOST = "link-lost"


@dataclass(slots=True)
class GapWatch:
    """The last setpoint gap of each kind, and when (link clock, s) it ended."""

    stall_s: float
    outage_s: float
    recent_s: float = 5.0
    stall_gap_s: float = 0.0
    stall_at_s: float = -math.inf
    outage_gap_s: float = 0.0
    outage_at_s: float = -math.inf

    def sent(self, gap_s: float, now_s: float, position_step_s: float) -> str | None:
        """Record the gap (s) a setpoint sent at `now_s` ends; a note when it was long enough to
        trip the vehicle, else None."""
        if gap_s <= self.stall_s:
            return None
        if position_step_s < self.stall_s:
            self.stall_gap_s, self.stall_at_s = gap_s, now_s
        else:
            self.outage_gap_s, self.outage_at_s = gap_s, now_s
        return f"setpoints paused for {gap_s:.2f} s (vehicle failsafe after {self.stall_s:g} s)"

    def stalled(self, now_s: float) -> bool:
        """Our own setpoint stall ended within the last ``recent_s``."""
        return self.stall_gap_s > self.stall_s and now_s - self.stall_at_s < self.recent_s

    def why_left(
        self, now_s: float, heartbeat_gap_s: float, lost: bool, open_gap_s: float = 0.0
    ) -> tuple[Cause, str]:
        """The cause of a mode change seen at `now_s`, and how it came about (for the note):
        our stall first (it explains a failsafe by itself; ``open_gap_s``: one still going on,
        positions waiting unanswered since our last setpoint that long), then a link outage,
        else the operator."""
        if open_gap_s > self.stall_s:
            return Cause.FAILSAFE, f"a {open_gap_s:.2f} s setpoint gap (> {self.stall_s:g} s)"
        if self.stalled(now_s):
            return Cause.FAILSAFE, f"a {self.stall_gap_s:.2f} s setpoint gap (> {self.stall_s:g} s)"
        recent_outage_s = self.outage_gap_s if now_s - self.outage_at_s < self.recent_s else 0.0
        if lost or heartbeat_gap_s > self.outage_s or recent_outage_s > self.stall_s:
            if lost:
                return Cause.LINK_LOST, "link loss"
            return Cause.LINK_LOST, f"a {max(heartbeat_gap_s, recent_outage_s):.1f} s link outage"
        return Cause.OPERATOR, ""
