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
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any, NoReturn

from gcs.core.errors import GcsError, InputError, ParamError, plural
from gcs.core.frames import LatLon
from gcs.core.helpformat import RealDefaultsHelpFormatter as _HelpFormatter
from gcs.planning.farm import DEFAULT_MAX_EXTENT_M
from gcs.planning.plan import MODES, SAMPLE_KINDS, PlanParams
from gcs.planning.sanity import DEFAULT_MAX_ITEMS
from gcs.planning.sorties import DEFAULT_ENDURANCE_MIN, DEFAULT_RESERVE_PCT, DEFAULT_SWAP_MIN

#: `haucs plan`'s defaults are the planner's own (`PlanParams`), so the two cannot drift apart.
PLAN_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(PlanParams)}


def _version() -> str:
    """The installed package's version (package metadata), or "unknown" when run from a tree
    that was never installed."""
    from importlib import metadata

    try:
        return metadata.version("haucs-gcs")
    except metadata.PackageNotFoundError:
        return "unknown"


class _Parser(argparse.ArgumentParser):
    """argparse, but bad arguments give the house's one-line error, and ``-33.9,18.4`` (a
    southern or western LAT,LON) is a value, not an unknown option."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d[\d.,eE+-]*$")

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"haucs: error: {message}; see '{self.prog} --help'\n")
        raise SystemExit(2)


def _lat_lon(text: str) -> LatLon:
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
    return LatLon(lat, lon)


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


def _endurance_min(text: str) -> float:
    try:
        return _positive(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} must be a number of minutes > 0 (a full battery's flight time; a "
            "HAUCS-class AUP flies 20-30); fix: give e.g. 25"
        ) from None


def _reserve_pct(text: str) -> float:
    value = _non_negative(text)
    if value >= 100:
        raise argparse.ArgumentTypeError(
            f"{text!r} must be below 100 (the share of the battery every sortie lands with); "
            "fix: give e.g. 25"
        )
    return value


def _whole_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= `minimum`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be >= {minimum}")
        return value

    return parse


_whole_positive = _whole_at_least(1)
_count = _whole_at_least(0)


def build_parser() -> argparse.ArgumentParser:
    """The ``haucs`` argument parser."""
    parser = _Parser(prog="haucs", description="Ground control for HAUCS fish-farm drones (AUPs).")
    parser.add_argument("--version", action="version", version=f"haucs {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    p = sub.add_parser(
        "plan",
        help="plan minimum-width back-and-forth coverage of a farm, or pond sampling",
        description=(
            "Plan back-and-forth coverage of every pond along its minimum-width direction (or, "
            "with --mode sampling, one water sample per pond and the fleet it takes to sample "
            "every pond once per --revisit-s) and write plan.json, aup-N.plan (QGroundControl), "
            "aup-N.waypoints (QGC WPL 110), plan.geojson and plan.png."
        ),
        formatter_class=_HelpFormatter,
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
    p.add_argument(
        "--aups",
        type=int,
        default=PLAN_DEFAULTS["aups"],
        help="number of AUPs sharing the farm (1-50)",
    )
    p.add_argument(
        "--home",
        type=_lat_lon,
        action="append",
        metavar="LAT,LON",
        help="take-off point: once (every AUP's) or once per AUP, in AUP order (default: the "
        "first corner of the first pond, on its levee)",
    )
    p.add_argument(
        "--land",
        type=_lat_lon,
        action="append",
        metavar="LAT,LON",
        help="landing point: once (every AUP's) or once per AUP (default: each AUP's take-off "
        "point)",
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
        default=PLAN_DEFAULTS["flavour"],
        help="autopilot the mission items are for",
    )
    p.add_argument(
        "--mode",
        choices=MODES,
        default=PLAN_DEFAULTS["mode"],
        help="coverage: back-and-forth lines over every pond; sampling: one sample per pond",
    )
    # The sampling options are absent unless given (so --mode coverage can refuse them); their
    # defaults are PlanParams' and stated in the help.
    p.add_argument(
        "--dwell-s",
        type=_non_negative,
        help="sampling: time on the water or hovering at each pond, s "
        f"(default {PLAN_DEFAULTS['dwell_s']:g})",
        default=argparse.SUPPRESS,
    )
    p.add_argument(
        "--revisit-s",
        type=_positive,
        help="sampling: sample every pond at least this often, s "
        f"(default {PLAN_DEFAULTS['revisit_s']:g})",
        default=argparse.SUPPRESS,
    )
    p.add_argument(
        "--sample",
        choices=SAMPLE_KINDS,
        help="sampling: hover at --sample-alt-m, or land on the water (ArduPilot only) "
        f"(default {PLAN_DEFAULTS['sample']})",
        default=argparse.SUPPRESS,
    )
    p.add_argument(
        "--sample-alt-m",
        type=_positive,
        help="sampling: hover altitude above home, metres "
        f"(default {PLAN_DEFAULTS['sample_alt_m']:g})",
        default=argparse.SUPPRESS,
    )
    p.add_argument(
        "--max-extent-km",
        type=_positive,
        default=DEFAULT_MAX_EXTENT_M / 1000,
        help="refuse farms larger than this corner to corner, km",
    )
    p.add_argument(
        "--max-items",
        type=_whole_positive,
        help="warn when an AUP's mission has more items than this (default: what the autopilot "
        f"holds: {', '.join(f'{k} {v}' for k, v in DEFAULT_MAX_ITEMS.items())}, home included)",
    )
    p.add_argument(
        "--endurance-min",
        type=_endurance_min,
        default=DEFAULT_ENDURANCE_MIN,
        help="flight time of a full battery, minutes (a HAUCS-class AUP flies 20-30): the work is "
        "cut into sorties that each land with --reserve-pct left; more than one warns",
    )
    p.add_argument(
        "--reserve-pct",
        type=_reserve_pct,
        default=DEFAULT_RESERVE_PCT,
        help="charge every sortie lands with, %% of a full battery (the station's "
        "fleet.battery_reserve_pct, default %(default)g)",
    )
    p.add_argument(
        "--swap-min",
        type=_non_negative,
        default=DEFAULT_SWAP_MIN,
        help="time on the ground between two sorties to swap or charge the battery, minutes "
        "(default %(default)g)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse (exit 2, nothing written) instead of warning on --max-items or "
        "--endurance-min",
    )
    p.add_argument(
        "--allow-polar",
        action="store_true",
        help="accept ponds beyond 70 degrees of latitude (refused by default: far more often a "
        "[lat, lon] swap than a farm)",
    )
    p.add_argument(
        "--out",
        type=Path,
        help="output folder (default: ./<farm name>-plan; none with --json unless given)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the plan document on stdout and nothing else; write files only if --out "
        "is given too",
    )
    p.set_defaults(func=_cmd_plan)
    _add_upload_parsers(sub)
    _add_fly_parser(sub)
    _add_demo_parser(sub)
    _add_station_parser(sub)
    _add_server_parser(sub)
    sub.add_parser(
        "sim",
        help="run simulated AUPs that speak MAVLink over UDP (same as python -m sitl_harness)",
        add_help=False,
    )
    return parser


def _add_demo_parser(sub: Any) -> None:
    from gcs.cli.demo import DemoSettings

    d = DemoSettings()
    p = sub.add_parser(
        "demo",
        help="the whole job on the bundled example farm, against simulated AUPs",
        description=(
            "Plan the paper's wind-case farm (or --farm) for several AUPs, start simulated AUPs "
            "in wind with gusts, upload and verify every mission, fly all AUPs at once with the "
            "adaptive sliding-mode loop, and write a report folder (plan files, metrics.json, "
            "pictures, fleet map, summary.json)."
        ),
        formatter_class=_HelpFormatter,
    )
    p.add_argument("--farm", type=Path, help="GeoJSON farm (default: the bundled wind-case farm)")
    p.add_argument("--out", type=Path, default=d.out, help="report folder")
    p.add_argument("--aups", type=int, default=d.aups, help="number of simulated AUPs (1-10)")
    p.add_argument("--swath-m", type=_positive, default=d.swath_m, help="coverage swath, metres")
    p.add_argument("--speed-m-s", type=_positive, default=d.speed_m_s, help="cruise speed, m/s")
    p.add_argument("--wind-n-m-s", type=float, default=d.wind_n_m_s, help="wind towards north")
    p.add_argument("--wind-e-m-s", type=float, default=d.wind_e_m_s, help="wind towards east")
    p.add_argument("--gust-m-s", type=_non_negative, default=d.gust_m_s, help="gust intensity")
    p.add_argument(
        "--speedup",
        type=_positive,
        default=d.speedup,
        help="simulated time runs this many times faster than real time",
    )
    p.add_argument("--seed", type=int, default=d.seed, help="seed of wind and gusts")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument(
        "--http",
        metavar="[HOST:]PORT",
        help="serve the fleet's live map there while it flies (a PORT alone: on 127.0.0.1); "
        "the command token is printed with the address",
    )
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    import math

    from gcs.cli.demo import DemoSettings, run_demo

    if not 1 <= args.aups <= 10:
        raise InputError(f"--aups {args.aups} must be within 1..10 for the demo")
    for name in ("wind_n_m_s", "wind_e_m_s"):
        if not math.isfinite(getattr(args, name)) or abs(getattr(args, name)) > 10:
            raise InputError(f"--{name.replace('_', '-')} {getattr(args, name)} must be in -10..10")
    settings = DemoSettings(
        farm=args.farm,
        out=args.out,
        aups=args.aups,
        swath_m=args.swath_m,
        speed_m_s=args.speed_m_s,
        wind_n_m_s=args.wind_n_m_s,
        wind_e_m_s=args.wind_e_m_s,
        gust_m_s=args.gust_m_s,
        speedup=args.speedup,
        seed=args.seed,
        http=_http_address(args.http),
    )
    _configure_logging(0)
    if not args.json:
        print(
            f"haucs demo: planning, simulating {args.aups} AUP(s), uploading and flying ...",
            flush=True,
        )
    mode = _progress_mode(args)
    summary = run_demo(
        settings,
        progress=sys.stderr if mode is not None else None,
        live=bool(mode),
        said=sys.stderr,
    )
    if args.json:
        sys.stdout.write(json.dumps(summary, allow_nan=False) + "\n")
    else:
        for u in summary["uploads"]:
            print(
                f"{u['name']} (sysid {u['sysid']}): {u['items']} items uploaded, "
                f"verified={u['verified']}"
            )
        for m in summary["flights"]:
            print(
                f"{m['name']}: {m['waypoints_reached']}/{m['waypoints_total']} way-points, "
                f"RMS cross-track {m['rms_cross_track_m']} m, max {m['max_cross_track_m']} m, "
                f"wind estimate ({m['wind_estimate_n_m_s']}, {m['wind_estimate_e_m_s']}) m/s, "
                f"flight {_vehicle_s(m['flight_time_s'], args.speedup)}"
            )
        verdict = "all checks passed" if summary["ok"] else "; ".join(summary["problems"])
        print(f"report in {summary['out']}/ ({summary['wall_s']} s): {verdict}")
    for problem in summary["problems"]:
        sys.stderr.write(f"haucs: error: {problem}\n")
    return 0 if summary["ok"] else 1


def _sysid(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a whole number (a sysid 1..255)"
        ) from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"sysid {value} must be within 1..255")
    return value


def _connect_url(text: str) -> str:
    from gcs.link.endpoint import parse_url

    try:
        parse_url(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


UPLOAD_TIMEOUT_HELP = "give up on a vehicle after this long (discovery + transfer + read-back), s"


def _add_link_arguments(
    p: argparse.ArgumentParser,
    *,
    timeout_s: float = 120.0,
    timeout_help: str = UPLOAD_TIMEOUT_HELP,
) -> None:
    p.add_argument(
        "--connect",
        required=True,
        type=_connect_url,
        metavar="URL",
        help="udpin:HOST:PORT (listen), udpout:HOST:PORT, tcp:HOST:PORT or /dev/ttyX[,BAUD]",
    )
    p.add_argument(
        "--timeout-s",
        type=_positive,
        default=timeout_s,
        help=timeout_help,
    )
    p.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key, 64 hex digits")
    p.add_argument(
        "--signing-state",
        type=Path,
        metavar="FILE",
        help="where the last signing timestamp of the key is kept across runs (default: "
        "$XDG_STATE_HOME/haucs/signing-<key id>.json, else ~/.local/state/haucs/)",
    )
    p.add_argument("--gcs-sysid", type=_sysid, default=255, help="our own MAVLink sysid")
    p.add_argument(
        "--speedup",
        type=_positive,
        default=1.0,
        help="run our timers K times faster (only against a simulator run with --speedup K)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log to stderr (-vv: debug)")


def _configure_logging(verbose: int) -> None:
    """Library warnings go to stderr only with -v: by default each vehicle gets one line."""
    import logging

    if verbose:
        logging.basicConfig(
            level=logging.INFO if verbose == 1 else logging.DEBUG,
            stream=sys.stderr,
            format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        )
    else:
        logging.getLogger("gcs").addHandler(logging.NullHandler())


def _add_upload_parsers(sub: Any) -> None:
    p = sub.add_parser(
        "upload",
        help="upload each AUP's mission from plan.json to its vehicle and verify it",
        description=(
            "Upload every AUP's mission items (plan.json) to the vehicle with its sysid, all "
            "vehicles at once, then read each mission back: a vehicle succeeds only when the "
            "read-back matches. Never arms a vehicle or starts a mission."
        ),
        formatter_class=_HelpFormatter,
    )
    p.add_argument("plan", type=Path, help="plan.json written by haucs plan")
    p.add_argument(
        "--sysid",
        type=_sysid,
        help="only the AUP with this sysid (a one-AUP plan: send it to this vehicle)",
    )
    p.add_argument(
        "--flavour",
        choices=("px4", "ardupilot"),
        help="the vehicles' autopilot (default: from their HEARTBEAT)",
    )
    _add_link_arguments(p)
    p.set_defaults(func=_cmd_upload)
    d = sub.add_parser(
        "download",
        help="download a vehicle's mission (QGC WPL 110 file or a summary)",
        description=(
            "Read the mission the vehicle with --sysid holds and print a summary of its items "
            "(with --json: every item); with --out, also write it as a QGC WPL 110 .waypoints "
            "file for MAVProxy or Mission Planner. Changes nothing on the vehicle."
        ),
        formatter_class=_HelpFormatter,
    )
    d.add_argument("--sysid", type=_sysid, required=True, help="the vehicle's sysid")
    d.add_argument("--out", type=Path, help="write the mission to this .waypoints file")
    _add_link_arguments(d)
    d.set_defaults(func=_cmd_download)


def _link_settings(args: argparse.Namespace) -> Any:
    from gcs.link.endpoint import LinkSettings, default_signing_state_path, parse_signing_key

    key = parse_signing_key(args.signing_key) if args.signing_key is not None else None
    state = args.signing_state
    if key is not None and state is None:
        state = default_signing_state_path(key)
    return LinkSettings(sysid=args.gcs_sysid, signing_key=key, signing_state=state)


def _select_jobs(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from gcs.planfile.read import load_plan

    jobs = load_plan(args.plan)
    if args.flavour is not None:
        for job in jobs:
            if job.plan_flavour is not None and job.plan_flavour != args.flavour:
                raise InputError(
                    f"--flavour {args.flavour} contradicts {args.plan}: {job.name} was planned "
                    f"for {job.plan_flavour}; re-plan with haucs plan --flavour {args.flavour}"
                )
    if args.sysid is None:
        return jobs
    chosen = [job for job in jobs if job.sysid == args.sysid]
    if chosen:
        return tuple(chosen)
    if len(jobs) == 1:
        return (replace(jobs[0], sysid=args.sysid),)
    raise InputError(
        f"--sysid {args.sysid}: {args.plan} has no AUP with that sysid; its AUPs have sysids "
        f"{', '.join(str(j.sysid) for j in jobs)}"
    )


def _progress_mode(args: argparse.Namespace) -> bool | None:
    """How a long command shows its progress on stderr: True live rows (a terminal), False
    plain log lines (a pipe, a file, a journal, or -v whose log lines would break the rows),
    None nothing (--json: machine-readable output only)."""
    if getattr(args, "json", False):
        return None
    return sys.stderr.isatty() and not getattr(args, "verbose", 0)


def _vehicle_s(vehicle_s: float | None, speedup: float) -> str:
    """A duration in vehicle seconds (a flight), shown as `_elapsed` shows it."""
    return "n/a" if vehicle_s is None else _elapsed(vehicle_s, speedup)


def _elapsed(link_s: float, speedup: float) -> str:
    """A duration measured on the link's clock, in wall seconds, with the vehicle (simulator)
    seconds beside it, labelled, when --speedup makes them differ."""
    wall = f"{link_s / speedup:.2f} s"
    return wall if speedup == 1.0 else f"{wall} ({link_s:.2f} s of vehicle time at {speedup:g}x)"


def _cmd_upload(args: argparse.Namespace) -> int:
    from gcs.cli.progress import UploadBoard
    from gcs.core import aio
    from gcs.flight.upload import upload_fleet
    from gcs.link.endpoint import MavlinkLink

    _configure_logging(args.verbose)
    jobs = _select_jobs(args)
    settings = _link_settings(args)
    mode = _progress_mode(args)
    bars = UploadBoard(sys.stderr, jobs, live=mode) if mode is not None else None

    async def run() -> Any:
        async with MavlinkLink(args.connect, settings, time_scale=args.speedup) as link:
            return await upload_fleet(
                link,
                jobs,
                flavour=args.flavour,
                timeout_s=args.timeout_s,
                on_progress=bars.update if bars is not None else None,
            )

    reports = aio.run(run())
    ok = all(r.ok for r in reports)
    if args.json:
        doc = {"ok": ok, "vehicles": [r.to_json() for r in reports]}
        sys.stdout.write(json.dumps(doc, allow_nan=False) + "\n")
    for r in reports:
        if not r.ok:
            sys.stderr.write(f"haucs: error: {r.name} (sysid {r.sysid}): {r.error}\n")
        elif not args.json:
            print(
                f"{r.name} (sysid {r.sysid}, {r.flavour}): {plural(r.items, 'item')} uploaded "
                f"and verified in {_elapsed(r.seconds, args.speedup)} "
                f"({plural(r.retries, 'retry', 'retries')})"
            )
    return 0 if ok else 1


def _summary(items: Sequence[Any]) -> str:
    from collections import Counter

    from pymavlink.dialects.v20 import common as mavlink2

    names = mavlink2.enums["MAV_CMD"]
    counts = Counter(
        names[i.command].name.removeprefix("MAV_CMD_") if i.command in names else str(i.command)
        for i in items
    )
    return ", ".join(f"{n} {name}" for name, n in counts.most_common())


def _cmd_download(args: argparse.Namespace) -> int:
    from gcs.core import aio
    from gcs.flight.upload import download
    from gcs.link.endpoint import MavlinkLink
    from gcs.planfile.export import item_dict, waypoints_text, write_files

    if args.out is not None and args.out.is_dir():
        raise InputError(f"--out {args.out} is a folder; give a file name like mission.waypoints")
    _configure_logging(args.verbose)
    settings = _link_settings(args)

    async def run() -> Any:
        async with MavlinkLink(args.connect, settings, time_scale=args.speedup) as link:
            return await download(link, args.sysid, timeout_s=args.timeout_s)

    got = aio.run(run())
    rows = [item_dict(i) for i in got.items]
    ardupilot = got.flavour == "ardupilot"
    if ardupilot and rows:
        rows[0]["kind"] = "home"  # ArduPilot keeps its home at seq 0
    if got.home_e7 is not None:
        home = {"lat_deg": got.home_e7[0] / 1e7, "lon_deg": got.home_e7[1] / 1e7}
    else:
        first = next((i for i in got.items if i.x or i.y), None)
        home = {
            "lat_deg": first.x / 1e7 if first else 0.0,
            "lon_deg": first.y / 1e7 if first else 0.0,
        }
    if args.out is not None and rows:
        text = waypoints_text({"items": rows, "home": home})
        write_files(
            args.out.parent if str(args.out.parent) else Path("."), {args.out.name: text.encode()}
        )
    if args.json:
        doc = {
            "sysid": got.sysid,
            "flavour": got.flavour,
            "items": rows,
            "home": home,
            "seconds": round(got.seconds / args.speedup, 3),  # wall
            "vehicle_seconds": round(got.seconds, 3),  # the link's clock (--speedup)
            "retries": got.retries,
            "out": str(args.out) if args.out is not None and rows else None,
        }
        sys.stdout.write(json.dumps(doc, allow_nan=False) + "\n")
        return 0
    where = f"; wrote {args.out}" if args.out is not None and rows else ""
    if args.out is not None and not rows:
        where = f"; nothing written to {args.out} (the vehicle has no mission)"
    print(
        f"vehicle {got.sysid} ({got.flavour or 'unknown autopilot'}): {len(got.items)} mission "
        f"items{': ' + _summary(got.items) if got.items else ''}{where}"
    )
    return 0


def _add_fly_parser(sub: Any) -> None:
    from gcs.flight.fly import SETPOINTS, FlySettings

    p = sub.add_parser(
        "fly",
        help="fly each AUP's plan: offboard sliding-mode tracking (or the vehicle's AUTO)",
        description=(
            "Arm, take off, track the plan's way-points with offboard velocity setpoints "
            "(smc: adaptive sliding mode; smc-fixed: no wind adaptation; p: proportional), land "
            "at the plan's landing point and disarm; or (auto) upload the mission and fly it in "
            "the vehicle's own AUTO mode. All AUPs at once; writes metrics and pictures with "
            "--report."
        ),
        formatter_class=_HelpFormatter,
    )
    p.add_argument("plan", type=Path, help="plan.json written by haucs plan")
    p.add_argument(
        "--sysid", type=_sysid, help="only the AUP with this sysid (a one-AUP plan: this vehicle)"
    )
    p.add_argument(
        "--controller",
        choices=("smc", "smc-fixed", "p", "auto"),
        default="smc",
        help="tracking law, or auto: the vehicle's own mission mode",
    )
    p.add_argument(
        "--rate-hz",
        type=_positive,
        default=25.0,
        help="position messages and setpoints per second (20-50)",
    )
    p.add_argument(
        "--setpoints",
        choices=SETPOINTS,
        help="what the offboard loop sends: velocity only, or the reference point as a position "
        "target with the law's velocity as feed-forward (default: position on ArduPilot, "
        "velocity on PX4)",
    )
    p.add_argument(
        "--tilt-limit-deg",
        type=_positive,
        metavar="DEG",
        help="the vehicle's tilt limit for the lean governor (default: read ANGLE_MAX / "
        "MPC_TILTMAX_AIR from the vehicle)",
    )
    p.add_argument(
        "--upload",
        action="store_true",
        help="also upload (and verify) the mission before an offboard flight",
    )
    f = FlySettings()
    p.add_argument(
        "--arm-timeout-s",
        type=_positive,
        default=f.arm_timeout_s,
        help="wait this long (vehicle seconds) for a vehicle that is not armable yet, e.g. "
        "just booted, showing its pre-arm reasons",
    )
    p.add_argument("--report", type=Path, metavar="DIR", help="write metrics.json and pictures")
    p.add_argument(
        "--tlog",
        type=Path,
        metavar="FILE",
        help="record every MAVLink frame received and sent, time-stamped (.tlog, as MAVProxy)",
    )
    p.add_argument(
        "--yes",
        action="store_true",
        help="arm and fly without asking (asked only when stdin is a terminal)",
    )
    _add_link_arguments(
        p,
        timeout_s=f.discovery_timeout_s,
        timeout_help=(
            "give up on a vehicle whose first HEARTBEAT has not come within this long, s (the "
            f"flight's own steps have fixed limits: take-off {f.takeoff_timeout_s:g} s, path "
            f"tracking {f.flight_timeout_s / 60:g} min, landing {f.land_timeout_s:g} s, a lost "
            f"link {f.resume_timeout_s:g} s, all in vehicle time)"
        ),
    )
    p.set_defaults(func=_cmd_fly)


def _stdin_is_terminal() -> bool:
    """True when a person may be at the keyboard (never under a script, a pipe or a test)."""
    return sys.stdin is not None and sys.stdin.isatty()


def _confirm_flight(args: argparse.Namespace, plans: Sequence[Any]) -> bool:
    """Say on stderr what `haucs fly` is about to do and ask; True only for "y" or "yes"."""
    how = (
        "upload its mission and fly it in the vehicle's AUTO mode"
        if args.controller == "auto"
        else f"track its way-points with offboard setpoints ({args.controller})"
    )
    lines = [
        f"haucs fly: {args.plan} over {args.connect}: each vehicle below will be ARMED, TAKE "
        f"OFF, {how}, land at its landing point and disarm:"
    ]
    for p in plans:
        samples = p.kinds.count("sample")
        what = plural(samples, "sample point") if samples else plural(len(p.kinds), "way-point")
        lines.append(f"  {p.name} (sysid {p.sysid}): {what} at {p.alt_m:g} m, {p.speed_m_s:g} m/s")
    sys.stderr.write(
        "\n".join(lines) + f"\narm and take off {plural(len(plans), 'vehicle')}? [y/N] "
    )
    sys.stderr.flush()
    answer = sys.stdin.readline()
    return answer.strip().lower() in ("y", "yes")


def _cmd_fly(args: argparse.Namespace) -> int:
    from gcs.cli.progress import FlyBoard
    from gcs.core import aio
    from gcs.flight.fly import FlySettings, fly_fleet
    from gcs.link.endpoint import MavlinkLink
    from gcs.mavlink.tlog import TlogRecorder
    from gcs.planfile.read import load_fly_plans

    _configure_logging(args.verbose)
    plans = load_fly_plans(args.plan)
    if args.sysid is not None:
        chosen = [p for p in plans if p.sysid == args.sysid]
        if not chosen and len(plans) == 1:
            chosen = [plans[0].with_sysid(args.sysid)]
        if not chosen:
            raise InputError(
                f"--sysid {args.sysid}: {args.plan} has no AUP with that sysid; its AUPs have "
                f"sysids {', '.join(str(p.sysid) for p in plans)}"
            )
        plans = tuple(chosen)
    if not 2.0 <= args.rate_hz <= 50.0:
        raise InputError(f"--rate-hz {args.rate_hz:g} must be within 2..50 (target 20-50)")
    if args.tilt_limit_deg is not None and not 5.0 <= args.tilt_limit_deg < 90.0:
        raise InputError(
            f"--tilt-limit-deg {args.tilt_limit_deg:g} must be within 5..90 (the vehicle's "
            "ANGLE_MAX in degrees, e.g. 30 on ArduCopter); fix: give it, or leave it out to "
            "read it from the vehicle"
        )
    if not args.yes and _stdin_is_terminal() and not _confirm_flight(args, plans):
        sys.stderr.write("haucs: not flown: nothing was armed (answer y to fly, or pass --yes)\n")
        return 1
    settings = FlySettings(
        controller=args.controller,
        position_rate_hz=args.rate_hz,
        upload=args.upload,
        arm_timeout_s=args.arm_timeout_s,
        discovery_timeout_s=args.timeout_s,
        setpoints=args.setpoints,
        tilt_limit_deg=args.tilt_limit_deg,
    )
    mode = _progress_mode(args)
    lines = (
        FlyBoard(sys.stderr, plans, live=mode, speedup=args.speedup) if mode is not None else None
    )
    link_settings = _link_settings(args)
    tlog = TlogRecorder.open(args.tlog) if args.tlog is not None else None  # the last check

    async def run() -> Any:
        async with MavlinkLink(args.connect, link_settings, time_scale=args.speedup) as link:
            link.core.recorder = tlog
            return await fly_fleet(
                link, plans, settings, on_status=lines.update if lines is not None else None
            )

    try:
        results = aio.run(run())
    finally:
        if tlog is not None:
            tlog.close()
            if tlog.error is not None:
                sys.stderr.write(f"haucs: warning: --tlog: {tlog.path}: {tlog.error}\n")
    from gcs.flight.report import flight_metrics, write_report

    metrics = [flight_metrics(r) for r in results]
    if args.report is not None:
        write_report(args.report, results)
    ok = all(r.ok for r in results)
    if args.json:
        doc = {"ok": ok, "report": str(args.report) if args.report else None, "aups": metrics}
        sys.stdout.write(json.dumps(doc, allow_nan=False) + "\n")
    for r, m in zip(results, metrics, strict=True):
        if not r.ok:
            sys.stderr.write(
                f"haucs: error: {r.name} (sysid {r.sysid}): {r.outcome}: {r.message}\n"
            )
        elif not args.json:
            rms = m["rms_cross_track_m"]
            samples = (
                f"{m['samples_done']}/{m['samples_total']} samples, "
                if m.get("samples_total")
                else ""
            )
            print(
                f"{r.name} (sysid {r.sysid}, {r.controller}): landed; "
                f"{m['waypoints_reached']}/{m['waypoints_total']} way-points, {samples}RMS "
                f"cross-track {rms if rms is not None else 'n/a'} m, max "
                f"{m['max_cross_track_m']} m, flight {_vehicle_s(m['flight_time_s'], args.speedup)}"
            )
    return 0 if ok else 1


#: PlanParams inputs that `haucs plan` takes as options of the same name (``alt_m``: ``--alt-m``).
_PLAN_OPTIONS = frozenset(
    (
        "swath_m",
        "margin_m",
        "alt_m",
        "speed_m_s",
        "aups",
        "observation_points",
        "dwell_s",
        "revisit_s",
        "sample_alt_m",
    )
)


def _plan_option(name: str) -> str:
    """The `haucs plan` option that sets the PlanParams input ``name`` (else the name itself)."""
    return "--" + name.replace("_", "-") if name in _PLAN_OPTIONS else name


def _cmd_plan(args: argparse.Namespace) -> int:
    from gcs.planfile.export import plan_document, render_files, write_files
    from gcs.planfile.plot import plan_png
    from gcs.planning.farm import load_farm
    from gcs.planning.plan import PlanParams
    from gcs.planning.planner import plan_farm
    from gcs.planning.sanity import check_inputs, mission_problems

    sampling = {
        name: getattr(args, name)
        for name in ("dwell_s", "revisit_s", "sample", "sample_alt_m")
        if hasattr(args, name)
    }
    if sampling and args.mode != "sampling":
        name, value = next(iter(sampling.items()))
        flag = "--" + name.replace("_", "-")
        shown = f"{value:g}" if isinstance(value, float) else value
        raise InputError(
            f"{flag} {shown} applies to --mode sampling only; fix: add --mode sampling or drop "
            f"{flag}"
        )
    # --json alone prints the document and writes nothing; --out writes the files as well.
    out_dir: Path | None = args.out
    if out_dir is None and not args.json:
        out_dir = Path(f"{args.farm.stem}-plan")
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out: {out_dir}; exists and is not a folder; fix: give a folder path")
    try:
        params = PlanParams(
            swath_m=args.swath_m,
            margin_m=args.margin_m,
            alt_m=args.alt_m,
            speed_m_s=args.speed_m_s,
            observation_points=args.observation_points,
            aups=args.aups,
            flavour=args.flavour,
            homes_lat_lon_deg=tuple(args.home or ()),
            lands_lat_lon_deg=tuple(args.land or ()),
            mode=args.mode,
            endurance_s=args.endurance_min * 60.0,
            reserve_pct=args.reserve_pct,
            swap_s=args.swap_min * 60.0,
            **sampling,
        )
        farm = load_farm(
            args.farm, max_extent_m=args.max_extent_km * 1000.0, allow_polar=args.allow_polar
        )
        check_inputs(farm, params)
        plan = plan_farm(farm, params)
    except ParamError as exc:
        raise InputError(exc.render(_plan_option(exc.name))) from None
    doc = plan_document(plan)
    problems = mission_problems(doc["aups"], args.max_items, args.endurance_min, args.reserve_pct)
    if problems and args.strict:
        more = f" (and {plural(len(problems) - 1, 'more problem')})" if len(problems) > 1 else ""
        raise InputError(problems[0] + more)
    for warning in (*plan.warnings, *problems):
        sys.stderr.write(f"haucs: warning: {warning}\n")
    files: dict[str, bytes] = {}
    if out_dir is not None:
        files = render_files(plan, doc)
        files["plan.png"] = plan_png(plan)
        write_files(out_dir, files)
    if args.json:
        sys.stdout.write(json.dumps(doc, allow_nan=False) + "\n")
        return 0
    if "sampling" in doc:
        _print_sampling(doc)
    else:
        for aup in doc["aups"]:
            lines = sum(a["lines"] for a in doc["areas"] if a["aup"] == aup["name"])
            print(
                f"{aup['name']}: {len(aup['areas'])} area(s), {plural(lines, 'line')}, "
                f"{aup['path_length_m'] / 1000:.2f} km, ~{aup['duration_s'] / 60:.1f} min, "
                f"{plural(len(aup['items']), 'mission item')} ({aup['flavour']})"
            )
    print(f"wrote {', '.join(sorted(files))} to {out_dir}/")
    return 0


def _print_sampling(doc: dict[str, Any]) -> None:
    """The sampling summary: each AUP's round and its sorties, the whole round with its sorties
    and battery swaps, the revisit verdict, the fleet."""
    s, p = doc["sampling"], doc["params"]
    for aup, timing in zip(doc["aups"], s["aups"], strict=True):
        print(
            f"{aup['name']}: {timing['ponds']} pond(s), {aup['path_length_m'] / 1000:.2f} km, "
            f"round ~{timing['round_s'] / 60:.1f} min in {plural(timing['sorties'], 'sortie')}, "
            f"{len(aup['items'])} mission items ({aup['flavour']})"
        )
    ponds = sum(t["ponds"] for t in s["aups"])
    verdict = "met" if s["met"] else "NOT met"
    last = s["round_s_by_aups"][-1]
    last_min = "--" if last is None else f"{last / 60:.1f}"
    if s["aups_needed"] is not None:
        needed = f"{s['aups_needed']} AUP(s) needed (round ~{last_min} min)"
    else:
        needed = (
            f"not met even with {s['max_aups']} AUPs (round ~{last_min}"
            f" min{', one AUP per pond' if s['max_aups'] == ponds else ''})"
        )
    battery = (
        f"{p['endurance_s'] / 60:g} min battery, {p['reserve_pct']:g} % reserve, "
        f"{p['swap_s'] / 60:g} min swaps"
    )
    print(
        f"round of all {ponds} pond(s) with {len(doc['aups'])} AUP(s): ~{s['round_s'] / 60:.1f} "
        f"min in {plural(s['sorties'], 'sortie')} and {plural(s['swaps'], 'battery swap')} "
        f"({battery}); revisit every {s['revisit_s'] / 60:g} min: {verdict}; {needed}"
    )


def _add_station_parser(sub: Any) -> None:
    p = sub.add_parser(
        "station",
        help="the long-running ground station: plan, upload, fly and watch the whole fleet",
        description=(
            "Plan the farm of CONFIG (TOML) for its AUPs, upload and verify their missions, fly "
            "them, land them on the water in high wind and resume after, share out a lost AUP's "
            "lines, and log every event to STATE_DIR/journal.jsonl so that a restarted station "
            "goes on where the fleet is. The configuration keys are documented in "
            "gcs/station/config.py and the README."
        ),
    )
    p.add_argument("config", type=Path, help="station configuration (TOML)")
    p.add_argument(
        "--status",
        action="store_true",
        help="print the running (or last) station's status as JSON and exit",
    )
    p.add_argument("--json", action="store_true", help="print the final summary as JSON")
    p.add_argument(
        "--http",
        metavar="HOST:PORT",
        help="serve the farm's live map and API there (a PORT alone: on 127.0.0.1); commands "
        "need the token of the config's http_token_file",
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="log to stderr")
    p.set_defaults(func=_cmd_station)


def _cmd_station(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from gcs.cli.progress import StationBoard
    from gcs.core import aio
    from gcs.station.config import load_config
    from gcs.station.station import Station, read_status

    config = load_config(args.config)
    address = _http_address(args.http)
    if args.status:
        sys.stdout.write(json.dumps(read_status(config), allow_nan=False) + "\n")
        return 0
    _configure_logging(args.verbose)
    mode = _progress_mode(args)
    board = (
        StationBoard(sys.stderr, [(a.sysid, a.name) for a in config.aups], live=mode)
        if mode is not None
        else None
    )

    def on_status(doc: dict[str, Any]) -> None:
        if board is not None and doc["t_s"] is not None:
            board.update(doc)

    async def run() -> Any:
        # SIGTERM (a service manager's stop) ends the station like Ctrl-C: the AUPs in the air
        # are told to hold, then land where they are; the journal says so.
        task = asyncio.current_task()
        assert task is not None
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, task.cancel)
        station = Station(config, on_status=on_status)
        side: list[asyncio.Task[None]] = []
        runner = None
        if config.mqtt is not None:
            from gcs.bus.client import StationBus

            side.append(asyncio.create_task(StationBus.attach(station).run(), name="farm-bus"))
        try:
            if address is not None:
                from gcs.web.server import WebSettings, serve

                web = WebSettings(
                    config.http_token, config.http_tiles_url, config.http_tiles_attribution
                )
                runner = await serve(station, web, *address)
                where = f"http://{_url_host(address[0])}:{address[1]}/"
                sys.stderr.write(f"haucs station: live map on {where}\n")
            return await station.run()
        finally:
            for t in side:
                t.cancel()
            if runner is not None:
                await runner.cleanup()

    try:
        summary = aio.run(run())
    except asyncio.CancelledError:
        sys.stderr.write(
            "haucs: stopped (SIGTERM): the AUPs in the air were told to hold, then land; run "
            "the station again to go on from its journal\n"
        )
        return 143
    if args.json:
        sys.stdout.write(json.dumps(summary.to_json(), allow_nan=False) + "\n")
    elif summary.finished:
        print(f"haucs station: {summary.message}")
    if not summary.finished:
        sys.stderr.write(f"haucs: error: {summary.message}\n")
    return 0 if summary.finished else 1


def _add_server_parser(sub: Any) -> None:
    p = sub.add_parser(
        "server",
        help="the central server: several farms' stations over the farm bus, one page",
        description=(
            "Subscribe to every farm's topics on the MQTT broker of CONFIG (TOML), keep the "
            "latest state of every station and AUP, serve one live-map page for all farms, "
            "warn when AUPs of different farms come within separation_m, and relay an "
            "operator's command to the right station. Keys: gcs/server/config.py and "
            "docs/farmbus.md."
        ),
    )
    p.add_argument("config", type=Path, help="server configuration (TOML)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log to stderr")
    p.set_defaults(func=_cmd_server)


def _cmd_server(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from gcs.core import aio
    from gcs.server.central import CentralServer
    from gcs.server.config import load_server_config

    config = load_server_config(args.config)
    _configure_logging(max(args.verbose, 1))  # its warnings (separation, the broker) matter

    async def run() -> None:
        task = asyncio.current_task()
        assert task is not None
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, task.cancel)
        server = CentralServer(config)
        runner = await server.serve()
        host, port = config.listen
        farms = ", ".join(config.farms) if config.farms else "every farm"
        sys.stderr.write(
            f"haucs server: {farms} on {config.broker.host}:{config.broker.port}; page on "
            f"http://{_url_host(host)}:{port}/\n"
        )
        try:
            await server.run(runner)
        finally:
            await runner.cleanup()

    try:
        aio.run(run())
    except asyncio.CancelledError:
        sys.stderr.write("haucs server: stopped\n")
        return 143
    return 0


def _http_address(text: str | None) -> tuple[str, int] | None:
    """--http's (host, port), or None without it."""
    if text is None:
        return None
    from gcs.web.server import parse_address

    return parse_address(text)


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``haucs`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:  # the simulator has its own parser and its own --help
        from sitl_harness.cli import main as sim_main

        return sim_main(argv[1:], prog="haucs sim")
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
