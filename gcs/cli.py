"""``haucs``: the command line. The only module that prints and exits.

Exit status: 0 success, 2 bad input or arguments (one line ``haucs: error: ...`` on stderr),
1 a failed operation.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from gcs.errors import GcsError, InputError
from gcs.farm import DEFAULT_MAX_EXTENT_M

PLAN_DEFAULTS = {
    "swath_m": 10.0,
    "margin_m": 0.0,
    "alt_m": 7.0,
    "speed_m_s": 5.0,
    "observation_points": 4,
}


class _Parser(argparse.ArgumentParser):
    """argparse, but bad arguments give the house's one-line error, and ``-33.9,18.4`` (a
    southern or western LAT,LON) is a value, not an unknown option."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d[\d.,eE+-]*$")

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"haucs: error: {message}; see '{self.prog} --help'\n")
        raise SystemExit(2)


def _lat_lon(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not LAT,LON (two numbers in degrees, latitude first, e.g. 27.53,-80.35)"
        ) from None
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise argparse.ArgumentTypeError(
            f"{text!r} is out of range: latitude within +-90, longitude within +-180 "
            "(LAT,LON order)"
        )
    return lat, lon


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a number > 0")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a number >= 0")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``haucs`` argument parser."""
    parser = _Parser(prog="haucs", description="Ground control for HAUCS fish-farm drones (AUPs).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    p = sub.add_parser(
        "plan",
        help="plan minimum-width back-and-forth coverage of a farm",
        description=(
            "Plan back-and-forth coverage of every pond along its minimum-width direction and "
            "write plan.json, aup-N.plan (QGroundControl), aup-N.waypoints (QGC WPL 110), "
            "plan.geojson and plan.png."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("farm", type=Path, help="GeoJSON file of pond outlines (lon/lat, WGS84)")
    p.add_argument(
        "--swath-m",
        type=_positive,
        default=PLAN_DEFAULTS["swath_m"],
        help="width of the strip one line covers, metres",
    )
    p.add_argument(
        "--margin-m",
        type=_non_negative,
        default=PLAN_DEFAULTS["margin_m"],
        help="keep the lines this far inside each pond's edge, metres",
    )
    p.add_argument(
        "--alt-m",
        type=_positive,
        default=PLAN_DEFAULTS["alt_m"],
        help="flight altitude above home, metres (HAUCS field drones fly at 7 m)",
    )
    p.add_argument(
        "--speed-m-s",
        type=_positive,
        default=PLAN_DEFAULTS["speed_m_s"],
        help="cruise ground speed, m/s",
    )
    p.add_argument("--aups", type=int, default=1, help="number of AUPs (only 1 for now)")
    p.add_argument(
        "--home",
        type=_lat_lon,
        metavar="LAT,LON",
        help="take-off point (default: the first corner of the first pond, on its levee)",
    )
    p.add_argument(
        "--land",
        type=_lat_lon,
        metavar="LAT,LON",
        help="landing point (default: the take-off point)",
    )
    p.add_argument(
        "--observation-points",
        type=_count,
        default=PLAN_DEFAULTS["observation_points"],
        metavar="K",
        help="observation way-points between each two main way-points",
    )
    p.add_argument(
        "--flavour",
        choices=("px4", "ardupilot"),
        default="px4",
        help="autopilot the mission items are for",
    )
    p.add_argument(
        "--max-extent-km",
        type=_positive,
        default=DEFAULT_MAX_EXTENT_M / 1000,
        help="refuse farms larger than this corner to corner, km",
    )
    p.add_argument("--out", type=Path, help="output folder (default: ./<farm name>-plan)")
    p.add_argument(
        "--json", action="store_true", help="print the plan document on stdout and nothing else"
    )
    p.set_defaults(func=_cmd_plan)
    sub.add_parser(
        "sim",
        help="run simulated AUPs that speak MAVLink over UDP (same as python -m sitl_harness)",
        add_help=False,
    )
    return parser


def _cmd_plan(args: argparse.Namespace) -> int:
    from gcs.export import plan_document, render_files, write_files
    from gcs.farm import load_farm
    from gcs.planner import PlanParams, plan_farm
    from gcs.plot import plan_png

    params = PlanParams(
        swath_m=args.swath_m,
        margin_m=args.margin_m,
        alt_m=args.alt_m,
        speed_m_s=args.speed_m_s,
        observation_points=args.observation_points,
        aups=args.aups,
        flavour=args.flavour,
        home_lat_lon_deg=args.home,
        land_lat_lon_deg=args.land,
    )
    farm = load_farm(args.farm, max_extent_m=args.max_extent_km * 1000.0)
    plan = plan_farm(farm, params)
    doc = plan_document(plan)
    files = render_files(plan, doc)
    files["plan.png"] = plan_png(plan)
    out_dir = args.out if args.out is not None else Path(f"{args.farm.stem}-plan")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir}: exists and is not a folder; fix: give a folder path")
    write_files(out_dir, files)
    for warning in plan.warnings:
        sys.stderr.write(f"haucs: warning: {warning}\n")
    if args.json:
        sys.stdout.write(json.dumps(doc, allow_nan=False) + "\n")
        return 0
    for aup in doc["aups"]:
        lines = sum(a["lines"] for a in doc["areas"] if a["aup"] == aup["name"])
        print(
            f"{aup['name']}: {len(aup['areas'])} area(s), {lines} lines, "
            f"{aup['path_length_m'] / 1000:.2f} km, ~{aup['duration_s'] / 60:.1f} min, "
            f"{len(aup['items'])} mission items ({aup['flavour']})"
        )
    print(f"wrote {', '.join(sorted(files))} to {out_dir}/")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``haucs`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:  # the simulator has its own parser and its own --help
        from sitl_harness.cli import main as sim_main

        return sim_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except InputError as exc:
        sys.stderr.write(f"haucs: error: {exc}\n")
        return 2
    except GcsError as exc:
        sys.stderr.write(f"haucs: error: {exc}\n")
        return 1
    except OSError as exc:
        sys.stderr.write(f"haucs: error: {exc.filename or ''}: {exc.strerror}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("haucs: interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
