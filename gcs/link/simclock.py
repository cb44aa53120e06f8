"""The link's clock against a simulator: its own time, as its messages stamp it.

Against a simulator run at K times real time (``--speedup K``, the link's ``time_scale``) every
timer of ours (command and transfer timeouts, the heartbeat deadman, a vehicle declared lost)
must run on the simulator's time. Wall seconds times K is that time only while the simulator
keeps up: on a busy machine it falls behind (it slows down rather than skip physics), or this
process is starved and reads its messages late, and 3 s of K-times wall time is 0.1 s at K = 30.
Every such timer then fired although the vehicle had not had its time: an AUP declared lost
before take-off, a command refused for want of an answer it had not had the time to send.

`FollowClock` runs at K times wall time from the newest vehicle time it has been shown, but
never more than ``lead_s`` past it (`observe`, each message's ``time_boot_ms``, per vehicle and
component; a TIMESYNC request's ts1 too, which a simulator in lock-step sends from the start,
before any stream is asked for; each vehicle's time is anchored where it was first seen, and
again after a reboot sets it back). When no vehicle time comes for ``silent_wall_s`` of wall
time (every vehicle gone quiet, or sending nothing stamped), it runs free at K times wall time,
so a dead simulator is still found dead. That is as long as a simulator in lock-step waits for
a silent ground station (`sitl_harness.sim`, 0.5 s in our tests): in a radio outage both
clocks stop as long, then both run on at K. It never goes backwards. At K = 1 (real vehicles) the
link uses plain monotonic time. Unit tests on virtual time: tests/unit/test_simclock.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

__all__ = ["FollowClock"]

#: A vehicle time this far below the last one from the same source was a reboot, seconds.
_REBOOT_S = 1.0


class FollowClock:
    """Seconds of the simulator's time (module doc); call it for the time now."""

    def __init__(
        self,
        time_scale: float,
        *,
        wall: Callable[[], float] = time.monotonic,
        lead_s: float = 0.5,
        silent_wall_s: float = 0.5,
    ) -> None:
        self.time_scale = time_scale
        self.lead_s = lead_s
        self.silent_wall_s = silent_wall_s
        self._wall = wall
        w = wall()
        self._value = w * time_scale  # the clock's last reading, and its wall time
        self._value_wall = w
        # The newest vehicle time seen (in this clock's seconds), and when it came.
        self._base = -math.inf
        self._base_wall = -math.inf
        self._stamps: dict[tuple[int, int], tuple[float, float]] = {}  # -> (stamp, offset)

    def __call__(self) -> float:
        w = self._wall()
        if w - self._base_wall <= self.silent_wall_s:  # from the newest vehicle time
            value = self._base + min((w - self._base_wall) * self.time_scale, self.lead_s)
        else:  # no vehicle time lately: free-running
            value = self._value + (w - self._value_wall) * self.time_scale
        self._value = max(self._value, value)
        self._value_wall = w
        return self._value

    def observe(self, sysid: int, compid: int, stamp_s: float) -> None:
        """A message of (`sysid`, `compid`) arrived stamped ``stamp_s`` of its own time."""
        key = (sysid, compid)
        seen = self._stamps.get(key)
        if seen is None or stamp_s < seen[0] - _REBOOT_S:
            offset = self() - stamp_s
        else:
            offset = seen[1]
            stamp_s = max(stamp_s, seen[0])  # reordered: keep the newest
        self._stamps[key] = (stamp_s, offset)
        if stamp_s + offset >= self._base:
            self._base, self._base_wall = stamp_s + offset, self._wall()
