"""The station's MQTT client (aiomqtt; docs/farmbus.md): it takes the ponds' readings and the
weather from the farm bus, and publishes the station's events, status and AUP states.

It never stops the station: a broker that is down or refuses the credentials is said once per
outage and tried again (1 s, doubling to 30 s of wall time); what the station publishes
meanwhile waits in an outbox (QoS 1, `OUTBOX` messages at most; the oldest are dropped and
counted beyond that) and goes out in order once connected again. A message it cannot take
(malformed, oversized, out of range, stale, an unknown pond) is counted by its reason and
logged once per reason, then ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
from collections import Counter, deque
from collections.abc import Callable, Container
from typing import Any

import aiomqtt

from gcs.bus.messages import BadMessage, encode, parse_reading, parse_weather, topics
from gcs.station.config import MqttConfig
from gcs.station.distress import PondReading
from gcs.station.station import Station
from gcs.station.windguard import WeatherReading

__all__ = ["OUTBOX", "StationBus"]

log = logging.getLogger(__name__)

OUTBOX = 10_000
_RETRY_S = (1.0, 2.0, 4.0, 8.0, 16.0, 30.0)


class StationBus:
    """One station on the farm bus of `cfg`. `ponds()`: the farm's pond names now;
    `on_reading`, `on_weather`: what the station does with a valid reading."""

    def __init__(
        self,
        cfg: MqttConfig,
        ponds: Callable[[], Container[str]],
        on_reading: Callable[[PondReading], None],
        on_weather: Callable[[WeatherReading], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.topics = topics(cfg.farm_id)
        self._ponds = ponds
        self._on_reading = on_reading
        self._on_weather = on_weather
        self._outbox: deque[tuple[str, bytes, int, bool]] = deque()
        self._pending = asyncio.Event()
        self.connected = False
        self.counts: Counter[str] = Counter()  # received, published, bad:<reason>, dropped
        self._said: set[str] = set()

    @classmethod
    def attach(cls, station: Station) -> StationBus:
        """The bus of `station` (its config's [mqtt]): readings to `Station.on_reading`, the
        weather to `Station.on_weather`, its events and status out. Run it beside the station
        (`run`)."""
        assert station.config.mqtt is not None
        bus = cls(station.config.mqtt, station.pond_names, station.on_reading, station.on_weather)
        station.add_event_listener(bus.event)
        station.add_status_listener(bus.status)
        return bus

    def publish(
        self, topic: str, doc: dict[str, Any], *, qos: int = 1, retain: bool = False
    ) -> None:
        """Queue `doc` for `topic` (sent in order, kept while the broker is away)."""
        if len(self._outbox) >= OUTBOX:
            self._outbox.popleft()
            self.counts["dropped"] += 1
        self._outbox.append((topic, encode(doc), qos, retain))
        self._pending.set()

    def event(self, rec: dict[str, Any]) -> None:
        """A journal record, for ``haucs/<farm>/events``."""
        self.publish(self.topics.events, rec)

    def status(self, doc: dict[str, Any]) -> None:
        """The station's status, for ``haucs/<farm>/status`` and each AUP's state topic
        (retained: a client that connects later sees the latest at once)."""
        self.publish(self.topics.status, doc, qos=0, retain=True)
        for aup in doc.get("aups", []):
            self.publish(self.topics.aup_state(int(aup["sysid"])), aup, qos=0, retain=True)

    def handle(self, topic: str, payload: bytes) -> None:
        """One message from the bus: a reading, the weather, or something counted and
        ignored."""
        self.counts["received"] += 1
        try:
            if topic == self.topics.weather:
                if self._on_weather is not None:
                    self._on_weather(parse_weather(payload))
                return
            self._on_reading(parse_reading(topic, payload, self.cfg.farm_id, self._ponds()))
        except BadMessage as exc:
            self.counts[f"bad:{exc.kind}"] += 1
            said = str(exc) if exc.kind == "unknown-pond" else exc.kind  # each unknown pond named
            if said not in self._said:
                self._said.add(said)
                log.warning("farm bus: ignored: %s (said once; counted from now on)", exc)

    def _client(self) -> aiomqtt.Client:
        c = self.cfg
        return aiomqtt.Client(
            c.host,
            c.port,
            username=c.username,
            password=c.password,
            identifier=f"haucs-station-{c.farm_id}",
            clean_session=False,
            tls_context=ssl.create_default_context() if c.tls else None,
            keepalive=15,
        )

    async def run(self) -> None:
        """Connect, subscribe, carry messages both ways; reconnect for ever (cancel to stop)."""
        attempt = 0
        while True:
            try:
                async with self._client() as client:
                    self.connected, attempt = True, 0
                    log.info("farm bus: connected to %s:%d", self.cfg.host, self.cfg.port)
                    await client.subscribe(self.topics.readings, qos=1)
                    await client.subscribe(self.topics.weather, qos=1)
                    await self._carry(client)
            except aiomqtt.MqttError as exc:
                if self.connected or attempt == 0:
                    log.warning(
                        "farm bus: %s:%d: %s; the station flies on and tries again",
                        self.cfg.host,
                        self.cfg.port,
                        exc,
                    )
                self.connected = False
            delay = _RETRY_S[min(attempt, len(_RETRY_S) - 1)]
            attempt += 1
            await asyncio.sleep(delay)

    async def _carry(self, client: aiomqtt.Client) -> None:
        async def receive() -> None:
            async for msg in client.messages:
                payload = msg.payload if isinstance(msg.payload, bytes) else b""
                self.handle(str(msg.topic), payload)

        reader = asyncio.create_task(receive())
        try:
            while True:
                while self._outbox:
                    topic, payload, qos, retain = self._outbox[0]
                    await client.publish(topic, payload, qos=qos, retain=retain)
                    self._outbox.popleft()  # only once the broker has it (QoS 1: PUBACK)
                    self.counts["published"] += 1
                if reader.done():
                    reader.result()  # the connection is gone: raise its error
                self._pending.clear()
                waiter = asyncio.create_task(self._pending.wait())
                await asyncio.wait({waiter, reader}, return_when=asyncio.FIRST_COMPLETED)
                waiter.cancel()
        finally:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await reader
