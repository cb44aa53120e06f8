"""Coordinate pairs tagged with their frame, so that the type checker tells the axis orders apart.

Each is a `typing.NamedTuple`: still a tuple (indexing, unpacking, ``json``, numpy and shapely take
it as a plain pair), but mypy does not let one frame's pair pass for another's. Four frames meet:

- `EastNorth` ``(east_m, north_m)``: the farm's local plane (`gcs.core.geo.GeoReference`), x east
  and y north as the projection and shapely have it. All planning (`gcs.planning`) is done in it.
- `NorthEast` ``(north_m, east_m)``: the same plane in the order of the flight, that of MAVLink's
  LOCAL_POSITION_NED and of the controller (`gcs.flight.control`): a flight plan's way-points
  (`gcs.planfile.read.FlyPlan`) and the station's work (`gcs.station.work`) are in it.
- `LonLat` ``(lon_deg, lat_deg)``: GeoJSON's order (RFC 7946) and KML's, that of the farm files
  (`gcs.planning.farm`) and of the projection's axes.
- `LatLon` ``(lat_deg, lon_deg)``: MAVLink's order (a mission item's x is the latitude), that of
  the take-off and landing points people give (``--home LAT,LON``).

A pair changes axis order only through the methods here, and goes between metres and degrees only
through `GeoReference`, so each swap is written once.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["EastNorth", "LatLon", "LonLat", "NorthEast", "pairs_array"]


class EastNorth(NamedTuple):
    """A point of the farm's local plane, metres: east (shapely's x), then north (y)."""

    east_m: float
    north_m: float

    def ne(self) -> NorthEast:
        """The same point in the flight's (north, east) order."""
        return NorthEast(self.north_m, self.east_m)


class NorthEast(NamedTuple):
    """A point of the farm's local plane in the flight's order (MAVLink NED), metres."""

    north_m: float
    east_m: float

    def en(self) -> EastNorth:
        """The same point in the plane's (east, north) order."""
        return EastNorth(self.east_m, self.north_m)


class LonLat(NamedTuple):
    """A WGS84 position in GeoJSON's order, degrees: longitude, then latitude."""

    lon_deg: float
    lat_deg: float

    def latlon(self) -> LatLon:
        """The same position in MAVLink's (latitude, longitude) order."""
        return LatLon(self.lat_deg, self.lon_deg)


class LatLon(NamedTuple):
    """A WGS84 position in MAVLink's order, degrees: latitude, then longitude."""

    lat_deg: float
    lon_deg: float

    def lonlat(self) -> LonLat:
        """The same position in GeoJSON's (longitude, latitude) order."""
        return LonLat(self.lon_deg, self.lat_deg)


def pairs_array(points: Sequence[tuple[float, float]]) -> NDArray[np.float64]:
    """The pairs as an (n, 2) float array, as ``np.asarray(points, dtype=float)`` gives it but
    quicker: numpy reads a tuple subclass (any of the pairs above) through a slower path, two to
    three times slower than plain tuples, which planning's inner loops would feel."""
    flat = np.fromiter(itertools.chain.from_iterable(points), float, 2 * len(points))
    return flat.reshape(-1, 2)
