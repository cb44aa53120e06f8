"""The simulator as a child process, for demos, benchmarks and tests that drive it over UDP.

``SimulatorProcess(args)`` runs ``python -m sitl_harness ARGS``, returns once it printed that it
is running (every vehicle's socket is bound), and ``stop()`` ends it (SIGTERM by default, then
SIGKILL) and returns its exit status; on Linux the child also gets SIGTERM if this process dies
first, so no simulator outlives it. ``lines`` is what it printed on stdout and ``vehicles`` maps
each sysid to the address that vehicle listens on (from the lines ``sitl_harness.cli`` prints).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

from sitl_harness.transport import Address

# One line per vehicle, as sitl_harness.cli prints it once the vehicle's socket is bound.
_VEHICLE_LINE = re.compile(r"vehicle \d+ sysid=(\d+) .*\blisten=udpin:([^\s:]+):(\d+)")


class SimulatorStartError(RuntimeError):
    """The simulator exited or stayed silent instead of starting."""


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the parent dies (Linux PR_SET_PDEATHSIG)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


def vehicle_args(
    home_deg: tuple[float, float], gcs_port: int | None, speedup: float | None = None
) -> list[str]:
    """The simulator's arguments for vehicles at ``home_deg`` (lat, lon) listening on ports the
    system picks, beaconing to a ground station on 127.0.0.1:``gcs_port`` (None: no ground
    station); ``speedup``: simulated seconds per wall second (None: the simulator's default)."""
    args = ["--home", f"{home_deg[0]},{home_deg[1]}", "--listen-base", "0"]
    args += ["--gcs", "none" if gcs_port is None else f"udpout:127.0.0.1:{gcs_port}"]
    return args if speedup is None else [*args, "--speedup", f"{speedup:g}"]


def cpu_s_of(pid: int) -> float | None:
    """User + system CPU seconds of process `pid` so far (Linux /proc), else None."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class SimulatorProcess:
    """``python -m sitl_harness ARGS`` in a child process (its stderr goes to ``stderr_path``),
    run in ``cwd`` (default: ours)."""

    def __init__(
        self,
        args: Sequence[str],
        *,
        stderr_path: Path,
        cwd: Path | None = None,
        timeout_s: float = 20.0,
    ) -> None:
        self.stderr_path = stderr_path
        self.lines: list[str] = []
        self.vehicles: dict[int, Address] = {}
        self._partial = b""  # the start of a line not yet terminated
        # A file, not a pipe: a full pipe would block the simulator's logging.
        with stderr_path.open("w") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "sitl_harness", *args],
                cwd=cwd,
                stdout=subprocess.PIPE,
                stderr=err,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
                preexec_fn=_die_with_parent if sys.platform == "linux" else None,
            )
        try:
            self._wait_until_running(timeout_s)
        except BaseException:
            self.stop()
            raise

    def _wait_until_running(self, timeout_s: float) -> None:
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while not any("running" in line for line in self.lines):
                left_s = deadline - time.monotonic()
                if left_s <= 0:
                    raise SimulatorStartError(
                        f"the simulator did not start within {timeout_s:g} s (its errors are in "
                        f"{self.stderr_path})"
                    )
                if not sel.select(timeout=left_s):
                    continue
                chunk = os.read(fd, 65536)  # unbuffered: select() and reads stay in step
                if not chunk:
                    self.proc.wait()
                    raise SimulatorStartError(
                        f"the simulator did not start: it exited with status "
                        f"{self.proc.returncode}: {self._last_error_line()} (its errors are in "
                        f"{self.stderr_path})"
                    )
                self._take_output(chunk)

    def _take_output(self, chunk: bytes) -> None:
        """Split stdout into ``lines`` and note each vehicle's listen address."""
        *complete, self._partial = (self._partial + chunk).split(b"\n")
        for raw in complete:
            line = raw.decode(errors="replace")
            self.lines.append(line)
            m = _VEHICLE_LINE.match(line)
            if m:
                self.vehicles[int(m.group(1))] = (m.group(2), int(m.group(3)))

    def _last_error_line(self) -> str:
        lines = self.stderr_text().strip().splitlines()
        return lines[-1] if lines else "nothing on stderr"

    def stderr_text(self) -> str:
        """Everything the simulator wrote on stderr so far."""
        return self.stderr_path.read_text(errors="replace")

    def cpu_s(self) -> float | None:
        """User + system CPU seconds of the simulator so far (Linux /proc), else None."""
        return cpu_s_of(self.proc.pid)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        """End the simulator with ``sig`` (SIGKILL after timeout_s); its exit status
        (idempotent)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.proc.stdout is not None and not self.proc.stdout.closed:
            self._take_output(self.proc.stdout.read())
            if self._partial:  # a last line without its newline
                self._take_output(b"\n")
            self.proc.stdout.close()
        return int(self.proc.returncode)

    def __enter__(self) -> SimulatorProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
