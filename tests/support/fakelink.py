"""An in-memory, seeded, lossy MAVLink link on a fake clock, for protocol tests.

Messages are really packed (MAVLink 2, with the sender's sysid/compid) and parsed again, so the
receiver sees what it would see from a socket: float32 rounding, `get_srcSystem()` and
`get_srcComponent()`. Faults are drawn from the `random.Random` passed in; nothing reads a clock.
`Pipe` is the only such link in the tests (`fake_vehicle.Sim` joins its GCS and vehicle with two).
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2


@dataclass
class FakeClock:
    """Sim time in seconds; only `advance` moves it."""

    now_s: float = 0.0

    def advance(self, dt_s: float) -> float:
        self.now_s += dt_s
        return self.now_s


@dataclass(frozen=True, slots=True)
class Faults:
    """Per-direction faults: probabilities per message and delays in seconds."""

    loss: float = 0.0
    duplicate: float = 0.0
    latency_s: float = 0.005
    jitter_s: float = 0.0  # extra uniform delay in [0, jitter_s): reorders messages
    outage_rate_hz: float = 0.0  # outages (everything lost) start at this Poisson rate...
    outage_s: float = 0.0  # ...and last this long: the bursts a radio link really has


@dataclass
class Pipe:
    """One direction of a link: `put` at the sender, `poll` at the receiver (the one in-memory
    link of the protocol tests: `fake_vehicle.Sim` and the mission store's rig use it).

    Every message put is kept in `sent` and packed with the sender's ids, so it takes a MAVLink
    sequence number even when it is then lost, as on a radio. `cut` drops everything (a link
    cut), `drop_if(msg)` scripts a fault; otherwise `faults` decide. Draws from `rng` are made
    only for a fault that is on, in this order: the outage schedule, then per message duplicate,
    then per copy loss and, for a copy not lost, jitter (jitter reorders).
    """

    src_sysid: int
    src_compid: int
    rng: random.Random
    faults: Faults = field(default_factory=Faults)
    cut: bool = False
    drop_if: Callable[[Any], bool] | None = None
    sent: list[Any] = field(default_factory=list)  # every message put, for assertions
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    _order: int = 0
    _outage_until_s: float = -1.0
    _next_outage_s: float = math.inf

    def __post_init__(self) -> None:
        if self.faults.outage_rate_hz > 0.0:
            self._next_outage_s = self.rng.expovariate(self.faults.outage_rate_hz)
        self._encoder = mavlink2.MAVLink(
            None, srcSystem=self.src_sysid, srcComponent=self.src_compid
        )
        self._decoder = mavlink2.MAVLink(None)

    def put(self, msg: Any, now_s: float) -> None:
        self.sent.append(msg)
        frame = bytes(msg.pack(self._encoder))
        if self.cut or (self.drop_if is not None and self.drop_if(msg)) or self._in_outage(now_s):
            return
        f = self.faults
        copies = 2 if f.duplicate and self.rng.random() < f.duplicate else 1
        for _ in range(copies):
            if f.loss and self.rng.random() < f.loss:
                continue
            delay_s = f.latency_s + (self.rng.random() * f.jitter_s if f.jitter_s else 0.0)
            self._order += 1
            heapq.heappush(self._queue, (now_s + delay_s, self._order, frame))

    def _in_outage(self, now_s: float) -> bool:
        while now_s >= self._next_outage_s:
            self._outage_until_s = self._next_outage_s + self.faults.outage_s
            self._next_outage_s = self._outage_until_s + self.rng.expovariate(
                self.faults.outage_rate_hz
            )
        return now_s < self._outage_until_s

    def next_due_s(self) -> float | None:
        """When the next message arrives (None: nothing in flight)."""
        return self._queue[0][0] if self._queue else None

    def poll(self, now_s: float) -> list[Any]:
        """Messages due by now_s, in arrival order."""
        out = []
        while self._queue and self._queue[0][0] <= now_s:
            _, _, frame = heapq.heappop(self._queue)
            out.append(self._decoder.decode(bytearray(frame)))
        return out


def loopback(msg: Any, src_sysid: int = 255, src_compid: int = 190) -> Any:
    """`msg` packed as sent by (src_sysid, src_compid) and parsed again, as a receiver sees it."""
    encoder = mavlink2.MAVLink(None, srcSystem=src_sysid, srcComponent=src_compid)
    return mavlink2.MAVLink(None).decode(bytearray(msg.pack(encoder)))
