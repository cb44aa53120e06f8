"""Progress of the long commands (`haucs fly`, `demo`, `upload`, `station`): one display for all.

`StatusBoard` keeps one row of text per vehicle (or per farm) and shows it the way command-line
tools do:

- on a terminal (``live``): the rows are redrawn in place (ANSI: cursor up, clear line), at most
  every ``redraw_s`` wall seconds, at once when a row's phase changes, each cut to the terminal
  width so that a long row never wraps and breaks the redraw;
- otherwise (a pipe, a file, a service manager's journal): plain lines, ``PREFIX: row``, one when
  a row's phase or note changes and one every ``log_every_s`` wall seconds while it does not, never
  one per update. The first phase (still waiting for the vehicle) and the last ones
  (``QUIET_PHASES``: the command's own result lines say how it ended) are not logged.

The `*_row` functions turn one command's state into the row's text (pure, for tests); `FlyBoard`
and `UploadBoard` adapt the callbacks of `gcs.flight.fly` and `gcs.flight.upload`. Times are wall
seconds, with vehicle (simulator) seconds beside them, labelled, where ``--speedup`` makes them
differ.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from gcs.flight.fly import FlyStatus
    from gcs.planfile.read import FlyPlan

__all__ = [
    "QUIET_PHASES",
    "FlyBoard",
    "StationBoard",
    "StatusBoard",
    "UploadBoard",
    "duration",
    "fly_row",
    "remaining_flight_s",
    "station_rows",
    "upload_row",
]

#: Phases a plain log does not report: the command's result (or error) line says how it ended,
#: or (discover) nothing has been heard yet.
QUIET_PHASES = frozenset(("done", "failed", "stopped", "landed", "discover"))


def duration(seconds: float | None) -> str:
    """``seconds`` as a short human duration: ``42s``, ``3m05s``, ``2h07m``; ``--`` if unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "--"
    s = round(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


@dataclass(slots=True)
class _Row:
    text: str
    phase: str
    note: str = ""
    logged_phase: str | None = None
    logged_note: str = ""
    logged_s: float = -math.inf


class StatusBoard:
    """Rows of status text on `stream`: live on a terminal, plain log lines otherwise."""

    def __init__(
        self,
        stream: TextIO,
        rows: Sequence[tuple[int, str]],
        *,
        live: bool,
        prefix: str,
        clock: Callable[[], float] = time.monotonic,
        width: Callable[[], int] | None = None,
        redraw_s: float = 0.1,
        log_every_s: float = 30.0,
    ) -> None:
        """`rows`: (key, first text) in display order; `clock`: wall seconds (injected in tests);
        `width`: the terminal's columns (default: `shutil.get_terminal_size`)."""
        self._stream = stream
        self._rows = {key: _Row(text, "") for key, text in rows}
        self._live = live
        self._prefix = prefix
        self._clock = clock
        self._width = width if width is not None else _terminal_columns
        self._redraw_s = redraw_s
        self._log_every_s = log_every_s
        self._drawn = 0
        self._drawn_s = -math.inf

    @property
    def live(self) -> bool:
        """True when the rows are redrawn in place (a terminal)."""
        return self._live

    def set(self, key: int, phase: str, text: str, note: str = "") -> None:
        """Row `key` is now `text`, in `phase` (a change of phase or `note` shows at once)."""
        self.set_rows([(key, phase, text, note)])

    def set_rows(self, rows: Sequence[tuple[int, str, str, str]]) -> None:
        """Several rows (key, phase, text, note) at once: one redraw for all of them."""
        now = self._clock()
        changed = False
        for key, phase, text, note in rows:
            row = self._rows.setdefault(key, _Row(text, phase))
            changed |= phase != row.phase or note != row.note
            row.text, row.phase, row.note = text, phase, note
            if (
                not self._live
                and phase
                and phase not in QUIET_PHASES
                and (
                    phase != row.logged_phase
                    or note != row.logged_note
                    or now - row.logged_s >= self._log_every_s
                )
            ):
                row.logged_phase, row.logged_note, row.logged_s = phase, note, now
                self._stream.write(f"{self._prefix}: {text}\n")
                self._stream.flush()
        if self._live and (changed or now - self._drawn_s >= self._redraw_s):
            self.draw()

    def draw(self) -> None:
        """Redraw every row in place (live only)."""
        if not self._live:
            return
        cols = max(20, self._width() - 1)
        up = f"\x1b[{self._drawn}F" if self._drawn else ""
        self._stream.write(up + "".join(f"\x1b[2K{r.text[:cols]}\n" for r in self._rows.values()))
        self._stream.flush()
        self._drawn = len(self._rows)
        self._drawn_s = self._clock()


def _terminal_columns() -> int:
    import shutil

    return shutil.get_terminal_size((100, 24)).columns


# ---- haucs fly / demo ------------------------------------------------------------------------


def remaining_flight_s(plan: FlyPlan, done: int) -> float:
    """Vehicle seconds left of `plan` once `done` way-points are resolved: the path from the
    last resolved way-point (the first when none is) through the rest to the landing point at
    the plan's cruise speed, plus the dwell of each sample way-point left."""
    pts = [*plan.waypoints_n_e_m[max(0, done - 1) :], plan.land_n_e_m]
    path_m = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    samples_left = sum(1 for k in plan.kinds[done:] if k == "sample")
    return path_m / plan.speed_m_s + samples_left * plan.dwell_s


def fly_row(st: FlyStatus, *, eta_wall_s: float | None, speedup: float = 1.0) -> str:
    """One AUP's row: phase, way-points done/total, ETA (wall), cross-track error, wind
    estimate, the vehicle's clock (labelled), and the last thing it said or the loop noticed."""
    w_n, w_e = st.w_hat_n_e_m_s
    parts = [
        f"{st.name} (sysid {st.sysid}) {st.phase:<9} wp {st.waypoints_done}/{st.waypoints_total}"
        f" ETA {duration(eta_wall_s)}"
    ]
    if math.isfinite(st.cross_track_m):
        parts.append(f"xte {st.cross_track_m:+.2f} m")
    if math.isfinite(w_n) and math.isfinite(w_e):
        parts.append(f"wind ({w_n:+.1f}, {w_e:+.1f}) m/s")
    parts.append(f"vehicle t={st.t_s:.0f} s" + (f" ({speedup:g}x)" if speedup != 1.0 else ""))
    note = getattr(st, "note", "")
    if note:
        parts.append(note)
    return " | ".join(parts)


class FlyBoard:
    """`gcs.flight.fly`'s ``on_status`` on a `StatusBoard`: one row per AUP with its ETA.

    The ETA is `remaining_flight_s` in wall seconds (``/ speedup``), corrected once the AUP has
    tracked for ``learn_s`` of vehicle time by how much longer than planned its flight so far
    took (turns, wind, samples): an AUP that needed 1.5 times the planned time for the way-points
    it did is expected to need 1.5 times it for the rest."""

    def __init__(
        self,
        stream: TextIO,
        plans: Sequence[FlyPlan],
        *,
        live: bool,
        speedup: float = 1.0,
        prefix: str = "haucs fly",
        clock: Callable[[], float] = time.monotonic,
        width: Callable[[], int] | None = None,
        learn_s: float = 20.0,
    ) -> None:
        """`speedup`: vehicle seconds per wall second (``--speedup``), for the wall ETA."""
        self._plans = {p.sysid: p for p in plans}
        self._speedup = speedup
        self._learn_s = learn_s
        self._start: dict[int, tuple[float, float]] = {}  # sysid: (vehicle t, remaining s)
        self.board = StatusBoard(
            stream,
            [(p.sysid, f"{p.name} (sysid {p.sysid}) waiting for its heartbeat") for p in plans],
            live=live,
            prefix=prefix,
            clock=clock,
            width=width,
        )

    def eta_s(self, st: FlyStatus) -> float | None:
        """Wall seconds until `st`'s AUP has landed, or None (not known, or over)."""
        plan = self._plans.get(st.sysid)
        if plan is None or st.phase in QUIET_PHASES:
            return None
        left_s = remaining_flight_s(plan, st.waypoints_done)
        if st.phase in ("track", "sample"):
            t0, left0_s = self._start.setdefault(st.sysid, (st.t_s, left_s))
            planned_s = left0_s - left_s  # the planned time of what it flew since
            if st.t_s - t0 >= self._learn_s and planned_s > 0:
                left_s *= max(1.0, (st.t_s - t0) / planned_s)
        return left_s / self._speedup

    def update(self, st: FlyStatus) -> None:
        """Show `st` (the `on_status` callback of `gcs.flight.fly.fly_fleet`)."""
        self.board.set(
            st.sysid,
            st.phase,
            fly_row(st, eta_wall_s=self.eta_s(st), speedup=self._speedup),
            getattr(st, "note", ""),
        )


# ---- haucs upload ----------------------------------------------------------------------------


def upload_row(name: str, sysid: int, stage: str, fraction: float, items: int) -> str:
    """One vehicle's upload row: stage, items sent and items verified (read back)."""
    sent = items if stage in ("verify", "done") else round(fraction * items)
    verified = items if stage == "done" else (round(fraction * items) if stage == "verify" else 0)
    what = {"discover": "waiting for its heartbeat"}.get(stage, stage)
    return f"{name} (sysid {sysid}) {what:<9} sent {sent}/{items} verified {verified}/{items}"


class UploadBoard:
    """`gcs.flight.upload`'s ``on_progress`` on a `StatusBoard`: items sent / verified per
    vehicle."""

    def __init__(
        self,
        stream: TextIO,
        jobs: Sequence[Any],
        *,
        live: bool,
        prefix: str = "haucs upload",
        clock: Callable[[], float] = time.monotonic,
        width: Callable[[], int] | None = None,
    ) -> None:
        """`jobs`: `gcs.planfile.read.VehicleJob`s (sysid, name, items)."""
        self._jobs = {j.sysid: j for j in jobs}
        self.board = StatusBoard(
            stream,
            [(j.sysid, upload_row(j.name, j.sysid, "discover", 0.0, len(j.items))) for j in jobs],
            live=live,
            prefix=prefix,
            clock=clock,
            width=width,
        )

    def update(self, sysid: int, stage: str, fraction: float) -> None:
        """Show one progress report (the `on_progress` callback of
        `gcs.flight.upload.upload_fleet`)."""
        job = self._jobs[sysid]
        self.board.set(sysid, stage, upload_row(job.name, sysid, stage, fraction, len(job.items)))


# ---- haucs station ---------------------------------------------------------------------------


def station_rows(doc: dict[str, Any]) -> list[tuple[int, str, str]]:
    """(key, phase, text) rows of a station status document (`gcs.station.station.Station.status`):
    key 0 the farm (local time of day, wall time since the station started, simulator time
    when it differs, way-points resolved, wind), then one per AUP (its sysid)."""
    clock = doc.get("time_of_day") or "--:--:--"
    up = f"up {duration(doc.get('elapsed_s'))}"
    if doc.get("elapsed_sim_s") is not None:
        up += f" (sim {duration(doc['elapsed_sim_s'])})"
    farm = [f"station {clock} {up}", f"{doc['resolved']}/{doc['total']} wp"]
    if doc.get("farm_wind_n_m_s") is not None:
        farm.append(f"wind ({doc['farm_wind_n_m_s']:+.1f}, {doc['farm_wind_e_m_s']:+.1f}) m/s")
    if doc.get("protect"):
        farm.append("ON WATER (wind)" + (f", probe {doc['probe']}" if doc.get("probe") else ""))
    phase = "protect" if doc.get("protect") else "run"
    rows = [(0, phase, " | ".join(farm))]
    for a in doc["aups"]:
        what = a["phase"] or a["state"]
        parts = [f"{a['name']} (sysid {a['sysid']}) {what:<9}"]
        if a.get("waypoints_total"):
            parts.append(f"sortie wp {a['waypoints_done']}/{a['waypoints_total']}")
        if a["battery_pct"] is not None:
            parts.append(f"battery {a['battery_pct']}%")
        if a.get("queued_m"):
            parts.append(f"queued {a['queued_m'] / 1000:.2f} km")
        if a.get("charging"):
            parts.append(_charging_text(a["charging"]))
        if a.get("why"):
            parts.append(str(a["why"]))
        rows.append((int(a["sysid"]), f"{a['state']}/{what}", " | ".join(parts)))
    return rows


def _charging_text(c: dict[str, Any]) -> str:
    """What a charging AUP waits for: ``ready in 4m10s (swap), then aup-1[10-19] (10 ponds)``."""
    if c.get("ready_in_s") is not None:
        text = f"ready in {duration(c['ready_in_s'])} ({c['ready_by']})"
    else:
        text = f"no rise in charge yet, gives up in {duration(c.get('gives_up_in_s'))}"
    return text + (f", then {c['next']}" if c.get("next") else "")


class StationBoard:
    """`gcs.station.station.Station`'s ``on_status`` on a `StatusBoard`: the farm, then each AUP."""

    def __init__(
        self,
        stream: TextIO,
        aups: Sequence[tuple[int, str]],
        *,
        live: bool,
        prefix: str = "haucs station",
        clock: Callable[[], float] = time.monotonic,
        width: Callable[[], int] | None = None,
    ) -> None:
        """`aups`: (sysid, name) of each configured AUP, in display order."""
        rows = [(0, "station: starting")] + [
            (sysid, f"{name} (sysid {sysid}) waiting for its heartbeat") for sysid, name in aups
        ]
        self.board = StatusBoard(stream, rows, live=live, prefix=prefix, clock=clock, width=width)

    def update(self, doc: dict[str, Any]) -> None:
        """Show a status document (the station's `on_status` callback)."""
        self.board.set_rows([(key, phase, text, "") for key, phase, text in station_rows(doc)])
