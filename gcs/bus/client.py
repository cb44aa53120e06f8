"""MQTT clients of the farm bus (aiomqtt; docs/farmbus.md): `BusClient`, the connection any of
ours keeps (the station's, the central server's), and `StationBus`, the station's: it takes the
ponds' readings, the weather and the server's relayed commands, and publishes the station's
events, status, AUP states and plan.

A client never stops its process: a broker that is down or refuses the credentials is said once
per outage and tried again (1 s, doubling to 30 s of wall time); what is published meanwhile
waits in an outbox (`OUTBOX` messages at most; the oldest are dropped and counted beyond that)
and goes out in order once connected again, each message taken off only once the broker has it
(QoS 1: its PUBACK). A message it cannot take (malformed, oversized, out of range, stale, an
unknown pond) is counted by its reason and logged once per reason, then ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import ssl
import time
from collections import Counter, deque
from collections.abc import Callable, Container, Sequence
from typing import Any

import aiomqtt

from gcs.bus.messages import (
    BadMessage,
    encode,
    parse_command,
    parse_reading,
    parse_weather,
    topics,
)
from gcs.core.errors import InputError
from gcs.station.config import BrokerConfig, MqttConfig
from gcs.station.distress import PondReading
from gcs.station.station import Station
from gcs.station.windguard import WeatherReading

__all__ = ["OUTBOX", "BusClient", "StationBus"]

log = logging.getLogger(__name__)

OUTBOX = 10_000
_AGES_KEPT = 10_000
_RETRY_S = (1.0, 2.0, 4.0, 8.0, 16.0, 30.0)


class BusClient:
    """One connection to `broker` as `identifier` (a persistent session): `subscriptions`
    (topic filter, QoS) are taken on every connect, each message goes to `handle(topic,
    payload)` (a `BadMessage` it raises is counted and said once), `publish` queues in order.
    `who` names it in the log ("farm bus", "server bus")."""

    def __init__(
        self,
        broker: BrokerConfig,
        identifier: str,
        subscriptions: Sequence[tuple[str, int]],
        handle: Callable[[str, bytes], None],
        who: str = "farm bus",
    ) -> None:
        self.broker = broker
        self.identifier = identifier
        self.subscriptions = tuple(subscriptions)
        self._handle = handle
        self.who = who
        self._outbox: deque[tuple[str, bytes, int, bool]] = deque()
        self._pending = asyncio.Event()
        self.connected = False
        self.on_connect: Callable[[], None] | None = None
        self.counts: Counter[str] = Counter()  # received, published, bad:<reason>, dropped
        self._said: set[str] = set()

    @property
    def queued(self) -> int:
        """Messages in the outbox, not yet taken by the broker."""
        return len(self._outbox)

    def publish(
        self, topic: str, doc: dict[str, Any], *, qos: int = 1, retain: bool = False
    ) -> None:
        """Queue `doc` for `topic` (sent in order, kept while the broker is away)."""
        if len(self._outbox) >= OUTBOX:
            self._outbox.popleft()
            self.counts["dropped"] += 1
        self._outbox.append((topic, encode(doc), qos, retain))
        self._pending.set()

    def take(self, topic: str, payload: bytes) -> None:
        """One message from the bus, to `handle`; one it refuses is counted and ignored."""
        self.counts["received"] += 1
        try:
            self._handle(topic, payload)
        except BadMessage as exc:
            self.counts[f"bad:{exc.kind}"] += 1
            said = str(exc) if exc.kind == "unknown-pond" else exc.kind  # each unknown pond named
            if said not in self._said:
                self._said.add(said)
                log.warning("%s: ignored: %s (said once; counted from now on)", self.who, exc)

    def _client(self) -> aiomqtt.Client:
        b = self.broker
        return aiomqtt.Client(
            b.host,
            b.port,
            username=b.username,
            password=b.password,
            identifier=self.identifier,
            clean_session=False,
            tls_context=ssl.create_default_context() if b.tls else None,
            keepalive=15,
        )

    async def run(self) -> None:
        """Connect, subscribe, carry messages both ways; reconnect for ever (cancel to stop)."""
        try:
            await self._connect_for_ever()
        finally:
            self.connected = False

    async def _connect_for_ever(self) -> None:
        attempt = 0
        b = self.broker
        while True:
            try:
                async with self._client() as client:
                    self.connected, attempt = True, 0
                    log.info("%s: connected to %s:%d", self.who, b.host, b.port)
                    for topic, qos in self.subscriptions:
                        await client.subscribe(topic, qos=qos)
                    if self.on_connect is not None:
                        self.on_connect()
                    await self._carry(client)
            except aiomqtt.MqttError as exc:
                if self.connected or attempt == 0:
                    log.warning(
                        "%s: %s:%d: %s; carrying on without it and trying again",
                        self.who,
                        b.host,
                        b.port,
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
                self.take(str(msg.topic), payload)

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


class StationBus:
    """One station on the farm bus of `cfg`. `ponds()`: the farm's pond names now;
    `on_reading`, `on_weather`: what the station does with a valid reading; `on_command`: with
    a relayed command (what it did to each AUP, by sysid; `InputError` for an AUP it does not
    fly); `plan()`: the plan's GeoJSON once made (published retained, once per run); `wall`:
    Unix seconds, for the readings' age."""

    def __init__(
        self,
        cfg: MqttConfig,
        ponds: Callable[[], Container[str]],
        on_reading: Callable[[PondReading], None],
        on_weather: Callable[[WeatherReading], None] | None = None,
        on_command: Callable[..., dict[int, str]] | None = None,
        plan: Callable[[], dict[str, Any] | None] | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.cfg = cfg
        self.topics = topics(cfg.farm_id)
        self._ponds = ponds
        self._on_reading = on_reading
        self._on_weather = on_weather
        self._on_command = on_command
        self._plan = plan
        self._plan_sent = False
        self._wall = wall
        self._last_s: dict[str, float] = {}  # pond -> the time of its newest reading taken
        self._ages_s: deque[float] = deque(maxlen=_AGES_KEPT)
        subscriptions = [(self.topics.readings, 1), (self.topics.weather, 1)]
        if on_command is not None:
            subscriptions.append((self.topics.command, 1))
        self.client = BusClient(
            cfg.broker, f"haucs-station-{cfg.farm_id}", subscriptions, self.handle
        )

    @classmethod
    def attach(cls, station: Station) -> StationBus:
        """The bus of `station` (its config's [mqtt]): readings to `Station.on_reading`, the
        weather to `Station.on_weather`, relayed commands to `Station.command`; its events,
        status and plan out. Run it beside the station (`run`)."""
        assert station.config.mqtt is not None
        bus = cls(
            station.config.mqtt,
            station.pond_names,
            station.on_reading,
            station.on_weather,
            station.command,
            station.plan_geojson,
        )
        station.add_event_listener(bus.event)
        station.add_status_listener(bus.status)
        return bus

    @property
    def counts(self) -> Counter[str]:
        """received, published, bad:<reason>, dropped."""
        return self.client.counts

    @property
    def connected(self) -> bool:
        """Whether the broker is connected now."""
        return self.client.connected

    async def run(self) -> None:
        """The connection (`BusClient.run`): cancel to stop."""
        await self.client.run()

    def event(self, rec: dict[str, Any]) -> None:
        """A journal record, for ``haucs/<farm>/events``."""
        self.client.publish(self.topics.events, rec)

    def status(self, doc: dict[str, Any]) -> None:
        """The station's status, for ``haucs/<farm>/status`` and each AUP's state topic
        (retained: a client that connects later sees the latest at once); the plan with the
        first status after it is made."""
        if not self._plan_sent and self._plan is not None:
            plan = self._plan()
            if plan is not None:
                self.client.publish(self.topics.plan, plan, qos=1, retain=True)
                self._plan_sent = True
        self.client.publish(self.topics.status, doc | {"bus": self.stats()}, qos=0, retain=True)
        for aup in doc.get("aups", []):
            self.client.publish(self.topics.aup_state(int(aup["sysid"])), aup, qos=0, retain=True)

    def handle(self, topic: str, payload: bytes) -> None:
        """One message from the bus: a reading, the weather, a command; `BadMessage` for
        anything else."""
        if topic == self.topics.weather:
            if self._on_weather is not None:
                self._on_weather(parse_weather(payload))
            return
        if topic == self.topics.command and self._on_command is not None:
            cmd = parse_command(payload)
            reply: dict[str, Any] = {"id": cmd.id, "command": cmd.command.value, "sysid": cmd.sysid}
            try:
                done = self._on_command(cmd.command, cmd.sysid, by=f"server ({cmd.by})")
                reply |= {"ok": True, "result": {str(k): v for k, v in done.items()}}
            except InputError as exc:
                reply |= {"ok": False, "error": str(exc)}
            self.client.publish(self.topics.command_reply, reply)
            return
        r = parse_reading(topic, payload, self.cfg.farm_id, self._ponds())
        if r.time_s <= self._last_s.get(r.pond, -math.inf):
            self.counts["repeats"] += 1  # QoS 1 sends again after a reconnection: judged once
            return
        self._last_s[r.pond] = r.time_s
        self.counts["readings"] += 1
        self._ages_s.append(self._wall() - r.time_s)
        self._on_reading(r)

    def stats(self) -> dict[str, Any]:
        """The bus as the status shows it: connected, the counters, the outbox, and the age of
        the readings on arrival (from the time they carry to their handling; p50, p99 over the
        latest `_AGES_KEPT`, seconds)."""
        ages = sorted(self._ages_s)

        def pct(q: float) -> float | None:
            return round(ages[min(len(ages) - 1, int(q * len(ages)))], 4) if ages else None

        c = self.counts
        return {
            "connected": self.connected,
            "received": c["received"],
            "readings": c["readings"],
            "repeats": c["repeats"],
            "published": c["published"],
            "dropped": c["dropped"],
            "outbox": self.client.queued,
            "bad": {k[4:]: v for k, v in c.items() if k.startswith("bad:")},
            "reading_age_p50_s": pct(0.50),
            "reading_age_p99_s": pct(0.99),
        }
