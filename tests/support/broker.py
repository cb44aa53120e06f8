"""A Mosquitto broker for the farm-bus tests: 127.0.0.1 only, no anonymous clients, a password
file and an ACL, persistence in its folder (so that it can be stopped and started again with
its queued messages, as a real farm's broker restarts)."""

from __future__ import annotations

import asyncio
import contextlib
import getpass
import shutil
import socket
import subprocess
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

MOSQUITTO = shutil.which("mosquitto") or (
    "/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None
)
PASSWD = shutil.which("mosquitto_passwd")


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Broker:
    """`users`: name -> password; `acl`: the ACL file's text (Mosquitto's format)."""

    def __init__(self, folder: Path, users: dict[str, str], acl: str) -> None:
        assert MOSQUITTO is not None and PASSWD is not None, "mosquitto is not installed"
        self.folder = folder
        self.port = free_tcp_port()
        self.proc: subprocess.Popen[bytes] | None = None
        folder.mkdir(parents=True, exist_ok=True)
        passwd = folder / "passwd"
        passwd.write_text("")
        for name, password in users.items():
            subprocess.run([PASSWD, "-b", str(passwd), name, password], check=True)
        (folder / "acl").write_text(acl)
        (folder / "mosquitto.conf").write_text(
            f"listener {self.port} 127.0.0.1\n"
            # Started as root it would become the user "mosquitto", who cannot read this folder.
            f"user {getpass.getuser()}\n"
            "allow_anonymous false\n"
            f"password_file {passwd}\n"
            f"acl_file {folder / 'acl'}\n"
            "persistence true\n"
            f"persistence_location {folder}/\n"
            "autosave_interval 1\n"
            f"log_dest file {folder / 'mosquitto.log'}\n"
            "log_type error\nlog_type warning\nlog_type notice\n"
        )

    def start(self, timeout_s: float = 10.0) -> None:
        """Start it and return once it accepts connections."""
        assert MOSQUITTO is not None
        self.proc = subprocess.Popen(
            [MOSQUITTO, "-c", str(self.folder / "mosquitto.conf")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    path = self.folder / "mosquitto.log"
                    log = path.read_text(errors="replace")[-2000:] if path.exists() else ""
                    raise RuntimeError(f"mosquitto did not start: {log}") from None
                time.sleep(0.02)

    def stop(self) -> None:
        """Stop it (SIGTERM: it saves its persistent state)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(10)
        self.proc = None


async def until(pred: Callable[[], bool], what: str, limit_s: float = 30.0) -> None:
    """Wait (polling every 10 ms of wall time) until `pred()`; an AssertionError naming `what`
    after `limit_s` of wall time."""

    async def wait() -> None:
        while not pred():
            await asyncio.sleep(0.01)

    try:
        await asyncio.wait_for(wait(), limit_s)
    except TimeoutError:
        raise AssertionError(f"not within {limit_s} s: {what}") from None


def farm_acl(
    stations: Mapping[str, str], sensors: Mapping[str, str] = {}, server: str | None = "server"
) -> str:
    """The ACL of docs/farmbus.md for `stations` and `sensors` (user -> farm id) and the
    central server's user: a station reads and writes its farm's topics, a sensor writes its
    farm's readings and weather, the server reads everything and writes commands."""
    lines = []
    for user, farm in stations.items():
        lines += [f"user {user}", f"topic readwrite haucs/{farm}/#"]
    for user, farm in sensors.items():
        lines += [
            f"user {user}",
            f"topic write haucs/{farm}/pond/+/reading",
            f"topic write haucs/{farm}/weather",
        ]
    if server is not None:
        lines += [f"user {server}", "topic read haucs/#", "topic write haucs/+/command"]
    return "\n".join(lines) + "\n"


@contextlib.contextmanager
def running(folder: Path, users: dict[str, str], acl: str) -> Iterator[Broker]:
    """A `Broker` in `folder`, started, and stopped after."""
    b = Broker(folder, users, acl)
    b.start()
    try:
        yield b
    finally:
        b.stop()
