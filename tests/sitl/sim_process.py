"""Run ``python -m sitl_harness`` as a child process for UDP and interop tests."""

from __future__ import annotations

import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

_LINE = re.compile(r"vehicle (\d+) sysid=(\d+) compid=1 flavour=(\w+) "
                   r"listen=udpin:([\d.]+):(\d+) gcs=(\S+)")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SimProcess:
    """The simulator in a child process; ``vehicles`` maps sysid -> (host, port) it listens on."""

    def __init__(self, *args: str, cwd: Path, timeout_s: float = 10.0) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # stderr to a file: a full pipe would block the simulator's logging.
        self._err_path = cwd / f"sim-{time.monotonic_ns()}.err"
        self._err = self._err_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_harness", *args], cwd=cwd, env=env,
            stdout=subprocess.PIPE, stderr=self._err)
        self.lines: list[str] = []
        self.vehicles: dict[int, tuple[str, int]] = {}
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        sel = selectors.DefaultSelector()
        sel.register(fd, selectors.EVENT_READ)
        buf = b""
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                    continue
                chunk = os.read(fd, 65536)  # unbuffered: select() and reads stay in step
                if not chunk:
                    break
                buf += chunk
                while b"\n" in buf:
                    raw, buf = buf.split(b"\n", 1)
                    line = raw.decode()
                    self.lines.append(line)
                    m = _LINE.match(line)
                    if m:
                        self.vehicles[int(m.group(2))] = (m.group(4), int(m.group(5)))
                    if "running" in line:
                        return
        finally:
            sel.close()
        self.stop()
        raise RuntimeError(f"simulator did not start: {self.lines} {self.stderr_text()!r}")

    def stderr_text(self) -> str:
        if not self._err.closed:
            self._err.flush()
        return self._err_path.read_text()

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.proc.stdout is not None and not self.proc.stdout.closed:
            self.lines += self.proc.stdout.read().decode().splitlines()
            self.proc.stdout.close()
        self._err.close()
        return int(self.proc.returncode)

    def __enter__(self) -> SimProcess:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
