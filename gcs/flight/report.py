"""Flight metrics and pictures (the paper's Fig. 7-8) from `gcs.flight.fly.FlightResult`s.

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

`tracked_mask(result)` says which samples those cross-track metrics count.

`write_report(folder, results)` writes ``metrics.json`` (``{"aups": [...]}``) and per AUP
``<name>-path.png`` (`path_figure`: planned against flown, the main and sample way-points
numbered in flight order where the numbers do not collide, observation way-points unnumbered,
the flight on the path apart from transit, take-off and landing, a legend) and
``<name>-errors.png`` (`errors_figure`: distance to path and cross-track error on the tracked
path only, exactly the samples the RMS and maximum count, with transit and samples shaded
apart; the wind estimate and its mean; against vehicle time).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from gcs.flight.control import ReferencePath
from gcs.flight.fly import FlightResult
from gcs.planfile.plot import DPI, plt, save_png, thin_labels

__all__ = [
    "WIND_SETTLE_S",
    "errors_figure",
    "flight_metrics",
    "path_distances_m",
    "path_figure",
    "tracked_mask",
    "write_report",
]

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


def tracked_mask(result: FlightResult, dist: Sequence[float] | None = None) -> list[bool]:
    """Per sample of `result`: True when it counts in the cross-track metrics (on the tracked
    path, see the module docstring), False in transit (the climb, the leg to the first
    way-point, the way to landing) and while sampling. `dist`: `path_distances_m(result)`
    (metres), when already computed."""
    dist = path_distances_m(result) if dist is None else dist
    t0, t1 = _window(result)
    # The transient of arriving at the first way-point (reached within the acceptance radius,
    # so up to 2 m off) ends when the vehicle is first within SETTLED_M of the path.
    # (A law with a standing error never gets that close: then the transient ends when the
    # next way-point is resolved.)
    settled = next(
        (
            s.t_s
            for s, d in zip(result.samples, dist, strict=True)
            if s.t_s >= t0 and d <= SETTLED_M
        ),
        math.inf,
    )
    settled = min(settled, next((e.t_s for e in result.events if e.index >= 1), math.inf))
    start = max(t0, settled)
    return [start <= s.t_s <= t1 and s.phase != "sample" for s in result.samples]


def flight_metrics(result: FlightResult, *, dist: Sequence[float] | None = None) -> dict[str, Any]:
    """The metrics of one flight (see the module docstring); `dist`:
    `path_distances_m(result)` (metres), when already computed."""
    dist = path_distances_m(result) if dist is None else dist
    on_lines = [d for d, k in zip(dist, tracked_mask(result, dist), strict=True) if k]
    rms = math.sqrt(sum(d * d for d in on_lines) / len(on_lines)) if on_lines else None
    mx = max(on_lines) if on_lines else None
    w_n = w_e = None
    if result.tracking_t_s is not None:
        late = [
            s
            for s in result.samples
            if s.t_s >= result.tracking_t_s + WIND_SETTLE_S
            and math.isfinite(s.w_hat_n_m_s)
            and s.phase == "track"
        ]
        if late:
            w_n = sum(s.w_hat_n_m_s for s in late) / len(late)
            w_e = sum(s.w_hat_e_m_s for s in late) / len(late)
    indices = [e.index for e in result.events if e.reached]
    in_order = indices == sorted(set(indices))
    flight_time = (
        result.landed_t_s - result.takeoff_t_s
        if result.landed_t_s is not None and result.takeoff_t_s is not None
        else None
    )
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
        err = [
            abs(samples[i].cross_track_m) if math.isfinite(samples[i].cross_track_m) else dist[i]
            for i in idx
        ]
        peak = max(err, default=0.0)
        back: float | None = None
        off = False
        for i, e in zip(idx, err, strict=True):
            if e > _DRIFT_SEEN_M:
                off = True
            elif off and e <= BACK_WITHIN_M:
                back = samples[i].t_s - notice.t_s
                break
        out.append(
            {
                "t_s": _round(notice.t_s, 2),
                "text": notice.text.removeprefix("vehicle: "),
                "peak_m": _round(peak, 2),
                "back_within_1m_s": _round(back, 2),
            }
        )
    return out


def write_report(folder: Path, results: Sequence[FlightResult]) -> list[Path]:
    """Write metrics.json and the pictures into `folder` (created); returns the files."""
    folder.mkdir(parents=True, exist_ok=True)
    dists = [path_distances_m(r) for r in results]  # the costly part, once per flight
    metrics = [flight_metrics(r, dist=d) for r, d in zip(results, dists, strict=True)]
    written = [folder / "metrics.json"]
    written[0].write_text(json.dumps({"aups": metrics}, indent=2, allow_nan=False) + "\n")
    for r, d in zip(results, dists, strict=True):
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in r.name)
        for suffix, make in (("path", path_figure), ("errors", errors_figure)):
            target = folder / f"{safe}-{suffix}.png"
            save_png(make(r, dist=d), target)
            written.append(target)
    return written


# ---- pictures --------------------------------------------------------------------------------

_TRANSIT = "transit: climb, to the first way-point, to landing (not scored)"
_SAMPLING = "sampling at a pond (not scored)"


def _spans(t: Sequence[float], flags: Sequence[bool]) -> list[tuple[float, float]]:
    """The runs of True in `flags` as (start, end) times: from the run's first sample to the
    sample after its last (so consecutive runs leave no gap)."""
    spans: list[tuple[float, float]] = []
    start: float | None = None
    for i, f in enumerate(flags):
        if f and start is None:
            start = t[i]
        elif not f and start is not None:
            spans.append((start, t[i]))
            start = None
    if start is not None:
        spans.append((start, t[-1]))
    return spans


def _only(values: Sequence[float], keep: Sequence[bool]) -> list[float]:
    """`values` where `keep`, NaN elsewhere (a plotted line breaks there)."""
    return [v if k else math.nan for v, k in zip(values, keep, strict=True)]


def errors_figure(r: FlightResult, *, dist: Sequence[float] | None = None) -> Figure:
    """The error picture of one flight against vehicle time (s): the distance to the planned
    path (m) and the controller's signed cross-track error to its current leg (m), both on the
    tracked path only (the samples the RMS and maximum of `flight_metrics` count, drawn as
    lines), with transit and sampling shaded apart; below, the adaptive wind estimate (m/s)
    and its mean as in metrics.json. `dist`: `path_distances_m(r)`, when already computed.
    The caller closes the figure (`gcs.planfile.plot.save_png`)."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), dpi=DPI, sharex=True, layout="constrained")
    t = [s.t_s for s in r.samples]
    dist = path_distances_m(r) if dist is None else dist
    scored = tracked_mask(r, dist)
    m = flight_metrics(r, dist=dist)
    a1.plot(t, _only(dist, scored), color="C0", lw=1, label="distance to the planned path")
    a1.plot(
        t,
        _only([s.cross_track_m for s in r.samples], scored),
        color="C1",
        lw=0.8,
        label="cross-track to the current leg (signed)",
    )
    rms, mx = m["rms_cross_track_m"], m["max_cross_track_m"]
    if rms is not None:
        a1.axhline(rms, color="0.25", ls="--", lw=0.8, label=f"RMS {rms:.2f} m, max {mx:.2f} m")
    else:
        a1.text(
            0.5,
            0.5,
            "no sample on the tracked path",
            transform=a1.transAxes,
            ha="center",
            va="center",
            color="0.4",
        )
    transit = _spans(
        t, [not k and s.phase != "sample" for k, s in zip(scored, r.samples, strict=True)]
    )
    sampling = _spans(t, [s.phase == "sample" for s in r.samples])
    for ax in (a1, a2):
        for k, (ta, tb) in enumerate(transit):
            ax.axvspan(
                ta,
                tb,
                color="0.88",
                zorder=0,
                lw=0,
                label=_TRANSIT if ax is a1 and k == 0 else None,
            )
        for k, (ta, tb) in enumerate(sampling):
            ax.axvspan(
                ta,
                tb,
                color="#d8f0d8",
                zorder=0,
                lw=0,
                label=_SAMPLING if ax is a1 and k == 0 else None,
            )
    a1.set_ylabel("error on the tracked path (m)")
    for key, colour, label in (("n", "C0", "north"), ("e", "C1", "east")):
        a2.plot(
            t,
            [getattr(s, f"w_hat_{key}_m_s") for s in r.samples],
            color=colour,
            lw=1,
            label=f"wind estimate {label}",
        )
        mean = m[f"wind_estimate_{key}_m_s"]
        if mean is not None:
            a2.axhline(
                mean,
                color=colour,
                ls=":",
                lw=1.2,
                label=f"mean {label} {mean:+.2f} m/s (from {WIND_SETTLE_S:g} s in)",
            )
    a2.set_ylabel("wind estimate (m/s)")
    a2.set_xlabel("vehicle time (s)")
    for ax in (a1, a2):  # above the data, never on it
        ax.legend(
            loc="lower left",
            bbox_to_anchor=(0.0, 1.0),
            ncol=2,
            fontsize=7.5,
            frameon=False,
            borderaxespad=0.2,
        )
    fig.suptitle(f"{r.name} ({r.controller}, {r.outcome}): tracking error and wind estimate")
    return fig


def path_figure(r: FlightResult, *, dist: Sequence[float] | None = None) -> Figure:
    """The planned against the flown path of one flight, (east, north) metres in the plan's
    frame: main (and sample) way-points numbered in flight order (labels that would collide
    are left out), observation way-points unnumbered, the flight scored on the path apart
    from transit, take-off and the end, a legend beside the map. `dist`: as for
    `errors_figure`. The caller closes the figure."""
    fig, ax = plt.subplots(figsize=(8.5, 6.5), dpi=DPI)
    ax.plot(
        [p[1] for p in r.waypoints_n_e_m],
        [p[0] for p in r.waypoints_n_e_m],
        "-",
        color="0.65",
        lw=2.5,
        label="planned path",
        zorder=1,
    )
    scored = tracked_mask(r, dist)
    east = [s.east_m for s in r.samples]
    north = [s.north_m for s in r.samples]
    # The unscored line keeps the samples next to each scored run, so the two lines join.
    near = [
        not (k and (i == 0 or scored[i - 1]) and (i + 1 == len(scored) or scored[i + 1]))
        for i, k in enumerate(scored)
    ]
    ax.plot(
        _only(east, near),
        _only(north, near),
        "--",
        color="C0",
        lw=0.9,
        alpha=0.6,
        label="flown in transit (not scored)",
        zorder=2,
    )
    ax.plot(
        _only(east, scored),
        _only(north, scored),
        "-",
        color="C0",
        lw=1.1,
        label=f"flown on the path ({r.controller})",
        zorder=2,
    )
    marks = {
        "main": ("s", 5, "main way-points (numbered in flight order)"),
        "sample": ("*", 10, "sample points (numbered in flight order)"),
        "observation": ("o", 2.5, "observation way-points"),
    }
    for kind, (marker, size, label) in marks.items():
        pts = [p for p, k in zip(r.waypoints_n_e_m, r.kinds, strict=True) if k == kind]
        if pts:
            colour = "C2" if kind == "observation" else "C3"
            ax.plot(
                [p[1] for p in pts],
                [p[0] for p in pts],
                marker,
                color=colour,
                ms=size,
                ls="none",
                label=label,
                zorder=3,
            )
    if r.samples:
        first, last = r.samples[0], r.samples[-1]
        ax.plot(
            first.east_m,
            first.north_m,
            "^",
            color="green",
            ms=10,
            ls="none",
            label="take-off",
            zorder=4,
        )
        ax.plot(
            last.east_m,
            last.north_m,
            "v",
            color="black",
            mfc="none",
            ms=10,
            ls="none",
            label="landing" if r.ok else f"last position ({r.outcome})",
            zorder=4,
        )
    numbered = [p for p, k in zip(r.waypoints_n_e_m, r.kinds, strict=True) if k != "observation"]
    labels = [
        ax.annotate(
            str(k + 1),
            (e, n),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=8,
            fontweight="bold",
            color="C3",
            zorder=5,
        )
        for k, (n, e) in enumerate(numbered)
    ]
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0.0)
    ax.set_title(f"{r.name}: planned vs flown ({r.outcome})")
    # The first and the last way-point keep their numbers; the others where there is room.
    thin_labels([*labels[:1], *labels[-1:], *labels[1:-1]] if len(labels) > 1 else labels, fig)
    return fig
