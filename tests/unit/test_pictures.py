"""The pictures a user reads at a glance: what `plan.png` and the report's pictures contain,
read from the matplotlib figures (titles, legend entries, label and marker boxes on the
renderer), not from the PNG bytes."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.transforms import Bbox

from gcs.flight.control import WaypointEvent
from gcs.flight.fly import FlightResult, FlightSample
from gcs.flight.report import errors_figure, flight_metrics, path_figure, write_report
from gcs.planfile.plot import plan_figure, plt, thin_labels
from gcs.planning.farm import load_farm
from gcs.planning.plan import FarmPlan, PlanParams
from gcs.planning.planner import plan_farm
from tests.conftest import MISSIONS


@pytest.fixture
def figures() -> Iterator[list[Figure]]:
    """Figures made by a test, closed after it."""
    made: list[Figure] = []
    yield made
    for fig in made:
        plt.close(fig)


def _renderer(fig: Figure) -> Any:
    fig.canvas.draw()
    return fig.canvas.get_renderer()  # type: ignore[attr-defined]


def _visible_text_boxes(fig: Figure, ax: Any) -> list[Bbox]:
    r = _renderer(fig)
    return [t.get_window_extent(r) for t in ax.texts if t.get_visible() and t.get_text()]


def _no_two_overlap(boxes: list[Bbox]) -> bool:
    return not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])


def _legend_texts(ax: Any) -> list[str]:
    legend = ax.get_legend()
    assert legend is not None
    return [t.get_text() for t in legend.get_texts()]


# ---- plan.png -----------------------------------------------------------------------------------


PLANS = {
    "paper-3-aups": ("paper_wind_case_farm", {"aups": 3, "swath_m": 60.0}),
    "l-shaped-2-aups": ("al_auburn_l_shaped_pond", {"aups": 2}),
    "60-ponds-sampling": ("lh_farm_60_ponds", {"aups": 2, "mode": "sampling"}),
}


@pytest.fixture(scope="module", params=sorted(PLANS))
def farm_plan(request: pytest.FixtureRequest) -> FarmPlan:
    stem, params = PLANS[request.param]
    return plan_farm(load_farm(MISSIONS / f"{stem}.geojson"), PlanParams(**params))


def _furniture_box(fig: Figure, ax: Any) -> Bbox:
    r = _renderer(fig)
    parts = [a for a in ax.get_children() if a.get_gid() == "map-furniture"]
    assert len(parts) == 3  # the bar, its label, the north arrow
    return Bbox.union([a.get_window_extent(r) for a in parts])


def _marker_lines(ax: Any) -> list[Line2D]:
    return [
        ln
        for ln in ax.get_lines()
        if ln.get_gid() != "map-furniture" and ln.get_marker() not in (None, "None", "")
    ]


def test_plan_title_is_the_fleets_and_the_legend_has_every_aup(
    farm_plan: FarmPlan, figures: list[Figure]
) -> None:
    fig = plan_figure(farm_plan)
    figures.append(fig)
    ax = fig.axes[0]
    title = ax.get_title()
    k = len(farm_plan.aups)
    assert Path(farm_plan.farm.source).stem in title
    assert f"{len(farm_plan.farm.ponds)} pond(s), {k} AUP(s)" in title
    entries = _legend_texts(ax)
    for aup in farm_plan.aups:
        mine = [e for e in entries if e.startswith(f"{aup.name}: ")]
        assert len(mine) == 1, entries
        assert f"{aup.path_length_m / 1000:.2f} km" in mine[0]
        assert f"~{aup.duration_s / 60:.0f} min" in mine[0]
    for marker in ("take-off", "landing"):
        assert marker in entries
    if farm_plan.sampling is None:
        total = sum(a.path_length_m for a in farm_plan.aups) / 1000
        longest = max(farm_plan.aups, key=lambda a: a.duration_s)
        assert f"{total:.2f} km of flight in all" in title
        assert f"~{longest.duration_s / 60:.0f} min for the longest AUP ({longest.name})" in title
        assert "main way-points (AUP colour)" in entries
        assert "observation way-points" in entries
        assert "transit: take-off, area to area, landing" in entries
    else:
        assert f"round ~{farm_plan.sampling.round_s / 60:.0f} min" in title
        assert "sample points (AUP colour)" in entries
    # The legend sits beside the map, never on it.
    r = _renderer(fig)
    assert not ax.get_legend().get_window_extent(r).overlaps(ax.get_window_extent(r))


def test_scale_bar_and_north_arrow_cover_no_marker(
    farm_plan: FarmPlan, figures: list[Figure]
) -> None:
    fig = plan_figure(farm_plan)
    figures.append(fig)
    ax = fig.axes[0]
    furniture = _furniture_box(fig, ax)
    assert ax.get_window_extent(_renderer(fig)).contains(*furniture.p0)
    r = _renderer(fig)
    takeoffs = [ln for ln in ax.get_lines() if ln.get_gid() == "take-off"]
    assert len(takeoffs) == len(farm_plan.aups)
    for ln in takeoffs:
        assert not ln.get_window_extent(r).overlaps(furniture)
    for ln in _marker_lines(ax):  # no marker of any kind under the bar, label or arrow
        xy = ax.transData.transform(np.column_stack([ln.get_xdata(), ln.get_ydata()]))
        assert not furniture.count_contains(xy), ln.get_label()


def test_plan_labels_do_not_collide(farm_plan: FarmPlan, figures: list[Figure]) -> None:
    fig = plan_figure(farm_plan)
    figures.append(fig)
    ax = fig.axes[0]
    ids = [t for t in ax.texts if t.get_gid() != "map-furniture"]
    assert any(t.get_visible() for t in ids)
    boxes = _visible_text_boxes(fig, ax)
    assert _no_two_overlap(boxes)


def test_a_farm_filling_every_corner_gets_a_band_for_the_scale_bar(figures: list[Figure]) -> None:
    plan = plan_farm(
        load_farm(MISSIONS / "paper_wind_case_farm.geojson"), PlanParams(aups=3, swath_m=60.0)
    )
    fig = plan_figure(plan)
    figures.append(fig)
    ax = fig.axes[0]
    lowest = min(y for a in plan.aups for _, y in a.path_m)
    furniture = _furniture_box(fig, ax)
    top = ax.transData.inverted().transform((furniture.x1, furniture.y1))[1]
    assert top < lowest  # below everything drawn


def test_a_free_corner_is_used_as_it_is(figures: list[Figure]) -> None:
    plan = plan_farm(
        load_farm(MISSIONS / "lh_farm_60_ponds.geojson"), PlanParams(aups=2, mode="sampling")
    )
    fig = plan_figure(plan)
    figures.append(fig)
    ax = fig.axes[0]
    lowest = min(p.polygon_m.bounds[1] for p in plan.farm.ponds)
    assert ax.get_ylim()[0] > lowest - 0.1 * (ax.get_ylim()[1] - lowest)  # no band added


# ---- the report's pictures ---------------------------------------------------------------------


def _flight(mains: int = 12, spacing_m: float = 2.0) -> FlightResult:
    """A synthetic flight: take-off 500 m west of a lawnmower of `mains` main way-points
    (`spacing_m` apart across the lines, 40 m lines, an observation point mid-line), the lines
    flown 0.3 m to one side at 1 s per metre, back to take-off."""
    wps: list[tuple[float, float]] = []
    kinds: list[str] = []
    for k in range(mains // 2):
        e = k * spacing_m
        n_a, n_b = (0.0, 40.0) if k % 2 == 0 else (40.0, 0.0)
        wps += [(n_a, e), ((n_a + n_b) / 2, e), (n_b, e)]
        kinds += ["main", "observation", "main"]
    samples: list[FlightSample] = []
    t = 0.0

    def fly_to(n0: float, e0: float, n1: float, e1: float, off: float) -> None:
        nonlocal t
        steps = max(int(math.hypot(n1 - n0, e1 - e0)), 1)
        for i in range(steps):
            f = i / steps
            samples.append(
                FlightSample(
                    t,
                    n0 + f * (n1 - n0),
                    e0 + f * (e1 - e0) + off,
                    7.0,
                    "track",
                    off,
                    1.0,
                    -2.0,
                    0.0,
                    0.0,
                )
            )
            t += 1.0

    home = (0.0, -500.0)
    fly_to(*home, *wps[0], 0.0)
    events = []
    for i, (a, b) in enumerate(itertools.pairwise(wps)):
        events.append(WaypointEvent(i, kinds[i], t, True))
        fly_to(*a, *b, 0.3 if a[1] == b[1] else 0.0)
    events.append(WaypointEvent(len(wps) - 1, kinds[-1], t, True))
    fly_to(*wps[-1], *home, 0.0)
    samples.append(
        FlightSample(t, *home, 0.0, "land", math.nan, math.nan, math.nan, math.nan, math.nan)
    )
    return FlightResult(
        1,
        "aup-1",
        "smc",
        "px4",
        "landed",
        "done",
        tuple(wps),
        tuple(kinds),
        tuple(samples),
        tuple(events),
        (),
        0.0,
        0.0,
        t,
        len(samples),
        0,
        0.04,
    )


def test_errors_picture_shows_the_tracked_error_only_with_transit_shaded_apart(
    figures: list[Figure],
) -> None:
    r = _flight()
    m = flight_metrics(r)
    assert m["max_cross_track_m"] < 0.5  # the 500 m transit legs are not scored
    fig = errors_figure(r)
    figures.append(fig)
    err, wind = fig.axes
    assert err.get_ylim()[1] < 2.0  # scaled to the real error, not to the transit
    plotted = np.concatenate(
        [ln.get_ydata() for ln in err.get_lines() if ln.get_label().startswith("distance")]
    )
    assert np.nanmax(plotted) == pytest.approx(m["max_cross_track_m"], abs=1e-3)
    entries = _legend_texts(err)
    assert f"RMS {m['rms_cross_track_m']:.2f} m, max {m['max_cross_track_m']:.2f} m" in entries
    transit = [e for e in entries if e.startswith("transit")]
    assert transit == ["transit: climb, to the first way-point, to landing (not scored)"]
    spans = [p for p in err.patches if p.get_label() and not p.get_label().startswith("_")]
    assert spans  # the first span carries the label; every span is drawn on both panels
    assert len(err.patches) == len(wind.patches) == 2  # to the lines, and back
    assert any(e.startswith("mean north +1.00 m/s") for e in _legend_texts(wind))
    r_ = _renderer(fig)
    for ax in (err, wind):  # legends above the panels, not on the data
        assert not ax.get_legend().get_window_extent(r_).overlaps(ax.get_window_extent(r_))


def test_path_picture_numbers_main_waypoints_without_collisions(figures: list[Figure]) -> None:
    r = _flight(mains=40, spacing_m=1.5)  # way-points too close for every number
    fig = path_figure(r)
    figures.append(fig)
    ax = fig.axes[0]
    numbers = [t for t in ax.texts if t.get_text().isdigit()]
    assert len(numbers) == r.kinds.count("main")  # observation points are not numbered
    shown = [t for t in numbers if t.get_visible()]
    assert 2 <= len(shown) < len(numbers)  # thinned
    assert {"1", str(len(numbers))} <= {t.get_text() for t in shown}  # first and last kept
    assert _no_two_overlap(_visible_text_boxes(fig, ax))
    entries = _legend_texts(ax)
    for entry in (
        "planned path",
        "flown in transit (not scored)",
        "flown on the path (smc)",
        "main way-points (numbered in flight order)",
        "observation way-points",
        "take-off",
        "landing",
    ):
        assert entry in entries


def test_thin_labels_keeps_the_first_of_colliding_labels(figures: list[Figure]) -> None:
    fig, ax = plt.subplots()
    figures.append(fig)
    texts = [ax.text(0.1, 0.5, "first"), ax.text(0.11, 0.5, "second"), ax.text(0.8, 0.5, "far")]
    kept = thin_labels(texts, fig)
    assert [t.get_text() for t in kept] == ["first", "far"]
    assert not texts[1].get_visible()


def test_write_report_writes_metrics_and_both_pictures(tmp_path: Path) -> None:
    written = write_report(tmp_path / "report", [_flight()])
    assert [p.name for p in written] == ["metrics.json", "aup-1-path.png", "aup-1-errors.png"]
    for p in written[1:]:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
