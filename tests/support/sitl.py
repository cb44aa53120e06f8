"""ArduCopter SITL instances for tests and benchmarks: start one, find it, stop it.

`launch` starts an instance with `../shared/ardupilot/sitl start LAT LON I` (or the launcher
named by `$HAUCS_ARDUPILOT_SITL`) on the first free index I (its TCP ports 5760 + 10 I,
5762 + 10 I and 5763 + 10 I must be free), with its run directory under ``run_root``, and
returns it once it answers; `Sitl.stop` runs its own `sitl stop I`. ArduPilot runs in lock-step
with its own clock, so at `SPEEDUP` it is as deterministic in its own time as at real time.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import tempfile
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SITL = Path(os.environ.get("HAUCS_ARDUPILOT_SITL", ROOT.parent / "shared" / "ardupilot" / "sitl"))
INSTANCES = range(10)  # what `sitl` accepts


class SitlError(RuntimeError):
    """An instance could not be started."""


def _ports_free(index: int) -> bool:
    for port in (5760 + 10 * index, 5762 + 10 * index, 5763 + 10 * index):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


@dataclass
class Sitl:
    """One running ArduCopter SITL instance."""

    index: int
    sysid: int
    run_root: Path
    env: dict[str, str]
    endpoint: str = ""  # tcp:127.0.0.1:5760+10I (SERIAL0)
    endpoint_2: str = ""  # tcp:127.0.0.1:5762+10I (SERIAL1)
    stopped: bool = field(default=False)

    @property
    def run_dir(self) -> Path:
        return self.run_root / str(self.index)

    @property
    def log(self) -> str:
        """The instance's sitl.log (ArduPilot's own output)."""
        path = self.run_dir / "sitl.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def pid(self) -> int | None:
        try:
            return int((self.run_dir / "pid").read_text())
        except (OSError, ValueError):
            return None

    def alive(self) -> bool:
        pid = self.pid()
        if pid is None:
            return False
        try:
            state = Path(f"/proc/{pid}/stat").read_text().split()[2]
        except OSError:
            return False
        return state != "Z"

    def kill(self) -> None:
        """Die at once, like a vehicle whose battery fell out (SIGKILL, no goodbye)."""
        pid = self.pid()
        if pid is not None and self.alive():
            os.kill(pid, signal.SIGKILL)

    def stop(self) -> None:
        if not self.stopped:
            self.stopped = True
            subprocess.run(
                [str(SITL), "stop", str(self.index)],
                env=self.env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                timeout=30,
                check=False,
            )


def launch(
    lat_deg: float,
    lon_deg: float,
    run_root: Path,
    *,
    sysid: int = 1,
    udp_port: int | None = None,
    params: dict[str, float] | None = None,
    speedup: float = 10.0,
    taken: Collection[int] = (),
) -> Sitl:
    """Start an instance at (lat_deg, lon_deg) on a free index not in ``taken`` (params:
    ArduPilot parameters for EXTRA_PARM); `SitlError` when none is free or it fails to start."""
    if not SITL.is_file():
        raise SitlError(
            f"ArduCopter SITL not found at {SITL} (the shared/ardupilot folder "
            "beside the checkout, or $HAUCS_ARDUPILOT_SITL)"
        )
    index = next((i for i in INSTANCES if i not in taken and _ports_free(i)), None)
    if index is None:
        raise SitlError("no free ArduCopter SITL instance (0-9): their TCP ports are taken")
    run_root.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, SPEEDUP=f"{speedup:g}", SYSID=str(sysid), SITL_RUN_DIR=str(run_root))
    env.pop("EXTRA_PARM", None)
    env.pop("UDP_PORT", None)
    if udp_port is not None:
        env["UDP_PORT"] = str(udp_port)
    if params:
        parm = run_root / f"extra-{index}.parm"
        parm.write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
        env["EXTRA_PARM"] = str(parm)
    sitl = Sitl(index, sysid, run_root, env)
    # A file, not a pipe, for its output: the SITL it leaves running would hold a pipe open.
    with tempfile.TemporaryFile("w+") as out:
        done = subprocess.run(
            [str(SITL), "start", f"{lat_deg:.7f}", f"{lon_deg:.7f}", str(index)],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            timeout=120,
            check=False,
        )
        out.seek(0)
        text = out.read()
    if done.returncode != 0:
        sitl.stop()
        raise SitlError(f"sitl start failed ({done.returncode}): {text[-2000:]}")
    lines = dict(line.split("=", 1) for line in text.splitlines() if "=" in line)
    sitl.endpoint = lines["MAVLINK_ENDPOINT"]
    sitl.endpoint_2 = lines["MAVLINK_ENDPOINT_2"]
    return sitl
