"""A radio between our link and a TCP vehicle that can be cut, on the vehicle's own clock.

`CuttableRadio(target)` listens on 127.0.0.1 (its `url`) and forwards bytes both ways to the
vehicle's TCP endpoint. `cut(start_s, duration_s)` silences it both ways (bytes are read and
dropped, the connection stays up, as a radio out of range) from vehicle time `start_s` to
`start_s + duration_s`, vehicle time being the `time_boot_ms` of what the vehicle sends, which
the radio reads as it passes. So the outage lasts what it should in the vehicle's time at any
SITL speed-up, without a wall-clock sleep.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2


class CuttableRadio:
    def __init__(self, target_host: str, target_port: int) -> None:
        self._target = (target_host, target_port)
        self._server: asyncio.AbstractServer | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.vehicle_t_s = 0.0
        self.cuts: list[tuple[float, float]] = []  # (from, to) vehicle seconds
        self.dropped_bytes = 0
        self.port = 0

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    def cut(self, start_s: float, duration_s: float) -> None:
        """Silence the radio from vehicle time `start_s` for `duration_s` vehicle seconds."""
        self.cuts.append((start_s, start_s + duration_s))

    def is_cut(self) -> bool:
        return any(a <= self.vehicle_t_s < b for a, b in self.cuts)

    async def __aenter__(self) -> CuttableRadio:
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        self.port = int(self._server.sockets[0].getsockname()[1])
        return self

    async def __aexit__(self, *exc: Any) -> None:
        if self._server is not None:
            self._server.close()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def _serve(self, gcs_r: asyncio.StreamReader, gcs_w: asyncio.StreamWriter) -> None:
        veh_r, veh_w = await asyncio.open_connection(*self._target)
        self._tasks.append(asyncio.current_task())  # type: ignore[arg-type]
        up = asyncio.create_task(self._pump(gcs_r, veh_w, watch=False))
        down = asyncio.create_task(self._pump(veh_r, gcs_w, watch=True))
        self._tasks += [up, down]
        await asyncio.wait((up, down), return_when=asyncio.FIRST_COMPLETED)
        gcs_w.close()
        veh_w.close()

    async def _pump(self, r: asyncio.StreamReader, w: asyncio.StreamWriter, *, watch: bool) -> None:
        while True:
            data = await r.read(65536)
            if not data:
                return
            if watch:
                for msg in self._parser.parse_buffer(data) or ():
                    boot_ms = getattr(msg, "time_boot_ms", None)
                    if boot_ms is not None:
                        self.vehicle_t_s = max(self.vehicle_t_s, boot_ms / 1000.0)
            if self.is_cut():
                self.dropped_bytes += len(data)
                continue
            w.write(data)
            await w.drain()
