"""Flight metrics and pictures (the paper's Fig. 7-8) from `gcs.fly.FlightResult`s.

Contract
--------
`flight_metrics(result)` returns one JSON-ready dict per AUP:

- ``rms_cross_track_m`` / ``max_cross_track_m``: the distance from each flown position to the
  planned path (the polyline of main + observation way-points, or of the sample points), over
  the coverage lines only: from the moment the first way-point was resolved (reached or
  missed) and the vehicle was then first within 0.5 m of the path (the end of the initial
  transient; or the next way-point, if earlier) until the last way-point was resolved; the
  samples themselves (phase ``sample``) are left out, so for a sampling flight it is the
  transit between sample points (None with one pond). The same definition for every
  controller, AUTO included, so the comparison is fair; it also counts overshoot past a
  corner, which a leg-line error would not.
- ``wind_estimate_n_m_s`` / ``wind_estimate_e_m_s``: mean of the adaptive estimate from 30 s
  after tracking started (None for AUTO, which has no estimate of ours).
- ``waypoints_reached`` (in order, each at most once) / ``waypoints_total``; ``in_order``.
- ``samples_done`` (samples that held the whole dwell) / ``samples_total`` (way-points of kind
  ``sample``; both 0 for coverage).
- ``flight_time_s``: take-off command to touch-down (vehicle time).
- ``recoveries``: for every scripted drift the vehicle announced (STATUSTEXT "Drift ..."):
  the peak cross-track error to the current leg (the controller's; a push from a corner onto
  the neighbouring line is far from the leg but near the polyline) and the time from the
  announcement until back within 1 m, up to the next drift or the end of the lines.
- setpoint statistics and the outcome.

`write_report(folder, results)` writes ``metrics.json`` (``{"aups": [...]}``) and per AUP
``<name>-path.png`` (planned against flown, way-points numbered: main and sample in bold,
observation small) and ``<name>-errors.png`` (distance to path and cross-track error, and the
wind estimate, against time).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs.control import ReferencePath
from gcs.fly import FlightResult

__all__ = ["WIND_SETTLE_S", "flight_metrics", "path_distances_m", "write_report"]

WIND_SETTLE_S = 30.0  # the estimate is judged from this long after tracking started
BACK_WITHIN_M = 1.0
SETTLED_M = 0.5
_DRIFT_SEEN_M = 3.0  # a drift counts as "off the path" beyond this


def path_distances_m(result: FlightResult) -> list[float]:
    """Distance of every sample from the planned path (metres); a one-pond sampling plan's
    path is its one point."""
    pts = result.waypoints_n_e_m
    if len(pts) == 1:
        return [math.hypot(s.north_m - pts[0][0], s.east_m - pts[0][1]) for s in result.samples]
    path = ReferencePath.build(pts)  # the kinds do not change a distance
    return [path.distance_m((s.north_m, s.east_m)) for s in result.samples]


def _window(result: FlightResult) -> tuple[float, float]:
    # Resolved way-points, reached or missed: a law with a standing error misses them all
    # (never within the acceptance radius) but still flies the lines.
    reached = list(result.events)
    if not reached:
        return (math.inf, -math.inf)
    first = next((e.t_s for e in reached if e.index == 0), reached[0].t_s)
    last_index = len(result.waypoints_n_e_m) - 1
    last = next((e.t_s for e in reached if e.index == last_index), reached[-1].t_s)
    return first, last


def _round(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, nd)


def flight_metrics(result: FlightResult) -> dict[str, Any]:
    """The metrics of one flight (see the module docstring)."""
    dist = path_distances_m(result)
    t0, t1 = _window(result)
    # The transient of arriving at the first way-point (reached within the acceptance radius,
    # so up to 2 m off) ends when the vehicle is first within SETTLED_M of the path.
    # (A law with a standing error never gets that close: then the transient ends when the
    # next way-point is resolved.)
    settled = next((s.t_s for s, d in zip(result.samples, dist, strict=True)
                    if s.t_s >= t0 and d <= SETTLED_M), math.inf)
    settled = min(settled, next((e.t_s for e in result.events if e.index >= 1), math.inf))
    on_lines = [d for s, d in zip(result.samples, dist, strict=True)
                if max(t0, settled) <= s.t_s <= t1 and s.phase != "sample"]
    rms = math.sqrt(sum(d * d for d in on_lines) / len(on_lines)) if on_lines else None
    mx = max(on_lines) if on_lines else None
    w_n = w_e = None
    if result.tracking_t_s is not None:
        late = [s for s in result.samples if s.t_s >= result.tracking_t_s + WIND_SETTLE_S
                and math.isfinite(s.w_hat_n_m_s) and s.phase == "track"]
        if late:
            w_n = sum(s.w_hat_n_m_s for s in late) / len(late)
            w_e = sum(s.w_hat_e_m_s for s in late) / len(late)
    indices = [e.index for e in result.events if e.reached]
    in_order = indices == sorted(set(indices))
    flight_time = (result.landed_t_s - result.takeoff_t_s
                   if result.landed_t_s is not None and result.takeoff_t_s is not None else None)
    return {
        "name": result.name,
        "sysid": result.sysid,
        "controller": result.controller,
        "flavour": result.flavour,
        "outcome": result.outcome,
        "message": result.message,
        "rms_cross_track_m": _round(rms),
        "max_cross_track_m": _round(mx),
        "wind_estimate_n_m_s": _round(w_n),
        "wind_estimate_e_m_s": _round(w_e),
        "waypoints_reached": len(set(indices)),
        "waypoints_total": len(result.waypoints_n_e_m),
        "in_order": in_order,
        "samples_done": sum(1 for p in result.pond_samples if p.complete),
        "samples_total": result.kinds.count("sample"),
        "flight_time_s": _round(flight_time, 2),
        "recoveries": _recoveries(result, dist),
        "setpoints_sent": result.setpoints_sent,
        "setpoints_late": result.setpoints_late,
        "max_setpoint_gap_s": _round(result.max_setpoint_gap_s),
        "samples": len(result.samples),
    }


def _recoveries(result: FlightResult, dist: Sequence[float]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    drifts = [n for n in result.notices if n.text.startswith("vehicle: Drift")]
    samples = result.samples
    _, t_end = _window(result)
    for k, notice in enumerate(drifts):
        t_next = min(drifts[k + 1].t_s if k + 1 < len(drifts) else math.inf, t_end)
        idx = [i for i, s in enumerate(samples) if notice.t_s <= s.t_s < t_next]
        err = [abs(samples[i].cross_track_m) if math.isfinite(samples[i].cross_track_m)
               else dist[i] for i in idx]
        peak = max(err, default=0.0)
        back: float | None = None
        off = False
        for i, e in zip(idx, err, strict=True):
            if e > _DRIFT_SEEN_M:
                off = True
            elif off and e <= BACK_WITHIN_M:
                back = samples[i].t_s - notice.t_s
                break
        out.append({"t_s": _round(notice.t_s, 2), "text": notice.text.removeprefix("vehicle: "),
                    "peak_m": _round(peak, 2), "back_within_1m_s": _round(back, 2)})
    return out


def write_report(folder: Path, results: Sequence[FlightResult]) -> list[Path]:
    """Write metrics.json and the pictures into `folder` (created); returns the files."""
    folder.mkdir(parents=True, exist_ok=True)
    metrics = [flight_metrics(r) for r in results]
    written = [folder / "metrics.json"]
    written[0].write_text(json.dumps({"aups": metrics}, indent=2, allow_nan=False) + "\n")
    for r in results:
        written += _pictures(folder, r)
    return written


def _pictures(folder: Path, r: FlightResult) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in r.name)
    fig, ax = plt.subplots(figsize=(7, 6))
    pe = [p[1] for p in r.waypoints_n_e_m]
    pn = [p[0] for p in r.waypoints_n_e_m]
    ax.plot(pe, pn, "-", color="0.6", lw=2, label="planned")
    ax.plot([s.east_m for s in r.samples], [s.north_m for s in r.samples], "-", color="C0",
            lw=1, label=f"flown ({r.controller})")
    main = 0
    for i, ((n, e), kind) in enumerate(zip(r.waypoints_n_e_m, r.kinds, strict=True)):
        if kind in ("main", "sample"):
            main += 1
            ax.plot(e, n, "s", color="C3", ms=6)
            ax.annotate(str(main), (e, n), textcoords="offset points", xytext=(4, 4),
                        fontsize=9, fontweight="bold", color="C3")
        else:
            ax.plot(e, n, "o", color="C2", ms=3)
            ax.annotate(str(i + 1), (e, n), textcoords="offset points", xytext=(3, -9),
                        fontsize=6, color="C2")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    ax.set_title(f"{r.name}: planned vs flown ({r.outcome})")
    path_png = folder / f"{safe}-path.png"
    fig.savefig(path_png, dpi=110, bbox_inches="tight")
    plt.close(fig)

    dist = path_distances_m(r)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = [s.t_s for s in r.samples]
    a1.plot(t, dist, color="C0", lw=1, label="distance to path")
    a1.plot(t, [s.cross_track_m for s in r.samples], color="C1", lw=0.8,
            label="cross-track (current leg)")
    a1.set_ylabel("error (m)")
    a1.legend(loc="upper right")
    a2.plot(t, [s.w_hat_n_m_s for s in r.samples], color="C0", label="wind estimate north")
    a2.plot(t, [s.w_hat_e_m_s for s in r.samples], color="C1", label="wind estimate east")
    a2.set_ylabel("m/s")
    a2.set_xlabel("vehicle time (s)")
    a2.legend(loc="lower right")
    fig.suptitle(f"{r.name} ({r.controller}): tracking error and wind estimate")
    err_png = folder / f"{safe}-errors.png"
    fig.savefig(err_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [path_png, err_png]
