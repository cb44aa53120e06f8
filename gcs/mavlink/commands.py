"""COMMAND_LONG: parameters as the MAVLink definitions allow them, and retries on the vehicle's
clock.

MAVLink reserves NaN in a command parameter for "use the default" only where the command's
definition says so; elsewhere an unused parameter is 0. A real autopilot may not survive the
difference: ArduCopter SITL aborts with a floating-point exception on a SET_MESSAGE_INTERVAL
whose unused params 3-7 are NaN (it converts them to integers). `command_params` pads the
unused parameters with 0 and refuses NaN where `NAN_ALLOWED` (from common.xml) does not list it,
so no command we send can carry one by mistake.

`CommandRetry` asks one command up to ``attempts`` times, sans I/O. An attempt has timed out
when the *vehicle's* clock (the ``time_boot_ms`` of what it sends) has run ``timeout_s`` since
the send, so a vehicle, or a simulator, that runs slower than our clock still gets the time it
needs to answer. A vehicle that sends nothing times out on our clock after ``silent_factor``
times that. TEMPORARILY_REJECTED ("not now") is asked again a quarter of a timeout later.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from gcs.core.errors import InputError

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_RESULT_TEMPORARILY_REJECTED = 1

#: Command -> its 1-based params whose definition gives NaN a meaning (common.xml): the yaw of
#: NAV_TAKEOFF and NAV_LAND ("NaN to use the current system yaw heading mode").
NAN_ALLOWED: Mapping[int, frozenset[int]] = {
    MAV_CMD_NAV_TAKEOFF: frozenset({4}),
    MAV_CMD_NAV_LAND: frozenset({4}),
}

Params7 = tuple[float, float, float, float, float, float, float]


def command_params(command: int, given: Sequence[float]) -> Params7:
    """`given` (params 1..n, n <= 7) padded with 0 to seven; raises `InputError` for NaN or an
    infinity where the command's definition does not allow it."""
    if len(given) > 7:
        raise InputError(f"command {command}: {len(given)} params given, a command has 7")
    p = [float(v) for v in given] + [0.0] * (7 - len(given))
    allowed = NAN_ALLOWED.get(command, frozenset())
    for index, value in enumerate(p, start=1):
        if math.isinf(value) or (math.isnan(value) and index not in allowed):
            raise InputError(
                f"command {command}: param{index}={value} is not allowed by its definition "
                "(NaN only where it means 'default'); fix: send a number"
            )
    return (p[0], p[1], p[2], p[3], p[4], p[5], p[6])


@dataclass(slots=True)
class CommandRetry:
    """One command's attempts (see the module doc). Times in seconds: ``vehicle_s`` on the
    vehicle's clock (None before it has sent a timestamp), ``clock_s`` on ours."""

    timeout_s: float
    attempts: int
    accept: tuple[int, ...]
    silent_factor: float = 2.0
    sent: int = 0  # attempts sent
    result: int | None = None  # the last MAV_RESULT heard; None: no COMMAND_ACK yet
    finished: bool = False
    _sent_vehicle_s: float | None = None
    _sent_clock_s: float = 0.0
    _again_at_clock_s: float | None = None  # "not now": ask again from then

    def send(self, vehicle_s: float | None, clock_s: float) -> int:
        """An attempt goes out now; returns its COMMAND_LONG confirmation (0 first)."""
        self.sent += 1
        self._sent_vehicle_s, self._sent_clock_s = vehicle_s, clock_s
        self._again_at_clock_s = None
        return self.sent - 1

    def on_ack(self, result: int, clock_s: float) -> None:
        """The vehicle's COMMAND_ACK for this command."""
        self.result = result
        if result == MAV_RESULT_TEMPORARILY_REJECTED and self.sent < self.attempts:
            self._again_at_clock_s = clock_s + self.timeout_s / 4.0
        else:
            self.finished = True

    def poll(self, vehicle_s: float | None, clock_s: float) -> Literal["wait", "send", "done"]:
        """What to do now: wait (for the ACK or the time to ask again), send the next attempt,
        or stop (`finished`: accepted, refused, or out of attempts)."""
        if self.finished:
            return "done"
        if self._again_at_clock_s is not None:
            return "send" if clock_s >= self._again_at_clock_s else "wait"
        if not self._timed_out(vehicle_s, clock_s):
            return "wait"
        if self.sent < self.attempts:
            return "send"
        self.finished = True
        return "done"

    def accepted(self) -> bool:
        return self.result is not None and self.result in self.accept

    def _timed_out(self, vehicle_s: float | None, clock_s: float) -> bool:
        if clock_s - self._sent_clock_s >= self.silent_factor * self.timeout_s:
            return True  # the vehicle has sent nothing we could time it by
        if vehicle_s is None or self._sent_vehicle_s is None:
            return clock_s - self._sent_clock_s >= self.timeout_s
        return vehicle_s - self._sent_vehicle_s >= self.timeout_s


__all__ = ["NAN_ALLOWED", "CommandRetry", "command_params"]
