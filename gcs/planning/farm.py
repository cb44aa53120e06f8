"""Load pond boundaries from GeoJSON or KML and validate them loudly.

Accepts RFC 7946 GeoJSON: a FeatureCollection, a Feature, or a bare Polygon / MultiPolygon, rings
of either orientation, positions ``[lon, lat(, elevation...)]``; and KML, whose Placemarks
`gcs.planning.kml` turns into the same structure first, so both get the same checks. Every defect
raises ``FarmError`` with one line that names the file, the feature, the value and a fix; nothing is
guessed or repaired silently. Each polygon (each part of a MultiPolygon) becomes one ``Pond``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from gcs.core.errors import FarmError
from gcs.core.frames import LonLat
from gcs.core.geo import WGS84_GEOD, GeoReference, geodesic_ring_area_m2

#: Default limit on the farm's extent (bounding-box diagonal). HAUCS-class drones cover a few km
#: per sortie, and one local plane stays within 1 mm/km of geodesic distances up to ~10 km out.
DEFAULT_MAX_EXTENT_M = 20_000.0
#: A ring whose hull's mean width (area / half perimeter) is below this is collinear: zero area.
#: (Not zero exactly: a parallel of latitude is slightly curved in any plane.)
MIN_MEAN_WIDTH_M = 0.01
#: Two ponds may share a levee line; an overlap larger than this is an error.
MAX_OVERLAP_M2 = 0.5
#: Farms beyond this latitude (either hemisphere) are refused unless allowed: a position there is
#: far more likely a [lat, lon] swap (a Florida pond written [27.53, -80.36] reads 80.36 S) than
#: a farm; the rare real one (northern Norway's sea farms reach 71 N) passes ``allow_polar``.
POLAR_LAT_DEG = 70.0

Ring = tuple[LonLat, ...]


@dataclass(frozen=True, slots=True)
class Pond:
    """One pond boundary: lon/lat rings (open, first vertex not repeated) and its local polygon."""

    name: str
    feature_index: int
    part_index: int
    exterior_lonlat: Ring
    holes_lonlat: tuple[Ring, ...]
    polygon_m: Polygon
    area_m2: float

    @property
    def has_holes(self) -> bool:
        """True when the pond has interior no-fly rings."""
        return bool(self.holes_lonlat)


@dataclass(frozen=True, slots=True)
class Farm:
    """Validated ponds of one farm and the local metric frame they are planned in."""

    source: str
    ponds: tuple[Pond, ...]
    georef: GeoReference


@dataclass(frozen=True, slots=True)
class _RawPolygon:
    label: str
    feature_index: int
    part_index: int
    rings: tuple[Ring, ...]


def load_farm(
    path: str | Path, *, max_extent_m: float = DEFAULT_MAX_EXTENT_M, allow_polar: bool = False
) -> Farm:
    """Read and validate a farm file, GeoJSON or KML (`farm_format`); raises ``FarmError`` with a
    one-line message on any defect. ``max_extent_m``: the largest corner-to-corner extent, m;
    ``allow_polar``: accept ponds beyond `POLAR_LAT_DEG` of latitude."""
    src = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise FarmError(
            f"{src}: no such file; fix: give the path of a GeoJSON or KML farm file"
        ) from None
    except IsADirectoryError:
        raise FarmError(
            f"{src}: is a directory; fix: give the path of a GeoJSON or KML file"
        ) from None
    except OSError as exc:
        raise FarmError(f"{src}: cannot read ({exc.strerror}); fix: check the path") from None
    fmt = farm_format(src, data)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FarmError(
            f"{src}: not UTF-8 text (byte {exc.start}); fix: export the farm as GeoJSON or KML "
            "(UTF-8)"
        ) from None
    return parse_farm(text, source=src, max_extent_m=max_extent_m, allow_polar=allow_polar, fmt=fmt)


#: Formats read elsewhere, by file extension: what they are, for the message that says how to
#: convert them (GDAL's ogr2ogr reads them all).
_OTHER_FORMATS = {
    ".shp": "an ESRI shapefile",
    ".shx": "part of an ESRI shapefile",
    ".dbf": "part of an ESRI shapefile",
    ".zip": "a zip archive (a zipped shapefile?)",
    ".kmz": "a KMZ (zipped KML)",
    ".gpkg": "a GeoPackage",
    ".gml": "a GML file",
    ".gpx": "a GPX file",
    ".dxf": "a DXF drawing",
    ".csv": "a CSV table",
    ".tab": "a MapInfo table",
}


def farm_format(source: str, data: bytes) -> str:
    """``"kml"`` or ``"geojson"``: the format of a farm file by its extension, else by its first
    bytes (XML with a ``<kml`` element is KML, anything else is taken as GeoJSON). A file of
    another format (shapefile, KMZ, GeoPackage, ...) raises ``FarmError`` saying how to convert
    it."""
    suffix = Path(source).suffix.lower()
    head = data[:2048].lstrip(b"\xef\xbb\xbf \t\r\n")
    kind = _OTHER_FORMATS.get(suffix)
    if kind is None and head.startswith(b"PK\x03\x04"):
        kind = "a zip archive (a zipped shapefile or a KMZ?)"
    if kind is None and head.startswith(b"\x00\x00\x27\x0a"):
        kind = "an ESRI shapefile"
    if kind is not None:
        unzip = " (a KMZ: unzip it and give its doc.kml)" if "KMZ" in kind else ""
        raise FarmError(
            f"{source}: {kind}, not GeoJSON or KML; fix: convert it{unzip}: "
            f"ogr2ogr -f GeoJSON farm.geojson {source}"
        )
    if suffix == ".kml" or (head.startswith(b"<") and b"<kml" in data[:4096]):
        return "kml"
    if head.startswith(b"<"):
        raise FarmError(
            f"{source}: XML but not KML (no <kml> element); fix: export the farm as KML or "
            f"GeoJSON, or convert it: ogr2ogr -f GeoJSON farm.geojson {source}"
        )
    return "geojson"


def parse_farm(
    text: str,
    *,
    source: str = "<farm>",
    max_extent_m: float = DEFAULT_MAX_EXTENT_M,
    allow_polar: bool = False,
    fmt: str = "geojson",
) -> Farm:
    """Validate GeoJSON (``fmt="geojson"``) or KML (``"kml"``, converted by `gcs.planning.kml` to
    the same structure first) text and build the ``Farm`` (other arguments as `load_farm`'s)."""
    if fmt == "kml":
        from gcs.planning.kml import kml_to_geojson

        doc = kml_to_geojson(text, source)
    else:
        doc = _strict_json(text, source)
    raws = _polygons_of(doc, source)
    if not raws:
        raise FarmError(
            f"{source}: contains no pond polygons; fix: add Polygon or MultiPolygon features"
        )
    for raw in raws:
        for ring_index, ring in enumerate(raw.rings):
            _check_ring_lonlat(ring, raw, ring_index, source)
    if not allow_polar:
        _check_not_polar(raws, source)
    _check_extent(raws, source, max_extent_m)
    georef = GeoReference.centred_on(p for raw in raws for p in raw.rings[0])
    ponds = tuple(_build_pond(raw, georef, source) for raw in raws)
    _check_overlaps(ponds, source)
    return Farm(source=source, ponds=ponds, georef=georef)


# --- JSON and structure ------------------------------------------------------------------------


def _strict_json(text: str, source: str) -> Any:
    def reject_constant(token: str) -> Any:
        m = re.search(r"(?<![\w\"])" + re.escape(token) + r"(?![\w\"])", text)
        where = ""
        if m:
            line = text.count("\n", 0, m.start()) + 1
            col = m.start() - (text.rfind("\n", 0, m.start()) + 1) + 1
            where = f" at line {line} column {col}"
        raise FarmError(
            f"{source}: invalid JSON{where}: {token} is not a number in JSON; "
            "fix: replace it with the real coordinate or remove the vertex"
        )

    try:
        return json.loads(text, parse_constant=reject_constant)
    except json.JSONDecodeError as exc:
        hint = (
            "the file looks truncated; export it again"
            if exc.pos >= len(text.rstrip()) - 1
            else ("correct the JSON syntax there")
        )
        raise FarmError(
            f"{source}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}; "
            f"fix: {hint}"
        ) from None
    except RecursionError:
        raise FarmError(
            f"{source}: invalid JSON: nested too deeply; fix: export plain GeoJSON"
        ) from None


def _feature_label(feature: dict[str, Any], index: int) -> str:
    props = feature.get("properties")
    if isinstance(props, dict):
        for key in ("name", "id", "number"):
            value = props.get(key)
            if isinstance(value, (str, int)) and not isinstance(value, bool) and str(value).strip():
                return str(value).strip()
    fid = feature.get("id")
    if isinstance(fid, (str, int)) and not isinstance(fid, bool):
        return str(fid)
    return f"#{index}"


def _polygons_of(doc: Any, source: str) -> list[_RawPolygon]:
    if not isinstance(doc, dict):
        raise FarmError(
            f"{source}: top level is a JSON {type(doc).__name__}, not a GeoJSON object; "
            "fix: give a FeatureCollection, Feature, Polygon or MultiPolygon"
        )
    kind = doc.get("type")
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise FarmError(
                f"{source}: FeatureCollection has no 'features' list; fix: add \"features\": [...]"
            )
        out: list[_RawPolygon] = []
        for index, feature in enumerate(features):
            out.extend(_polygons_of_feature(feature, index, source))
        return out
    if kind == "Feature":
        return _polygons_of_feature(doc, 0, source)
    if kind in ("Polygon", "MultiPolygon"):
        return _polygons_of_geometry(doc, "#0", 0, source)
    raise FarmError(
        f"{source}: unsupported GeoJSON type {kind!r}; "
        "fix: give a FeatureCollection, Feature, Polygon or MultiPolygon"
    )


def _polygons_of_feature(feature: Any, index: int, source: str) -> list[_RawPolygon]:
    if not isinstance(feature, dict) or feature.get("type") != "Feature":
        raise FarmError(
            f"{source}: features[{index}] is not a GeoJSON Feature; fix: wrap it as "
            '{"type": "Feature", "geometry": ..., "properties": {...}}'
        )
    label = _feature_label(feature, index)
    geometry = feature.get("geometry")
    if geometry is None:
        raise FarmError(
            f"{source}: feature {label!r}: geometry is null (no boundary); "
            "fix: draw the pond's outline or remove the feature"
        )
    return _polygons_of_geometry(geometry, label, index, source)


def _polygons_of_geometry(geometry: Any, label: str, index: int, source: str) -> list[_RawPolygon]:
    where = f"{source}: feature {label!r}"
    if not isinstance(geometry, dict):
        raise FarmError(f"{where}: geometry is not a JSON object; fix: give a Polygon geometry")
    kind = geometry.get("type")
    coords = geometry.get("coordinates")
    if kind == "Polygon":
        return [_RawPolygon(label, index, 0, _rings(coords, where, source))]
    if kind == "MultiPolygon":
        if not isinstance(coords, list) or not coords:
            raise FarmError(f"{where}: MultiPolygon has no polygons; fix: give its coordinates")
        return [
            _RawPolygon(f"{label} part {k}", index, k, _rings(part, f"{where} part {k}", source))
            for k, part in enumerate(coords)
        ]
    raise FarmError(
        f"{where}: geometry type {kind!r} is not a pond outline; "
        "fix: export the pond as a Polygon (a closed LineString is not an area)"
    )


def _rings(coords: Any, where: str, source: str) -> tuple[Ring, ...]:
    if not isinstance(coords, list) or not coords:
        raise FarmError(
            f"{where}: Polygon has no rings; fix: give its coordinates [[[lon, lat], ...]]"
        )
    rings: list[Ring] = []
    for r, ring in enumerate(coords):
        name = "exterior ring" if r == 0 else f"hole {r}"
        if not isinstance(ring, list):
            raise FarmError(f"{where}: {name} is not a list of positions; fix: [[lon, lat], ...]")
        positions: list[LonLat] = []
        for i, pos in enumerate(ring):
            positions.append(_position(pos, f"{where}: {name} position {i}"))
        rings.append(tuple(positions))
    return tuple(rings)


def _position(pos: Any, where: str) -> LonLat:
    if not isinstance(pos, list) or len(pos) < 2:
        raise FarmError(f"{where}: {json.dumps(pos)[:40]} is not a position; fix: write [lon, lat]")
    lon, lat = pos[0], pos[1]
    for axis, value in (("longitude", lon), ("latitude", lat)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FarmError(
                f"{where}: {axis} {json.dumps(value)[:40]} is not a number; "
                "fix: write plain numbers"
            )
        if not math.isfinite(value):
            raise FarmError(f"{where}: {axis} {value} is not finite; fix: give the real coordinate")
    return LonLat(float(lon), float(lat))


# --- coordinates, rings, extent -----------------------------------------------------------------


def _check_ring_lonlat(ring: Ring, raw: _RawPolygon, ring_index: int, source: str) -> None:
    name = "exterior ring" if ring_index == 0 else f"hole {ring_index}"
    where = f"{source}: feature {raw.label!r}: {name}"
    for i, (lon, lat) in enumerate(ring):
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            raise FarmError(f"{where} position {i}: {_range_problem(lon, lat)}")
    if len(ring) < 4:
        raise FarmError(
            f"{where}: {len(ring)} positions, a closed ring needs at least 4 "
            "(3 corners and the first repeated); fix: add the missing corners"
        )
    if ring[0] != ring[-1]:
        raise FarmError(
            f"{where}: not closed (first {list(ring[0])} != last {list(ring[-1])}); "
            "fix: repeat the first position at the end"
        )
    distinct = {p for p in ring}
    if len(distinct) < 3:
        raise FarmError(
            f"{where}: only {len(distinct)} distinct vertices, a pond needs at least 3; "
            "fix: give the pond's real corners"
        )


def _range_problem(lon: float, lat: float) -> str:
    pair = f"[{lon:g}, {lat:g}]"
    if abs(lon) > 360.0 or abs(lat) > 360.0:
        return (
            f"{pair} is out of range for degrees (looks like projected metres); "
            "fix: export in WGS84 longitude/latitude (EPSG:4326)"
        )
    if abs(lat) > 90.0 and abs(lon) <= 90.0 and abs(lat) <= 180.0:
        return (
            f"latitude {lat:g} is outside [-90, 90] (the pair looks like [lat, lon]); "
            "fix: write positions as [lon, lat] (RFC 7946)"
        )
    if 180.0 < lon <= 360.0 and abs(lat) <= 90.0:
        return (
            f"longitude {lon:g} is outside [-180, 180] (0-360 convention); "
            f"fix: use {lon - 360.0:g} (subtract 360)"
        )
    return f"{pair} is outside longitude [-180, 180] / latitude [-90, 90]; fix: check the export"


def _check_not_polar(raws: list[_RawPolygon], source: str) -> None:
    for raw in raws:
        for i, (lon, lat) in enumerate(raw.rings[0]):
            if abs(lat) <= POLAR_LAT_DEG:
                continue
            where = f"{source}: feature {raw.label!r}: exterior ring position {i}"
            polar = (
                f"latitude {lat:g} is beyond {POLAR_LAT_DEG:g} degrees {'N' if lat > 0 else 'S'}, "
                "where fish farms are rare"
            )
            if abs(lon) <= POLAR_LAT_DEG:
                raise FarmError(
                    f"{where}: [{lon:g}, {lat:g}]; {polar}, and the pair looks like [lat, lon] "
                    f"swapped (as [lon, lat] it is {abs(lon):g} degrees "
                    f"{'N' if lon >= 0 else 'S'}); fix: swap every position to [lon, lat] as "
                    "RFC 7946 wants, or pass --allow-polar for a real farm there"
                )
            raise FarmError(
                f"{where}: [{lon:g}, {lat:g}]; {polar}; fix: check the export's coordinates, "
                "or pass --allow-polar for a real farm there"
            )


def _check_extent(raws: list[_RawPolygon], source: str, max_extent_m: float) -> None:
    pts = np.array([p for raw in raws for p in raw.rings[0]], dtype=float)
    lon0 = pts[0, 0]
    rel = (pts[:, 0] - lon0 + 180.0) % 360.0 - 180.0
    lon_min, lon_max = lon0 + rel.min(), lon0 + rel.max()
    lat_min, lat_max = pts[:, 1].min(), pts[:, 1].max()
    _, _, diag_m = WGS84_GEOD.inv(lon_min, lat_min, lon_max, lat_max)
    _, _, diag2_m = WGS84_GEOD.inv(lon_min, lat_max, lon_max, lat_min)
    extent_m = max(float(diag_m), float(diag2_m))
    if extent_m > max_extent_m:
        raise FarmError(
            f"{source}: the farm spans {extent_m / 1000:.1f} km corner to corner, more than "
            f"{max_extent_m / 1000:g} km is not one farm for these drones; fix: split the file by "
            "site, or pass --max-extent-km to override"
        )


# --- planar checks ------------------------------------------------------------------------------


def _open_ring(ring: Ring) -> Ring:
    """Drop the closing position and consecutive repeats."""
    out: list[LonLat] = []
    for p in ring[:-1]:
        if not out or out[-1] != p:
            out.append(p)
    while len(out) > 1 and out[-1] == out[0]:
        out.pop()
    return tuple(out)


def _build_pond(raw: _RawPolygon, georef: GeoReference, source: str) -> Pond:
    where = f"{source}: feature {raw.label!r}"
    rings_ll = [_open_ring(r) for r in raw.rings]
    rings_m: list[np.ndarray] = []
    for r, ring in enumerate(rings_ll):
        name = "exterior ring" if r == 0 else f"hole {r}"
        arr = np.asarray(ring, dtype=float)
        e, n = georef.to_local(arr[:, 0], arr[:, 1])
        xy = np.column_stack([e, n])
        ring_poly = Polygon(xy)
        perimeter = ring_poly.exterior.length
        hull = ring_poly.convex_hull
        if hull.area < MIN_MEAN_WIDTH_M * hull.length / 2.0:
            raise FarmError(
                f"{where}: {name} has zero area (its {len(ring)} vertices are collinear, "
                f"{perimeter:.1f} m of outline); fix: give the pond's real corners"
            )
        if not ring_poly.is_valid:
            raise FarmError(f"{where}: {name} {_validity_problem(ring_poly, georef)}")
        rings_m.append(xy)
    polygon = Polygon(rings_m[0], rings_m[1:])
    if not polygon.is_valid:
        raise FarmError(f"{where}: {_validity_problem(polygon, georef)}")
    polygon = shapely.normalize(polygon)
    area_m2 = geodesic_ring_area_m2(
        np.array([p[0] for p in rings_ll[0]]), np.array([p[1] for p in rings_ll[0]])
    ) - sum(
        geodesic_ring_area_m2(np.array([p[0] for p in h]), np.array([p[1] for p in h]))
        for h in rings_ll[1:]
    )
    return Pond(
        name=raw.label,
        feature_index=raw.feature_index,
        part_index=raw.part_index,
        exterior_lonlat=rings_ll[0],
        holes_lonlat=tuple(rings_ll[1:]),
        polygon_m=polygon,
        area_m2=area_m2,
    )


def _validity_problem(poly: Polygon, georef: GeoReference) -> str:
    reason = shapely.is_valid_reason(poly)
    m = re.match(r"([^\[]+)\[\s*([-\d.eE+]+)\s+([-\d.eE+]+)", reason)
    if not m:
        return f"is not a valid polygon ({reason}); fix: redraw the outline"
    what = m.group(1).strip()
    lon, lat = georef.point_to_geo(float(m.group(2)), float(m.group(3)))
    at = f"near lon {lon:.7f}, lat {lat:.7f}"
    fixes = {
        "Self-intersection": "edges cross there: reorder the vertices so the outline doesn't cross",
        "Ring Self-intersection": "the ring touches itself there: redraw that corner",
        "Hole lies outside shell": "move the hole inside the pond outline or delete it",
        "Nested shells": "give each pond as its own polygon",
        "Nested holes": "remove the hole inside the other hole",
        "Interior is disconnected": "holes cut the pond in two: split it into separate ponds",
        "Too few points": "give at least 3 distinct corners",
    }
    fix = fixes.get(what, "redraw the outline there")
    return f"is not a simple polygon: {what.lower()} {at}; fix: {fix}"


def _check_overlaps(ponds: tuple[Pond, ...], source: str) -> None:
    polys = [p.polygon_m for p in ponds]
    tree = shapely.STRtree(polys)
    left, right = tree.query(polys, predicate="intersects")
    for i, j in zip(left.tolist(), right.tolist(), strict=True):
        if i >= j:
            continue
        overlap = polys[i].intersection(polys[j]).area
        if overlap > MAX_OVERLAP_M2:
            a, b = ponds[i], ponds[j]
            raise FarmError(
                f"{source}: ponds {a.name!r} and {b.name!r} overlap by {overlap:.1f} m2; "
                "fix: remove the duplicate or correct the outlines so ponds only share levees"
            )
