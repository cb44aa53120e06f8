"""The simulator as a child process, for demos, benchmarks and tests that drive it over UDP.

``SimulatorProcess(args)`` runs ``python -m sitl_harness ARGS``, returns once it printed that it
is running (every vehicle's socket is bound), and ``stop()`` ends it (SIGTERM, then SIGKILL);
on Linux the child also gets SIGTERM if this process dies first, so no simulator outlives it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType


class SimulatorStartError(RuntimeError):
    """The simulator exited or stayed silent instead of starting."""


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the parent dies (Linux PR_SET_PDEATHSIG)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


class SimulatorProcess:
    """``python -m sitl_harness ARGS`` in a child process (its stderr goes to ``stderr_path``)."""

    def __init__(self, args: Sequence[str], *, stderr_path: Path, timeout_s: float = 20.0) -> None:
        self._err = stderr_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_harness", *args],
            stdout=subprocess.PIPE,
            stderr=self._err,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )
        assert self.proc.stdout is not None
        self.banner = b""
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout.fileno(), selectors.EVENT_READ)
        deadline = time.monotonic() + timeout_s
        try:
            while b"running" not in self.banner:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise SimulatorStartError(
                        f"the simulator did not start within {timeout_s:g} s (its errors are in "
                        f"{stderr_path})"
                    )
                if sel.select(timeout=0.2):
                    chunk = os.read(self.proc.stdout.fileno(), 65536)
                    if not chunk:
                        continue
                    self.banner += chunk
        except BaseException:
            self.stop()
            raise
        finally:
            sel.close()

    def cpu_s(self) -> float | None:
        """User + system CPU seconds of the simulator so far (Linux /proc), else None."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self) -> None:
        """End the simulator (idempotent)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._err.close()

    def __enter__(self) -> SimulatorProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
