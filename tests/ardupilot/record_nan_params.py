"""Record which COMMAND_LONG params ArduCopter SITL dies on when they are NaN:
`tests/data/ardupilot/nan_params.json` ("COMMAND:PARAM" -> "alive" | "crash").

    python tests/ardupilot/record_nan_params.py > tests/data/ardupilot/nan_params.json

For each command we send (and a few more) and each of its seven params, a fresh-enough
instance gets the command with that one param NaN (the others sensible); the instance is
watched for 1.5 s and restarted after a crash ("Floating point exception" in its log). SITL
traps floating-point exceptions, so a NaN converted to an integer aborts it; a real board may
do anything. The simulator's ArduPilot flavour crashes on exactly this set
(`tests/protocol/test_ardupilot_storage.py`).
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as M

SITL = Path(__file__).resolve().parents[3] / "shared" / "ardupilot" / "sitl"
INDEX = 3
PORT = 5760 + 10 * INDEX
# Sensible params per command (message 33 = GLOBAL_POSITION_INT).
BASE: dict[int, list[float]] = {
    M.MAV_CMD_SET_MESSAGE_INTERVAL: [33, 200_000, 0, 0, 0, 0, 0],
    M.MAV_CMD_GET_MESSAGE_INTERVAL: [33, 0, 0, 0, 0, 0, 0],
    M.MAV_CMD_REQUEST_MESSAGE: [33, 0, 0, 0, 0, 0, 0],
    M.MAV_CMD_COMPONENT_ARM_DISARM: [0, 0, 0, 0, 0, 0, 0],
    M.MAV_CMD_DO_SET_MODE: [1, 5, 0, 0, 0, 0, 0],
    M.MAV_CMD_NAV_TAKEOFF: [0, 0, 0, 0, 27.535, -80.352, 5],
    M.MAV_CMD_NAV_LAND: [0, 0, 0, 0, 27.535, -80.352, 0],
    M.MAV_CMD_MISSION_START: [0, 0, 0, 0, 0, 0, 0],
    M.MAV_CMD_DO_REPOSITION: [-1, 1, 0, 0, 27.535, -80.352, 5],
}


class Instance:
    def __init__(self, run_root: str) -> None:
        self.env = dict(os.environ, SITL_RUN_DIR=run_root, SPEEDUP="5")
        self.run = Path(run_root) / str(INDEX)

    def start(self) -> socket.socket:
        subprocess.run(
            [str(SITL), "start", "27.535", "-80.352", str(INDEX)],
            env=self.env,
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        sock = socket.create_connection(("127.0.0.1", PORT))
        sock.settimeout(0.05)
        return sock

    def alive(self) -> bool:
        try:
            pid = int((self.run / "pid").read_text())
            return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
        except (OSError, ValueError):
            return False

    def crashed(self) -> bool:
        log = (self.run / "sitl.log").read_text(errors="replace")
        return "Floating point exception" in log

    def stop(self) -> None:
        subprocess.run(
            [str(SITL), "stop", str(INDEX)],
            env=self.env,
            check=False,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )


def main() -> None:
    mav = M.MAVLink(None, 255, 190)
    result: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as root:
        sitl = Instance(root)
        sock = sitl.start()
        for command, params in BASE.items():
            for i in range(7):
                p = list(params)
                p[i] = math.nan
                sock.sendall(M.MAVLink_command_long_message(1, 1, command, 0, *p).pack(mav))
                end = time.monotonic() + 1.5
                while time.monotonic() < end:  # drain what it sends meanwhile
                    try:
                        if not sock.recv(65536):
                            break
                    except TimeoutError:
                        pass
                    except OSError:
                        break
                dead = not sitl.alive()
                result[f"{command}:{i + 1}"] = (
                    "crash" if dead and sitl.crashed() else ("died" if dead else "alive")
                )
                if dead:
                    sock.close()
                    sock = sitl.start()
        sock.close()
        sitl.stop()
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
