"""COMMAND_LONG parameters as the MAVLink definitions allow them.

MAVLink reserves NaN in a command parameter for "use the default" only where the command's
definition says so; elsewhere an unused parameter is 0. A real autopilot may not survive the
difference: ArduCopter SITL aborts with a floating-point exception on a SET_MESSAGE_INTERVAL
whose unused params 3-7 are NaN (it converts them to integers). `command_params` pads the
unused parameters with 0 and refuses NaN where `NAN_ALLOWED` (from common.xml) does not list it,
so no command we send can carry one by mistake.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from gcs.core.errors import InputError

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22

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


__all__ = ["NAN_ALLOWED", "command_params"]
