"""Seeded fault injection for one direction of one vehicle's link, in sim time.

Contract: ``push(datagram, now_s)`` offers a datagram; ``pop_due(now_s)`` returns, in release
order, those whose time has come. Each datagram is independently lost with probability
``loss``, duplicated with ``duplicate``, and held back by an extra random delay (so later ones
overtake it) with ``reorder``; every surviving copy is delayed by ``delay_s`` plus up to
``jitter_s``. With all probabilities and delays zero, datagrams pass through in order at once.
Same seed, same inputs -> same outputs.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass

__all__ = ["FaultInjector", "FaultSettings"]


@dataclass(frozen=True, slots=True)
class FaultSettings:
    """Per-direction link faults; probabilities in [0, 1], times in seconds of sim time."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder_window_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            p = getattr(self, name)
            if not (math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ValueError(f"{name}={p} must be a probability within [0, 1]")
        for name in ("delay_s", "jitter_s", "reorder_window_s"):
            t = getattr(self, name)
            if not (math.isfinite(t) and t >= 0.0):
                raise ValueError(f"{name}={t} must be >= 0 seconds")

    @property
    def is_clean(self) -> bool:
        """True when no fault is configured (the fast pass-through path)."""
        return (
            self.loss == 0
            and self.duplicate == 0
            and self.reorder == 0
            and self.delay_s == 0
            and self.jitter_s == 0
        )


class FaultInjector:
    """A lossy, duplicating, reordering, delaying queue of datagrams."""

    __slots__ = ("_heap", "_n", "_rng", "counters", "settings")

    def __init__(self, settings: FaultSettings, rng: random.Random) -> None:
        self.settings = settings
        self._rng = rng
        self._heap: list[tuple[float, int, bytes]] = []
        self._n = 0
        self.counters = {"offered": 0, "lost": 0, "duplicated": 0, "reordered": 0}

    def _schedule(self, data: bytes, release_s: float) -> None:
        self._n += 1
        heapq.heappush(self._heap, (release_s, self._n, data))

    def push(self, data: bytes, now_s: float) -> None:
        """Offer one datagram at sim time now_s."""
        s = self.settings
        self.counters["offered"] += 1
        if s.is_clean:
            self._schedule(data, now_s)
            return
        rng = self._rng
        if s.loss > 0 and rng.random() < s.loss:
            self.counters["lost"] += 1
            return
        copies = 1
        if s.duplicate > 0 and rng.random() < s.duplicate:
            copies = 2
            self.counters["duplicated"] += 1
        for _ in range(copies):
            t = now_s + s.delay_s + (rng.random() * s.jitter_s if s.jitter_s > 0 else 0.0)
            if s.reorder > 0 and rng.random() < s.reorder:
                t += rng.random() * s.reorder_window_s + 1e-6
                self.counters["reordered"] += 1
            self._schedule(data, t)

    def pop_due(self, now_s: float) -> list[bytes]:
        """Datagrams released at or before now_s, in release order."""
        out: list[bytes] = []
        heap = self._heap
        while heap and heap[0][0] <= now_s:
            out.append(heapq.heappop(heap)[2])
        return out

    def __len__(self) -> int:
        return len(self._heap)
