"""The ground station's event log: one JSON object per line, appended and flushed as it happens.

Every record has ``event`` and ``t_s`` (the station's link clock) and ``wall`` (UTC ISO time).
The log is the station's memory: a restarted station replays it (`replay`) to learn which round
of the farm it is in (a ``round`` event starts one, with its wall-clock start), which way-points
of which plan are resolved in that round, which AUPs were lost and which missions were
uploaded, and goes on from there. A torn last line (the process died while writing it) is
ignored; any other unreadable line is an error naming the file and the line.
"""

from __future__ import annotations

import datetime as dt
import itertools
import json
import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from gcs.core.errors import InputError

__all__ = ["Journal", "Replay", "replay"]


@dataclass(slots=True)
class Replay:
    """What a log says about the fleet so far."""

    plan_sha256: str | None = None
    round: int = 0  # the round in progress (0: none started yet)
    round_wall: str | None = None  # its start, UTC ISO time
    round_done: bool = False  # every way-point of that round resolved
    resolved: dict[str, set[int]] = field(default_factory=dict)  # plan -> way-points, this round
    uploaded: set[int] = field(default_factory=set)  # sysids with a verified mission
    lost: set[int] = field(default_factory=set)
    starts: int = 0  # how many times a station started on this log
    finished: bool = False
    records: int = 0


def replay(path: Path) -> Replay:
    """Read a station log (a missing file is an empty log)."""
    out = Replay()
    if not path.exists():
        return out
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(
            f"station log {path}: cannot be read ({exc}); fix: check the file"
        ) from None
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or not isinstance(rec.get("event"), str):
                raise ValueError("not an event object")
        except ValueError as exc:
            if number == len(lines):
                break  # torn by a crash while writing: the event did not happen for us
            raise InputError(
                f"station log {path}: line {number} is not an event ({exc}); fix: restore the "
                "file, or move it away to start the farm afresh"
            ) from None
        _apply(out, rec)
    return out


def _apply(out: Replay, rec: dict[str, Any]) -> None:
    out.records += 1
    kind = rec["event"]
    if kind == "start":
        out.starts += 1
        out.plan_sha256 = rec.get("plan_sha256")
        out.finished = False
    elif kind == "round":
        out.round, out.round_wall = int(rec["round"]), rec.get("wall")
        out.resolved = {}
        out.finished = out.round_done = False
    elif kind == "round_done":
        out.round_done = True
    elif kind == "progress":
        plan, lo, hi = rec.get("plan"), rec.get("from"), rec.get("upto")
        if isinstance(plan, str) and isinstance(lo, int) and isinstance(hi, int):
            out.resolved.setdefault(plan, set()).update(range(lo, hi + 1))
    elif kind == "uploaded":
        out.uploaded.add(int(rec["sysid"]))
    elif kind == "lost":
        out.lost.add(int(rec["sysid"]))
    elif kind == "finished":
        out.finished = True


#: How many of the latest records a journal keeps in memory for `Journal.since`.
RECENT = 2000


class Journal:
    """Appends events to the log; each line is flushed and synced before `write` returns.

    Records are numbered in the order written, on from the records already in the file
    (`first_id`: the number of the next one); the latest `RECENT` are kept for `since`."""

    def __init__(self, path: Path, clock_s: Any, first_id: int = 1) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._clock = clock_s
        self._file: TextIO = path.open("a", encoding="utf-8")
        self._ids = itertools.count(first_id)
        self._recent: deque[dict[str, Any]] = deque(maxlen=RECENT)

    @property
    def last_id(self) -> int:
        """The number of the latest record written (0 before any)."""
        return int(self._recent[-1]["id"]) if self._recent else 0

    def since(self, after_id: int, limit: int = 500) -> list[dict[str, Any]]:
        """Up to `limit` records numbered above `after_id`, oldest first, each with its ``id``
        (the latest `RECENT` at most: older ones are in the file)."""
        out = [r for r in self._recent if r["id"] > after_id]
        return out[:limit]

    def write(self, event: str, **fields: Any) -> dict[str, Any]:
        """Log one event now; returns the record, with its number (``id``)."""
        rec: dict[str, Any] = {
            "event": event,
            "t_s": round(float(self._clock()), 3),
            "wall": dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds"),
            **fields,
        }
        self._file.write(json.dumps(rec, allow_nan=False, separators=(",", ":")) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        numbered = {"id": next(self._ids), **rec}
        self._recent.append(numbered)
        return numbered

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._file.closed:
            self._file.close()
