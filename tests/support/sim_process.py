"""Run ``python -m sitl_harness`` as a child process for UDP and interop tests."""

from __future__ import annotations

import socket
import time
from pathlib import Path

from sitl_harness.process import SimulatorProcess

#: Our ground station against the simulator: lock-step, so a busy machine (a ground station
#: starved of CPU for a moment) does not trip the vehicle's timeouts (`sitl_harness.sim`).
LOCKSTEP = ("--lockstep-wall-s", "0.5")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SimProcess(SimulatorProcess):
    """The simulator run in ``cwd``, its stderr in a fresh file there; ``vehicles`` maps
    sysid -> (host, port) it listens on."""

    def __init__(self, *args: str, cwd: Path, timeout_s: float = 10.0) -> None:
        super().__init__(
            args, stderr_path=cwd / f"sim-{time.monotonic_ns()}.err", cwd=cwd, timeout_s=timeout_s
        )
