"""KML farm files (Google Earth, Google My Maps, QGIS) read into the GeoJSON structure that
`gcs.planning.farm` validates, so both formats get the same checks and the same messages.

Parsed by fastkml (lxml when installed, else the standard library's XML parser). Every Placemark,
in document order through Documents and Folders, becomes one GeoJSON Feature: its ``name``
(else its ``id``, else its index) names the pond; a Polygon's outerBoundaryIs is the exterior
ring and each innerBoundaryIs a hole; a MultiGeometry of Polygons is a MultiPolygon. Positions
are taken as written (``lon,lat[,alt]``): nothing is closed, dropped or repaired here, so an
unclosed ring or a NaN is reported by the validator like in GeoJSON. Any other geometry (Point,
LineString, a MultiGeometry with a Point) keeps its KML name and is refused by the validator as
not a pond outline. KML 2.0 / 2.1 files and files without the KML namespace are read as KML 2.2
(the Polygon elements did not change).
"""

from __future__ import annotations

import re
from typing import Any

from gcs.core.errors import FarmError

KML_NS = "http://www.opengis.net/kml/2.2"
_OLD_NS = re.compile(r'xmlns\s*=\s*"http://earth\.google\.com/kml/2\.[012]"')


def kml_to_geojson(text: str, source: str) -> dict[str, Any]:
    """A GeoJSON FeatureCollection (plain dicts and lists) of the Placemarks of KML ``text``;
    `FarmError` naming ``source`` for text that is not readable KML."""
    from fastkml import kml as fkml
    from fastkml.exceptions import FastKMLError

    try:
        doc = fkml.KML.from_string(_as_kml22(text))
    except SyntaxError as exc:  # lxml's XMLSyntaxError and ElementTree's ParseError
        raise FarmError(
            f"{source}: invalid KML (XML) at line {exc.lineno} column {exc.offset}: "
            f"{(exc.msg or '').split(', line')[0]}; fix: correct the XML there, or export the "
            "farm again"
        ) from None
    except (FastKMLError, ValueError, TypeError) as exc:
        detail = str(exc).split(" caused by ")[-1]  # fastkml: "<the element> caused by '<why>'"
        if len(detail) > 1 and detail[0] == detail[-1] == "'":
            detail = detail[1:-1]
        detail = detail[:120]
        raise FarmError(
            f"{source}: unreadable KML ({detail}); fix: export the farm again, or convert it: "
            f"ogr2ogr -f GeoJSON farm.geojson {source}"
        ) from None
    placemarks: list[Any] = []
    for feature in doc.features:
        _collect(feature, placemarks)
    return {
        "type": "FeatureCollection",
        "features": [_feature(pm) for pm in placemarks],
    }


def _as_kml22(text: str) -> str:
    """The text without its XML declaration (an encoding declaration is refused in a str) and
    with the root in the KML 2.2 namespace."""
    text = re.sub(r"^\ufeff?\s*<\?xml[^>]*\?>", "", text, count=1)
    root = re.search(r"<kml\b[^>]*>", text)
    if root is not None:
        tag = root.group(0)
        new = _OLD_NS.sub(f'xmlns="{KML_NS}"', tag)
        if "xmlns=" not in new.replace(" ", ""):
            new = f'<kml xmlns="{KML_NS}"' + new[len("<kml") :]
        text = text[: root.start()] + new + text[root.end() :]
    return text


def _collect(feature: Any, out: list[Any]) -> None:
    """Every Placemark under ``feature`` (a Document, Folder or Placemark), in order."""
    if hasattr(feature, "kml_geometry"):
        out.append(feature)
    for child in getattr(feature, "features", None) or ():
        _collect(child, out)


def _feature(placemark: Any) -> dict[str, Any]:
    props: dict[str, Any] = {}
    if placemark.name:
        props["name"] = placemark.name
    feature: dict[str, Any] = {
        "type": "Feature",
        "properties": props,
        "geometry": _geometry(placemark.kml_geometry),
    }
    if placemark.id:
        feature["id"] = placemark.id
    return feature


def _geometry(geom: Any) -> dict[str, Any] | None:
    if geom is None:
        return None
    kind = type(geom).__name__
    if kind == "Polygon":
        return {"type": "Polygon", "coordinates": _rings(geom)}
    if kind == "MultiGeometry":
        parts = list(geom.kml_geometries)
        kinds = sorted({type(g).__name__ for g in parts})
        if kinds == ["Polygon"]:
            return {"type": "MultiPolygon", "coordinates": [_rings(g) for g in parts]}
        if not parts:
            return {"type": "MultiPolygon", "coordinates": []}
        return {"type": f"MultiGeometry of {', '.join(kinds)}", "coordinates": []}
    return {"type": kind, "coordinates": []}


def _rings(polygon: Any) -> list[list[list[float]]]:
    """The exterior ring, then the holes, as written (no closing, no de-duplication)."""
    boundaries = [polygon.outer_boundary, *(polygon.inner_boundaries or ())]
    rings: list[list[list[float]]] = []
    for boundary in boundaries:
        ring = getattr(boundary, "kml_geometry", None)
        coords = getattr(getattr(ring, "kml_coordinates", None), "coords", None)
        if boundary is None or coords is None:
            if boundary is polygon.outer_boundary:
                return []  # no exterior ring: "Polygon has no rings"
            rings.append([])
            continue
        rings.append([list(map(float, p)) for p in coords])
    return rings
