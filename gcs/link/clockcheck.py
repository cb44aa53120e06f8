"""Is ``--speedup`` right? The vehicle's clock against ours, from its position messages.

Against a simulator run at K times real time our timers must run K times faster too
(``--speedup K``, the link's ``time_scale``). With the wrong K every timeout and failsafe
judgement is off by the ratio: a vehicle 16 times faster than we think drops out of OFFBOARD
between two of our setpoints, and that looked like a pilot taking over. So before arming,
`ClockCheck` compares how far the vehicle's ``time_boot_ms`` advances against our link clock.

`clock_ratio` is the estimate: vehicle seconds per link second (1 when ``--speedup`` matches).
A message can only arrive late, never early, so the points (vehicle time, our receive time) lie
on or above a line whose slope is the answer; late ones (a busy CPU, a burst after a stall of
this process, a radio's jitter) are above it. The estimate is the slope between the earliest
arrivals (least delay) of the first and of the last quarter of the window, which a late burst
does not move. The window is at least ``window_wall_s`` of wall time, as the delays are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

__all__ = ["ClockCheck", "clock_ratio", "speedup_problem"]

#: A ratio beyond this factor either way is a wrong --speedup; within it, CPU load on a
#: simulator that falls behind (it slows down rather than skip physics) or a jittery radio.
TOLERANCE = 2.0


def clock_ratio(samples: Sequence[tuple[float, float]]) -> float:
    """Vehicle seconds per link second from (vehicle_s, link_s) pairs in arrival order (at
    least 4, spanning some time; vehicle times increasing): the lower-envelope slope between
    the first and the last quarter (see the module doc). ``inf`` when the link clock did not
    advance between them, ``nan`` when the vehicle's did not."""
    if len(samples) < 4:
        raise ValueError(f"{len(samples)} samples: at least 4 are needed")
    v0, l0 = samples[0]
    v_span = samples[-1][0] - v0
    l_span = samples[-1][1] - l0
    if v_span <= 0:
        return math.nan
    # Residual delay against the hypothesis "one vehicle second per link second": its lowest
    # point in each quarter is the least delayed message there.
    slope0 = l_span / v_span if l_span > 0 else 1.0
    q = max(1, len(samples) // 4)
    first, last = samples[:q], samples[-q:]
    a = min(first, key=lambda s: s[1] - slope0 * s[0])
    b = min(last, key=lambda s: s[1] - slope0 * s[0])
    dv, dl = b[0] - a[0], b[1] - a[1]
    if dv <= 0:
        return math.nan
    return math.inf if dl <= 0 else dv / dl


def speedup_problem(ratio: float, speedup: float) -> str | None:
    """The one-line error for a measured `ratio` (vehicle s per link s) under ``--speedup``
    `speedup`, or None when the two agree within `TOLERANCE`."""
    if math.isfinite(ratio) and 1.0 / TOLERANCE <= ratio <= TOLERANCE:
        return None
    if not math.isfinite(ratio):
        return (
            f"--speedup {speedup:g}: the vehicle's clock (time_boot_ms) did not advance steadily "
            "against ours; it must run at our rate; fix: check the vehicle's time_boot_ms, "
            "or give --speedup the simulator's speed-up"
        )
    real = speedup * ratio
    fix = (
        f"run with --speedup {real:.0f} (the simulator's speed-up)"
        if real >= 1.5
        else "run without --speedup (a real vehicle, or a simulator at real time)"
        if real >= 0.75
        else f"run with --speedup {real:.2g}"
    )
    return (
        f"--speedup {speedup:g}: the vehicle's clock (time_boot_ms) runs {ratio:.3g} times "
        f"as fast as ours, i.e. at {real:.3g}x real time; --speedup must be the simulator's "
        f"speed-up; fix: {fix}"
    )


@dataclass(slots=True)
class ClockCheck:
    """Collects (vehicle_s, link_s) of each position until a verdict; then stops (`settled`)."""

    window_wall_s: float = 0.5
    min_samples: int = 6
    samples: list[tuple[float, float]] = field(default_factory=list)
    settled: bool = False
    ratio: float | None = None

    def add(self, vehicle_s: float, link_s: float, time_scale: float) -> str | None:
        """One position: its vehicle time and our link clock at its arrival, with the link's
        `time_scale` (``--speedup``). Returns the error once, when the window shows a mismatch;
        None otherwise (also after the verdict)."""
        if self.settled:
            return None
        self.samples.append((vehicle_s, link_s))
        l_span_wall_s = (link_s - self.samples[0][1]) / time_scale
        if len(self.samples) < self.min_samples or l_span_wall_s < self.window_wall_s:
            return None
        self.settled = True
        self.ratio = clock_ratio(self.samples)
        self.samples = []
        return speedup_problem(self.ratio, time_scale)

    def wait_s(self, time_scale: float) -> float:
        """How long (link seconds) a caller may wait for `settled`: the window and a margin."""
        return (self.window_wall_s + 10.0) * time_scale
