"""The local frame agrees with geodesic distances to better than 1 mm per km, anywhere on Earth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core.frames import EastNorth, LatLon, LonLat, NorthEast, pairs_array
from gcs.core.geo import WGS84_GEOD, GeoReference, geodesic_distance_m, wrap_lon_deg


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-84.0, 84.0),
    st.floats(-180.0, 180.0),
    st.lists(st.tuples(st.floats(0, 360), st.floats(0, 10_000)), min_size=2, max_size=2),
)
def test_planar_distances_match_geodesic_within_1mm_per_km(
    lat0: float, lon0: float, offsets: list[tuple[float, float]]
) -> None:
    georef = GeoReference(lat_deg=lat0, lon_deg=lon0)
    pts = []
    for az, dist in offsets:  # two points up to 10 km from the centre
        lon, lat, _ = WGS84_GEOD.fwd(lon0, lat0, az, dist)
        pts.append((lon, lat))
    (e1, n1), (e2, n2) = (georef.point_to_local(*p) for p in pts)
    planar = math.hypot(e2 - e1, n2 - n1)
    geodesic = geodesic_distance_m(*pts[0], *pts[1])
    assert abs(planar - geodesic) <= 1e-6 * geodesic + 1e-5  # 1 mm per km, 10 um floor
    for (lon, lat), (e, n) in zip(pts, [(e1, n1), (e2, n2)], strict=True):
        lon_back, lat_back = georef.point_to_geo(e, n)
        assert abs(wrap_lon_deg(lon_back - lon)) < 1e-9 and abs(lat_back - lat) < 1e-9


@pytest.mark.parametrize("lat0", [1e-9, 0.0, 45.0])
def test_points_at_the_centre_are_not_snapped(lat0: float) -> None:
    # PROJ's aeqd puts everything within 0.6 mm of its origin on the origin: with the farm's
    # centre as origin, a point 0.1 mm north of it came out at 0 and 1 m north at 1.00011 m.
    georef = GeoReference(lat_deg=lat0, lon_deg=10.0)
    lon, lat, _ = WGS84_GEOD.fwd(10.0, lat0, 0.0, 1.0)
    (e0, n0), (e1, n1) = georef.point_to_local(10.0, lat0), georef.point_to_local(lon, lat)
    assert abs(math.hypot(e1 - e0, n1 - n0) - 1.0) < 1e-6
    near_lon, near_lat, _ = WGS84_GEOD.fwd(10.0, lat0, 90.0, 1e-4)
    e2, n2 = georef.point_to_local(near_lon, near_lat)
    assert abs(math.hypot(e2 - e0, n2 - n0) - 1e-4) < 1e-7


def test_centre_of_a_farm_across_the_antimeridian() -> None:
    georef = GeoReference.centred_on([(179.999, -16.0), (-179.999, -16.01)])
    assert abs(abs(georef.lon_deg) - 180.0) < 1e-9
    assert abs(georef.lat_deg + 16.005) < 1e-12
    e, _ = georef.to_local(np.array([179.999, -179.999]), np.array([-16.0, -16.0]))
    assert abs(e[1] - e[0] - geodesic_distance_m(179.999, -16.0, -179.999, -16.0)) < 1e-3


def test_the_point_functions_say_their_frame_and_the_swaps_go_both_ways() -> None:
    georef = GeoReference(lat_deg=27.53, lon_deg=-80.35)
    en = georef.point_to_local(-80.349, 27.531)
    assert isinstance(en, EastNorth) and en.east_m > 90.0 and en.north_m > 100.0
    ll = georef.point_to_geo(en.east_m, en.north_m)
    assert isinstance(ll, LonLat) and ll == pytest.approx((-80.349, 27.531), abs=1e-12)
    (lat_lon,) = georef.points_to_lat_lon([en])
    assert isinstance(lat_lon, LatLon) and lat_lon == pytest.approx(ll.latlon(), abs=1e-12)
    assert lat_lon.lonlat() == pytest.approx(ll, abs=1e-12)
    ne = en.ne()
    assert isinstance(ne, NorthEast) and ne == (en.north_m, en.east_m) and ne.en() == en


def test_pairs_array_is_asarray_of_plain_and_tagged_pairs() -> None:
    pts = [(1.5, -2.0), (3.0, 4.25), (0.1, 0.2)]
    want = np.asarray(pts, dtype=float)
    for given_pts in (pts, [EastNorth(*p) for p in pts], [NorthEast(*p) for p in pts]):
        got = pairs_array(given_pts)
        assert got.shape == (3, 2) and got.dtype == np.float64
        assert np.array_equal(got, want)
    assert pairs_array([]).shape == (0, 2)
