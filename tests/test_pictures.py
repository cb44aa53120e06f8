"""The pictures a user reads at a glance: what `plan.png` and the report's pictures contain,
read from the matplotlib figures (titles, legend entries, label and marker boxes on the
renderer), not from the PNG bytes."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.transforms import Bbox

from gcs.farm import load_farm
from gcs.planner import FarmPlan, PlanParams, plan_farm
from gcs.plot import plan_figure, plt, thin_labels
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
    return not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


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
    return [ln for ln in ax.get_lines()
            if ln.get_gid() != "map-furniture" and ln.get_marker() not in (None, "None", "")]


def test_plan_title_is_the_fleets_and_the_legend_has_every_aup(
        farm_plan: FarmPlan, figures: list[Figure]) -> None:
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
        farm_plan: FarmPlan, figures: list[Figure]) -> None:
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


def test_a_farm_filling_every_corner_gets_a_band_for_the_scale_bar(
        figures: list[Figure]) -> None:
    plan = plan_farm(load_farm(MISSIONS / "paper_wind_case_farm.geojson"),
                     PlanParams(aups=3, swath_m=60.0))
    fig = plan_figure(plan)
    figures.append(fig)
    ax = fig.axes[0]
    lowest = min(y for a in plan.aups for _, y in a.path_m)
    furniture = _furniture_box(fig, ax)
    top = ax.transData.inverted().transform((furniture.x1, furniture.y1))[1]
    assert top < lowest  # below everything drawn


def test_a_free_corner_is_used_as_it_is(figures: list[Figure]) -> None:
    plan = plan_farm(load_farm(MISSIONS / "lh_farm_60_ponds.geojson"),
                     PlanParams(aups=2, mode="sampling"))
    fig = plan_figure(plan)
    figures.append(fig)
    ax = fig.axes[0]
    lowest = min(p.polygon_m.bounds[1] for p in plan.farm.ponds)
    assert ax.get_ylim()[0] > lowest - 0.1 * (ax.get_ylim()[1] - lowest)  # no band added


def test_thin_labels_keeps_the_first_of_colliding_labels(figures: list[Figure]) -> None:
    fig, ax = plt.subplots()
    figures.append(fig)
    texts = [ax.text(0.1, 0.5, "first"), ax.text(0.11, 0.5, "second"), ax.text(0.8, 0.5, "far")]
    kept = thin_labels(texts, fig)
    assert [t.get_text() for t in kept] == ["first", "far"]
    assert not texts[1].get_visible()
