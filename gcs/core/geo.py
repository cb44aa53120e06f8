"""A local metric frame at the farm: lon/lat degrees <-> east/north metres.

The frame is an azimuthal equidistant projection on the WGS84 ellipsoid centred on the farm. Its
scale error grows as (rho / R)^2 / 6 with the distance rho from the centre: 0.4 mm per km at 10 km,
well inside the 1 mm per km the planner needs, in any hemisphere, UTM zone or latitude (there are no
zones to cross). Longitudes are unwrapped around the farm so a farm on the antimeridian works.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pyproj import Geod, Transformer

from gcs.core.frames import EastNorth, LatLon, LonLat, pairs_array

WGS84_GEOD = Geod(ellps="WGS84")
ORIGIN_OFFSET_DEG = 9.1e-7


def wrap_lon_deg(lon_deg: float) -> float:
    """Longitude folded to [-180, 180) degrees."""
    return (lon_deg + 180.0) % 360.0 - 180.0


@dataclass(frozen=True, slots=True)
class GeoReference:
    """Origin of the local east-north plane (metres) of one farm."""

    lat_deg: float
    lon_deg: float
    _to_local: Transformer = field(init=False, repr=False, compare=False)
    _to_geo: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # PROJ's aeqd maps every point within 1e-10 rad (0.6 mm) of its origin to the origin.
        # The origin is put 0.14 m off the farm's centre, where no corner is likely to be (a
        # grid farm's ponds often meet at its centre); the plane is no less accurate for it.
        lat0 = self.lat_deg + ORIGIN_OFFSET_DEG
        lon0 = self.lon_deg + ORIGIN_OFFSET_DEG
        proj = (
            f"+proj=aeqd +lat_0={lat0:.12f} +lon_0={lon0:.12f} "
            "+x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
        )
        object.__setattr__(
            self, "_to_local", Transformer.from_crs("EPSG:4326", proj, always_xy=True)
        )
        object.__setattr__(self, "_to_geo", Transformer.from_crs(proj, "EPSG:4326", always_xy=True))

    @classmethod
    def centred_on(cls, lonlat_deg: Iterable[LonLat]) -> GeoReference:
        """The frame centred on the bounding box of the given (lon, lat) points."""
        pts = np.asarray(list(lonlat_deg), dtype=float)
        if pts.size == 0:
            raise ValueError("GeoReference.centred_on needs at least one point")
        lon0 = float(pts[0, 0])
        rel = (pts[:, 0] - lon0 + 180.0) % 360.0 - 180.0  # unwrap across the antimeridian
        lon_c = wrap_lon_deg(lon0 + (float(rel.min()) + float(rel.max())) / 2.0)
        lat_c = (float(pts[:, 1].min()) + float(pts[:, 1].max())) / 2.0
        return cls(lat_deg=lat_c, lon_deg=lon_c)

    def to_local(
        self, lon_deg: NDArray[np.float64], lat_deg: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Arrays of lon/lat degrees -> arrays of east/north metres."""
        e, n = self._to_local.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(e, float), np.asarray(n, float)

    def to_geo(
        self, east_m: NDArray[np.float64], north_m: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Arrays of east/north metres -> arrays of lon/lat degrees (lon in [-180, 180))."""
        lon, lat = self._to_geo.transform(np.asarray(east_m, float), np.asarray(north_m, float))
        lon_arr = (np.asarray(lon, float) + 180.0) % 360.0 - 180.0
        return lon_arr, np.asarray(lat, float)

    def points_to_lat_lon(self, points_m: Sequence[EastNorth]) -> list[LatLon]:
        """Local points -> their latitudes and longitudes, in one projection call."""
        if not points_m:
            return []
        arr = pairs_array(points_m)
        lon, lat = self.to_geo(arr[:, 0], arr[:, 1])
        return [LatLon(a, o) for a, o in zip(lat.tolist(), lon.tolist(), strict=True)]

    def point_to_local(self, lon_deg: float, lat_deg: float) -> EastNorth:
        """One lon/lat point -> its point of the local plane."""
        e, n = self.to_local(np.array([lon_deg]), np.array([lat_deg]))
        return EastNorth(float(e[0]), float(n[0]))

    def point_to_geo(self, east_m: float, north_m: float) -> LonLat:
        """One point of the local plane -> its longitude and latitude."""
        lon, lat = self.to_geo(np.array([east_m]), np.array([north_m]))
        return LonLat(float(lon[0]), float(lat[0]))


def geodesic_distance_m(
    lon1_deg: float, lat1_deg: float, lon2_deg: float, lat2_deg: float
) -> float:
    """Distance on the WGS84 ellipsoid, metres."""
    _, _, dist = WGS84_GEOD.inv(lon1_deg, lat1_deg, lon2_deg, lat2_deg)
    return float(dist)


def geodesic_ring_area_m2(lon_deg: NDArray[np.float64], lat_deg: NDArray[np.float64]) -> float:
    """Unsigned geodesic area of one ring on the WGS84 ellipsoid, square metres."""
    area, _ = WGS84_GEOD.polygon_area_perimeter(lon_deg, lat_deg)
    return abs(float(area))
