"""Loading and validating farm files: every defect is one clear error, every valid form loads."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from gcs.core.errors import FarmError
from gcs.planning.farm import load_farm, parse_farm
from tests.conftest import BAD, FARMS, MISSIONS, collection, feature, rect

LON, LAT = -80.3588, 27.5253  # Fort Pierce, FL
SQUARE = rect(LON, LAT, 0.002, 0.0018)

# file in tests/data/farms/bad -> words the message must contain (the category of expected_errors)
BAD_FILES = {
    "bowtie_self_intersecting.geojson": ["'bow-tie'", "self-intersection", "lon -80.", "fix:"],
    "too_few_distinct_vertices.geojson": ["'degenerate'", "2 distinct vertices", "fix:"],
    "ring_only_three_positions.geojson": ["'short ring'", "3 positions", "at least 4", "fix:"],
    "collinear_points.geojson": ["'collinear'", "zero area", "collinear", "fix:"],
    "latlon_swapped_out_of_range.geojson": ["'swapped AR'", "latitude -91.9", "[lat, lon]", "fix:"],
    "unclosed_ring.geojson": ["'unclosed'", "not closed", "fix: repeat the first position"],
    "empty_featurecollection.geojson": ["no pond polygons", "fix:"],
    "feature_null_geometry.geojson": ["'pond 9 (not surveyed yet)'", "geometry is null", "fix:"],
    "linestring_not_polygon.geojson": ["'levee centreline'", "'LineString'", "fix:"],
    "invalid_json_truncated.geojson": ["invalid JSON at line", "truncated", "fix:"],
    "nan_coordinate.geojson": ["invalid JSON at line 1 column", "NaN", "fix:"],
    "huge_farm_200km.geojson": ["spans 234", "km", "--max-extent-km"],
}


def test_every_bad_sample_file_is_listed() -> None:
    expected = json.loads((BAD / "expected_errors.json").read_text())["files"]
    assert set(expected) == set(BAD_FILES)


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_sample_files_are_rejected_with_a_clear_line(name: str) -> None:
    with pytest.raises(FarmError) as info:
        load_farm(BAD / name)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(BAD / name))
    for words in BAD_FILES[name]:
        assert words in message, message


def _poly_feature(coords: Any, name: str = "P1") -> dict[str, Any]:
    return feature(coords, name=name)


def _ring(*pts: tuple[float, float]) -> list[list[float]]:
    return [[x, y] for x, y in (*pts, pts[0])]


SQ = [(LON, LAT), (LON + 0.002, LAT), (LON + 0.002, LAT + 0.0018), (LON, LAT + 0.0018)]

# (case, GeoJSON text or object, words the message must contain)
DEFECTS: list[tuple[str, Any, list[str]]] = [
    ("infinity", '{"type": "Polygon", "coordinates": [[[1, Infinity]]]}', ["Infinity", "line 1"]),
    ("string coordinate", _poly_feature([[[LON, "27.5"], *SQUARE[0][1:]]]), ['latitude "27.5"']),
    ("boolean coordinate", _poly_feature([[[True, LAT], *SQUARE[0][1:]]]), ["longitude true"]),
    ("position too short", _poly_feature([[[LON], *SQUARE[0][1:]]]), ["[-80.3588]", "[lon, lat]"]),
    ("empty features", collection(), ["no pond polygons"]),
    ("missing features", {"type": "FeatureCollection"}, ["no 'features' list"]),
    ("top level array", [1, 2], ["JSON list", "FeatureCollection"]),
    ("unknown type", {"type": "Topology"}, ["'Topology'"]),
    ("point feature", feature([LON, LAT], "Point", name="gps"), ["'gps'", "'Point'"]),
    ("geometry collection", feature([], "GeometryCollection"), ["'GeometryCollection'"]),
    ("polygon without rings", _poly_feature([]), ["no rings"]),
    ("multipolygon empty", feature([], "MultiPolygon", name="M"), ["MultiPolygon has no polygons"]),
    (
        "multipolygon bad part",
        feature([SQUARE, [[[LON, LAT]]]], "MultiPolygon", name="M"),
        ["'M part 1'", "1 positions"],
    ),
    (
        "feature not a feature",
        collection({"type": "Polygon"}),
        ["features[0]", "not a GeoJSON Feature"],
    ),
    (
        "unclosed hole",
        _poly_feature(
            [
                SQUARE[0],
                [
                    [LON + 0.0005, LAT + 0.0005],
                    [LON + 0.001, LAT + 0.0005],
                    [LON + 0.001, LAT + 0.001],
                    [LON + 0.0005, LAT + 0.001],
                ],
            ]
        ),
        ["hole 1", "not closed"],
    ),
    (
        "hole outside shell",
        _poly_feature(
            [SQUARE[0], _ring((LON + 0.01, LAT), (LON + 0.011, LAT), (LON + 0.011, LAT + 0.001))]
        ),
        ["hole lies outside shell", "near lon", "fix: move the hole"],
    ),
    (
        "overlapping ponds",
        collection(
            _poly_feature(SQUARE, "A"), _poly_feature(rect(LON + 0.001, LAT, 0.002, 0.0018), "B")
        ),
        ["'A' and 'B' overlap", "m2"],
    ),
    (
        "lon 0-360",
        _poly_feature(rect(279.6412, LAT, 0.002, 0.0018)),
        ["longitude 279.641", "0-360", "-80.3588"],
    ),
    (
        "projected metres",
        _poly_feature(rect(500000.0, 3045000.0, 200.0, 180.0)),
        ["projected metres", "EPSG:4326"],
    ),
    ("latitude over 90", _poly_feature(rect(LON, 95.0, 0.002, 0.0018)), ["latitude 95"]),
    (
        "two sites",
        collection(
            _poly_feature(SQUARE, "FL"), _poly_feature(rect(-89.47, 37.70, 0.002, 0.0018), "IL")
        ),
        ["spans", "split the file by site"],
    ),
    (
        "self touching ring",
        _poly_feature(
            [
                _ring(
                    (LON, LAT),
                    (LON + 0.002, LAT),
                    (LON + 0.001, LAT + 0.001),
                    (LON + 0.002, LAT + 0.002),
                    (LON, LAT + 0.002),
                    (LON + 0.001, LAT + 0.001),
                )
            ]
        ),
        ["self-intersection", "near lon"],
    ),
]


@pytest.mark.parametrize(("case", "doc", "words"), DEFECTS, ids=[d[0] for d in DEFECTS])
def test_defects_give_one_line_naming_the_value_and_a_fix(
    case: str, doc: Any, words: list[str]
) -> None:
    text = doc if isinstance(doc, str) else json.dumps(doc)
    with pytest.raises(FarmError) as info:
        parse_farm(text, source="f.geojson")
    message = str(info.value)
    assert "\n" not in message and message.startswith("f.geojson: ")
    assert "fix:" in message
    for w in words:
        assert w in message, message


def test_missing_file_and_directory_are_clear(tmp_path: Path) -> None:
    with pytest.raises(FarmError, match="no such file"):
        load_farm(tmp_path / "nope.geojson")
    with pytest.raises(FarmError, match="is a directory"):
        load_farm(tmp_path)
    binary = tmp_path / "x.geojson"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(FarmError, match="not UTF-8"):
        load_farm(binary)


def test_extent_limit_can_be_raised() -> None:
    farm = load_farm(BAD / "huge_farm_200km.geojson", max_extent_m=300_000)
    assert farm.ponds[0].area_m2 == pytest.approx(23998737817.9, rel=1e-4)


@pytest.mark.parametrize(
    "doc",
    [
        {"type": "Polygon", "coordinates": SQUARE},
        {"type": "MultiPolygon", "coordinates": [SQUARE]},
        feature(SQUARE, name="x"),
        collection(feature(SQUARE, name="x")),
    ],
    ids=["bare polygon", "multipolygon", "feature", "collection"],
)
def test_every_container_form_loads(doc: dict[str, Any]) -> None:
    farm = parse_farm(json.dumps(doc))
    assert len(farm.ponds) == 1
    assert farm.ponds[0].area_m2 == pytest.approx(farm.ponds[0].polygon_m.area, rel=1e-4)


def test_orientation_repeats_and_elevation_do_not_matter() -> None:
    base = parse_farm(json.dumps(feature(SQUARE))).ponds[0]
    ring = SQUARE[0]
    clockwise = [ring[::-1]]
    repeated = [[ring[0], ring[0], ring[1], ring[1], ring[2], ring[3], ring[4]]]
    collinear_extra = [[ring[0], [(ring[0][0] + ring[1][0]) / 2, ring[0][1]], *ring[1:]]]
    elevated = [[[x, y, 12.5] for x, y in ring]]
    for coords in (clockwise, repeated, collinear_extra, elevated):
        pond = parse_farm(json.dumps(feature(coords))).ponds[0]
        # A vertex added on a parallel of latitude moves the geodesic edge by millimetres.
        assert pond.area_m2 == pytest.approx(base.area_m2, rel=1e-5)
        assert pond.polygon_m.symmetric_difference(base.polygon_m).area < 0.5


def test_names_come_from_name_id_or_number_then_the_index() -> None:
    docs = collection(
        feature(rect(LON, LAT, 0.001, 0.001), name="North pond"),
        feature(rect(LON + 0.002, LAT, 0.001, 0.001), id="P-7"),
        feature(rect(LON + 0.004, LAT, 0.001, 0.001), number=41),
        {**feature(rect(LON + 0.006, LAT, 0.001, 0.001)), "id": "fid"},
        feature(rect(LON + 0.008, LAT, 0.001, 0.001)),
        feature(
            [rect(LON + 0.010, LAT, 0.001, 0.001), rect(LON + 0.012, LAT, 0.001, 0.001)],
            "MultiPolygon",
            name="twin",
        ),
    )
    names = [p.name for p in parse_farm(json.dumps(docs)).ponds]
    assert names == ["North pond", "P-7", "41", "fid", "#4", "twin part 0", "twin part 1"]


def test_ponds_sharing_a_levee_are_fine() -> None:
    docs = collection(
        feature(rect(LON, LAT, 0.001, 0.001)), feature(rect(LON + 0.001, LAT, 0.001, 0.001))
    )
    assert len(parse_farm(json.dumps(docs)).ponds) == 2


def test_holes_are_kept_and_subtracted_from_the_area() -> None:
    farm = load_farm(MISSIONS / "tx_pond_with_island_and_aerator_holes.geojson")
    pond = farm.ponds[0]
    assert len(pond.holes_lonlat) == 2 and pond.has_holes
    assert pond.area_m2 == pytest.approx(45630.41, rel=1e-4)


def test_the_raw_published_file_is_refused_as_two_sites() -> None:
    with pytest.raises(FarmError, match=r"spans 14\d\d\.\d km"):
        load_farm(FARMS / "haucs_ponds_raw.geojson")


@pytest.mark.parametrize(
    ("lon", "lat"),
    [
        (179.9995, 10.0),
        (-0.0005, -33.9),
        (6.0005, 60.0),
        (-150.0, 78.2),
        (12.0, -54.8),
        (-2.9995, 0.0),
    ],
    ids=["antimeridian", "greenwich south", "utm boundary", "arctic", "far south", "equator"],
)
def test_any_place_on_earth_loads(lon: float, lat: float) -> None:
    ring = [
        [lon, lat],
        [lon + 0.002, lat],
        [lon + 0.002, lat + 0.001],
        [lon, lat + 0.001],
        [lon, lat],
    ]
    ring = [[(x + 180.0) % 360.0 - 180.0, y] for x, y in ring]
    farm = parse_farm(json.dumps(feature([ring])), allow_polar=abs(lat) > 70)
    pond = farm.ponds[0]
    assert pond.polygon_m.area == pytest.approx(pond.area_m2, rel=1e-5)


FLORIDA_SWAPPED = [[[LAT, LON], [LAT, LON + 0.002], [LAT + 0.0018, LON + 0.002], [LAT, LON]]]


def test_a_lat_lon_swap_within_70_degrees_of_longitude_is_refused_naming_the_swap() -> None:
    with pytest.raises(FarmError) as info:
        parse_farm(json.dumps(feature(FLORIDA_SWAPPED, name="P1")), source="f.geojson")
    assert str(info.value) == (
        "f.geojson: feature 'P1': exterior ring position 0: [27.5253, -80.3588]; latitude "
        "-80.3588 is beyond 70 degrees S, where fish farms are rare, and the pair looks like "
        "[lat, lon] swapped (as [lon, lat] it is 27.5253 degrees N); fix: swap every position to "
        "[lon, lat] as RFC 7946 wants, or pass --allow-polar for a real farm there"
    )
    polar = parse_farm(json.dumps(feature(FLORIDA_SWAPPED)), allow_polar=True)
    assert polar.georef.lat_deg == pytest.approx(-80.358, abs=1e-3)


def test_a_polar_farm_that_is_no_swap_is_refused_without_naming_one() -> None:
    svalbard = rect(100.0, 78.2, 0.002, 0.001)  # |lon| > 70: swapped it would be no place either
    with pytest.raises(FarmError) as info:
        parse_farm(json.dumps(feature(svalbard)), source="f.geojson")
    message = str(info.value)
    assert "latitude 78.2 is beyond 70 degrees N" in message and "swap" not in message
    assert message.endswith(
        "fix: check the export's coordinates, or pass --allow-polar for a real farm there"
    )
    assert parse_farm(json.dumps(feature(svalbard)), allow_polar=True).ponds
    northern_norway = rect(23.0, 69.9, 0.002, 0.001)  # within 70 degrees: no flag needed
    assert parse_farm(json.dumps(feature(northern_norway))).ponds


# --- KML and other formats ----------------------------------------------------------------------

KML22 = "http://www.opengis.net/kml/2.2"


def _kml_polygon(rings: list[list[list[Any]]]) -> str:
    def coords(ring: list[list[Any]]) -> str:
        return (
            "<coordinates>"
            + " ".join(",".join(str(v) for v in p) for p in ring)
            + ("</coordinates>")
        )

    inner = "".join(
        f"<innerBoundaryIs><LinearRing>{coords(r)}</LinearRing></innerBoundaryIs>"
        for r in rings[1:]
    )
    return (
        f"<Polygon><outerBoundaryIs><LinearRing>{coords(rings[0])}</LinearRing>"
        f"</outerBoundaryIs>{inner}</Polygon>"
    )


def _kml(*placemarks: tuple[str, list[list[list[Any]]]], ns: str = KML22) -> str:
    """KML text of named Polygon placemarks, in the namespace given."""
    body = "".join(
        f"<Placemark><name>{name}</name>{_kml_polygon(rings)}</Placemark>"
        for name, rings in placemarks
    )
    xmlns = f' xmlns="{ns}"' if ns else ""
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<kml{xmlns}><Document>{body}</Document></kml>'


HOLE = _ring((LON + 0.0005, LAT + 0.0005), (LON + 0.001, LAT + 0.0005), (LON + 0.001, LAT + 0.001))
BOWTIE = [_ring((LON, LAT), (LON + 0.002, LAT + 0.002), (LON + 0.002, LAT), (LON, LAT + 0.002))]

# (case, rings of one pond 'P1'): each refused with the same message from KML as from GeoJSON
KML_DEFECTS = [
    ("unclosed ring", [SQUARE[0][:-1]]),
    ("three positions", [[*SQUARE[0][:2], SQUARE[0][0]]]),
    ("nan", [[SQUARE[0][0], [LON + 0.002, float("nan")], *SQUARE[0][2:]]]),
    ("bow-tie", BOWTIE),
    (
        "hole outside",
        [SQUARE[0], _ring((LON + 0.01, LAT), (LON + 0.011, LAT), (LON + 0.011, LAT + 0.001))],
    ),
    ("lat lon swapped", [[[y, x] for x, y in SQUARE[0]]]),
    ("0-360", rect(279.6412, LAT, 0.002, 0.0018)),
]


@pytest.mark.parametrize(("case", "rings"), KML_DEFECTS, ids=[c for c, _ in KML_DEFECTS])
def test_kml_defects_get_the_geojson_message(case: str, rings: list[list[list[Any]]]) -> None:
    with pytest.raises(FarmError) as from_kml:
        parse_farm(_kml(("P1", rings)), source="f", fmt="kml")
    # GeoJSON has no NaN: the same position written as a JSON string is refused as not a number
    text = json.dumps(feature(rings, name="P1")).replace("NaN", '"nan"')
    with pytest.raises(FarmError) as from_json:
        parse_farm(text, source="f")
    if case == "nan":
        assert "latitude nan is not finite" in str(from_kml.value)
        assert 'latitude "nan" is not a number' in str(from_json.value)
    else:
        assert str(from_kml.value) == str(from_json.value)


def test_the_sample_kml_farm_loads_names_holes_and_multigeometry_parts() -> None:
    farm = load_farm(MISSIONS / "fl_fort_pierce_ponds.kml")
    names = [p.name for p in farm.ponds]
    assert names == ["North pond", "South pond", "Twin ponds part 0", "Twin ponds part 1"]
    north = farm.ponds[0]
    assert len(north.holes_lonlat) == 1 and north.has_holes
    assert north.area_m2 == pytest.approx(7640.9, abs=0.1)  # 7662.9 less the 22 m2 aerator
    assert [p.feature_index for p in farm.ponds] == [0, 1, 2, 2]


def test_kml_and_geojson_of_the_same_ponds_give_the_same_farm() -> None:
    ponds = [("A", [SQUARE[0], HOLE]), ("B", rect(LON + 0.003, LAT, 0.001, 0.001))]
    from_kml = parse_farm(_kml(*ponds), fmt="kml")
    from_json = parse_farm(json.dumps(collection(*(feature(r, name=n) for n, r in ponds))))
    assert [p.name for p in from_kml.ponds] == ["A", "B"]
    for a, b in zip(from_kml.ponds, from_json.ponds, strict=True):
        assert a.exterior_lonlat == b.exterior_lonlat and a.holes_lonlat == b.holes_lonlat
        assert a.area_m2 == b.area_m2


@pytest.mark.parametrize("ns", ["http://earth.google.com/kml/2.1", ""], ids=["kml 2.1", "no ns"])
def test_older_and_namespace_less_kml_is_read_as_kml_22(ns: str, tmp_path: Path) -> None:
    path = tmp_path / "farm.xml"  # not .kml: found by its content
    path.write_text(_kml(("old", SQUARE), ns=ns))
    assert [p.name for p in load_farm(path).ponds] == ["old"]


@pytest.mark.parametrize(
    ("text", "words"),
    [
        (f'<kml xmlns="{KML22}"><Document><Placemark>', ["invalid KML (XML) at line 1", "fix:"]),
        (f'<kml xmlns="{KML22}"><Document></Document></kml>', ["no pond polygons"]),
        (
            f'<kml xmlns="{KML22}"><Placemark><name>pump</name><Point><coordinates>{LON},{LAT}'
            "</coordinates></Point></Placemark></kml>",
            ["feature 'pump': geometry type 'Point' is not a pond outline"],
        ),
        (
            f'<kml xmlns="{KML22}"><Placemark><name>m</name><MultiGeometry>'
            f"{_kml_polygon(SQUARE)}<Point><coordinates>{LON},{LAT}</coordinates></Point>"
            "</MultiGeometry></Placemark></kml>",
            ["'MultiGeometry of Point, Polygon' is not a pond outline"],
        ),
        (
            f'<kml xmlns="{KML22}"><Placemark><name>e</name></Placemark></kml>',
            ["feature 'e': geometry is null"],
        ),
        (
            _kml(("x", SQUARE)).replace(str(LAT), "abc", 1),
            ["unreadable KML (could not convert string to float: 'abc')", "ogr2ogr"],
        ),
    ],
    ids=["truncated", "empty", "point", "multigeometry with a point", "no geometry", "text"],
)
def test_bad_kml_is_one_line_with_a_fix(text: str, words: list[str], tmp_path: Path) -> None:
    path = tmp_path / "farm.kml"
    path.write_text(text)
    with pytest.raises(FarmError) as info:
        load_farm(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: ") and "fix:" in message
    for w in words:
        assert w in message, message


@pytest.mark.parametrize(
    ("name", "data", "words"),
    [
        ("farm.shp", b"\x00\x00\x27\x0a" + bytes(96), "an ESRI shapefile, not GeoJSON or KML"),
        ("ponds.zip", b"PK\x03\x04rest", "a zip archive (a zipped shapefile?)"),
        (
            "farm.kmz",
            b"PK\x03\x04rest",
            "a KMZ (zipped KML), not GeoJSON or KML; fix: convert it "
            "(a KMZ: unzip it and give its doc.kml)",
        ),
        ("farm.geojson", b"PK\x03\x04rest", "a zip archive (a zipped shapefile or a KMZ?)"),
        ("farm.gpkg", b"SQLite format 3\x00", "a GeoPackage"),
        ("track.gpx", b"<gpx></gpx>", "a GPX file"),
        ("farm.xml", b"<gpx></gpx>", "XML but not KML (no <kml> element)"),
    ],
)
def test_other_formats_get_one_line_saying_how_to_convert(
    name: str, data: bytes, words: str, tmp_path: Path
) -> None:
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(FarmError) as info:
        load_farm(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and words in message, message
    if "XML" not in words:
        assert message.endswith(f"ogr2ogr -f GeoJSON farm.geojson {path}")
