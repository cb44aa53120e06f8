"""The central server's side of the farm bus (docs/farmbus.md, "The central server"): it takes
every station's status, plan, events and command replies into a `FarmBook`, and relays an
operator's command to the right station and waits for its answer.

The server's session is persistent (client id ``haucs-server``): what the stations publish on
QoS 1 while the server is down (events, replies) waits at the broker for it. A message it
cannot take (another topic, a farm it does not serve, malformed, oversized) is counted and said
once (`gcs.bus.client.BusClient`).
"""

from __future__ import annotations

import asyncio
import time
import uuid
from collections.abc import Callable
from typing import Any

from gcs.bus.client import BusClient
from gcs.bus.messages import BadMessage, parse_document, parse_station_topic, topics
from gcs.core.errors import InputError, OperationError
from gcs.server.config import ServerConfig
from gcs.server.farms import FarmBook
from gcs.station.station import Command

__all__ = ["ServerBus"]

_KINDS = (("status", 0), ("events", 1), ("plan", 1), ("command/reply", 1))


class ServerBus:
    """The server's connection (module doc), feeding `book`; `wall`: Unix seconds."""

    def __init__(
        self, cfg: ServerConfig, book: FarmBook, wall: Callable[[], float] = time.time
    ) -> None:
        self.cfg = cfg
        self.book = book
        self._wall = wall
        self._replies: dict[str, asyncio.Future[dict[str, Any]]] = {}
        farms = cfg.farms or ("+",)
        subs = [(f"haucs/{farm}/{kind}", qos) for farm in farms for kind, qos in _KINDS]
        self.client = BusClient(cfg.broker, "haucs-server", subs, self.handle, "server bus")

    async def run(self) -> None:
        """The connection (`BusClient.run`): cancel to stop."""
        await self.client.run()

    def handle(self, topic: str, payload: bytes) -> None:
        """One station's message; `BadMessage` for anything the server does not take."""
        farm, kind = parse_station_topic(topic)
        if not self.book.accepts(farm):
            raise BadMessage(f"farm {farm!r} is not one this server serves", "unknown-farm")
        doc = parse_document(payload, f"farm {farm!r} {kind}")
        now = self._wall()
        if kind == "status":
            self.book.status(farm, doc, now)
        elif kind == "plan":
            self.book.plan(farm, doc, now)
        elif kind == "events":
            self.book.event(farm, doc, now)
        else:
            waiter = self._replies.get(str(doc.get("id")))
            if waiter is not None and not waiter.done():
                waiter.set_result(doc)

    async def command(
        self, farm: str, command: Command, sysid: int | None, by: str
    ) -> dict[int, str]:
        """Relay an operator's command to `farm`'s station and wait for its answer (what it did
        to each AUP); `InputError` for an AUP it does not fly, `OperationError` when the
        station does not answer within ``command_timeout_s``."""
        cid = uuid.uuid4().hex
        waiter: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._replies[cid] = waiter
        doc = {"id": cid, "command": command.value, "sysid": sysid, "by": by}
        self.client.publish(topics(farm).command, doc)
        timeout_s = self.cfg.command_timeout_s
        try:
            reply = await asyncio.wait_for(waiter, timeout_s)
        except TimeoutError:
            raise OperationError(
                f"farm {farm!r}: its station did not answer the {command.value} command within "
                f"{timeout_s:g} s; is it running and connected to the broker?"
            ) from None
        finally:
            self._replies.pop(cid, None)
        if not reply.get("ok"):
            raise InputError(f"farm {farm!r}: {reply.get('error', 'the station refused it')}")
        result = reply.get("result")
        if not isinstance(result, dict):
            raise OperationError(f"farm {farm!r}: the station's answer has no result")
        return {int(k): str(v) for k, v in result.items() if str(k).isdigit()}
