"""Command line of the simulator: ``python -m sitl_harness`` / ``haucs sim`` (docs/architecture.md,
the simulator's contract).

Prints one line per vehicle (sysid and addresses) on stdout once its socket is bound, runs until
SIGINT or SIGTERM, and exits 0. Bad arguments give one line ``sitl_harness: error: ...`` naming
the value and the fix on stderr, and exit status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from pymavlink.dialects.v20 import common as mavlink2

from gcs.core.helpformat import RealDefaultsHelpFormatter
from sitl_harness.faults import FaultSettings
from sitl_harness.physics import DriftEvent, VehicleLimits, WindSettings, WindStep
from sitl_harness.plant import FLAVOUR_PLANT, PLANTS
from sitl_harness.sim import (
    RadioOutage,
    SimSettings,
    Simulation,
    VehicleAddress,
    VehicleFailure,
    serve,
)
from sitl_harness.transport import Address

__all__ = ["main"]

PROG = "sitl_harness"
#: Lock-step: each vehicle asks the ground station TIMESYNC this often, sim seconds.
_LOCKSTEP_TIMESYNC_S = 0.1


class UsageError(ValueError):
    """A bad command-line value (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see --help)")


def _float(
    name: str,
    text: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    example: str | None = None,
) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(
            f"{name}={text!r} is not a number; give e.g. {example or f'{name} 1.5'}"
        ) from None
    if not math.isfinite(value):
        raise UsageError(f"{name}={text!r} must be a finite number")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise UsageError(f"{name}={text} must be {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and value > hi:
        raise UsageError(f"{name}={text} must be <= {hi:g}")
    return value


def _parse_home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise UsageError(
            f"--home={text!r} must be LAT,LON or LAT,LON,ALT in degrees "
            "(e.g. --home 27.535,-80.352)"
        )
    lat = _float("--home latitude", parts[0], lo=-89.0, hi=89.0)
    lon = _float("--home longitude", parts[1], lo=-180.0, hi=180.0)
    alt = _float("--home altitude", parts[2]) if len(parts) == 3 else 0.0
    return lat, lon, alt


def _parse_address(text: str) -> Address | None:
    if text.lower() == "none":
        return None
    body = text
    for prefix in ("udpout://", "udp://", "udpout:", "udp:"):
        if text.startswith(prefix):
            body = text[len(prefix) :]
            break
    host, sep, port_text = body.rpartition(":")
    if not sep or not host or ":" in host:
        raise UsageError(
            f"--gcs={text!r} must be udpout:HOST:PORT (e.g. udpout:127.0.0.1:14550) or 'none'"
        )
    try:
        port = int(port_text)
    except ValueError:
        raise UsageError(
            f"--gcs={text!r}: port {port_text!r} is not an integer; give "
            "udpout:HOST:PORT (e.g. udpout:127.0.0.1:14550)"
        ) from None
    if not 1 <= port <= 65535:
        raise UsageError(f"--gcs={text!r}: port {port} must be within 1..65535")
    return host, port


def _parse_drift(text: str) -> DriftEvent:
    parts = text.split(":")
    if len(parts) not in (3, 4):
        raise UsageError(
            f"--drift={text!r} must be SEQ:DISTANCE_M:AZIMUTH_DEG[:DURATION_S] "
            "(e.g. --drift 5:20:90)"
        )
    try:
        seq = int(parts[0])
    except ValueError:
        raise UsageError(f"--drift={text!r}: item seq {parts[0]!r} is not an integer") from None
    if seq < 0:
        raise UsageError(f"--drift={text!r}: item seq must be >= 0")
    dist = _float("--drift distance", parts[1], lo=0.0)
    az = _float("--drift azimuth", parts[2])
    dur = _float("--drift duration", parts[3], lo=0.0, lo_open=True) if len(parts) == 4 else 2.0
    return DriftEvent(seq, dist, az, dur)


def _parse_wind_steps(texts: Sequence[str]) -> tuple[WindStep, ...]:
    """Every ``--wind-step T_S:N_M_S,E_M_S``, checked to be in increasing time order."""
    example = "--wind-step 60:3,-1"
    steps: list[WindStep] = []
    for text in texts:
        t_text, sep, wind_text = text.partition(":")
        n_text, comma, e_text = wind_text.partition(",")
        if not (sep and comma):
            raise UsageError(
                f"--wind-step={text!r} must be T_S:N_M_S,E_M_S (e.g. {example}: "
                "from 60 s the mean wind is 3 m/s towards north, 1 m/s towards west)"
            )
        step = WindStep(
            _float("--wind-step time", t_text, lo=0.0, example=example),
            _float("--wind-step north", n_text, example=example),
            _float("--wind-step east", e_text, example=example),
        )
        if steps and step.t_s <= steps[-1].t_s:
            raise UsageError(
                f"--wind-step={text!r} comes after a step at {steps[-1].t_s:g} s; "
                "give the steps in increasing time order"
            )
        steps.append(step)
    return tuple(steps)


def _vehicle_event(
    flag: str, text: str, vehicles: int, times: str, example: str
) -> tuple[int, list[str]]:
    """``INDEX:<times>`` of a per-vehicle scripted event: the vehicle index (within the
    ``vehicles`` simulated) and the time fields, as text."""
    index_text, *time_texts = text.split(":")
    if len(time_texts) != times.count(":") + 1:
        raise UsageError(f"{flag}={text!r} must be INDEX:{times} (e.g. {example})")
    try:
        index = int(index_text)
    except ValueError:
        raise UsageError(
            f"{flag}={text!r}: vehicle index {index_text!r} is not an integer; "
            f"give INDEX:{times} (e.g. {example})"
        ) from None
    if not 0 <= index < vehicles:
        raise UsageError(
            f"{flag}={text!r}: vehicle index {index} must be within "
            f"0..{vehicles - 1} (0-based, below --vehicles={vehicles})"
        )
    return index, time_texts


def _parse_failure(text: str, vehicles: int) -> VehicleFailure:
    """One ``--fail INDEX:T_S``."""
    example = "--fail 1:30: vehicle 1 fails 30 s after the start"
    index, (t_text,) = _vehicle_event("--fail", text, vehicles, "T_S", example)
    return VehicleFailure(index, _float("--fail time", t_text, lo=0.0, example="--fail 1:30"))


def _parse_radio_outage(text: str, vehicles: int) -> RadioOutage:
    """One ``--radio-out INDEX:START_S:END_S``."""
    example = "--radio-out 1:60:120: vehicle 1 is out of radio contact from 60 s to 120 s"
    index, (start_text, end_text) = _vehicle_event(
        "--radio-out", text, vehicles, "START_S:END_S", example
    )
    start_s = _float("--radio-out start", start_text, lo=0.0, example="--radio-out 1:60:120")
    end_s = _float(
        "--radio-out end", end_text, lo=start_s, lo_open=True, example="--radio-out 1:60:120"
    )
    return RadioOutage(index, start_s, end_s)


def _parse_key(text: str) -> bytes:
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise UsageError(
            "--signing-key is not hexadecimal; give 64 hex digits (32 bytes)"
        ) from None
    if len(key) != 32:
        raise UsageError(
            f"--signing-key has {len(key)} bytes; give exactly 64 hex digits (32 bytes)"
        )
    return key


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The argument parser (strings only; values are validated in ``parse_settings``); ``prog``
    is the command's name in its usage line (``haucs sim`` when run through ``haucs``)."""
    p = _Parser(
        prog=prog,
        description="Kinematic MAVLink 2 vehicle simulator (PX4/ArduCopter).",
        formatter_class=RealDefaultsHelpFormatter,
    )
    p.add_argument("--vehicles", default="1", help="number of vehicles (1..50+)")
    p.add_argument("--home", required=True, help="LAT,LON[,ALT] of vehicle 0's home")
    p.add_argument("--home-spacing-m", default="5", help="east offset between vehicle homes")
    p.add_argument(
        "--gcs",
        default="udpout:127.0.0.1:14550",
        help="where every vehicle streams to (udpout:HOST:PORT or none)",
    )
    p.add_argument(
        "--listen-base",
        default="14560",
        help="vehicle i binds 127.0.0.1:LISTEN_BASE+i (0: free ports)",
    )
    p.add_argument("--listen-host", default="127.0.0.1", help=argparse.SUPPRESS)
    p.add_argument("--sysid-base", default="1", help="vehicle i has sysid SYSID_BASE+i")
    p.add_argument("--flavour", "--flavor", default="px4", help="px4 or ardupilot")
    p.add_argument(
        "--plant",
        default=None,
        help="horizontal velocity response: kinematic (the paper's p_dot = v + w), "
        "ardupilot or px4 (the autopilot's own position controller, docs/plant.md; "
        "default: " + ", ".join(f"{v} for {k}" for k, v in FLAVOUR_PLANT.items()) + ")",
    )
    p.add_argument("--wind-n-m-s", default="0", help="mean wind towards north (m/s)")
    p.add_argument("--wind-e-m-s", default="0", help="mean wind towards east (m/s)")
    p.add_argument("--gust-m-s", default="0", help="gust intensity (std dev, m/s)")
    p.add_argument("--gust-tau-s", default="5", help="gust correlation time (s)")
    p.add_argument(
        "--turbulence-m-s",
        default="0",
        help="turbulence as ArduPilot SITL's SIM_WIND_TURB (m/s; docs/plant.md)",
    )
    p.add_argument(
        "--wind-step",
        action="append",
        default=[],
        help="T_S:N_M_S,E_M_S: from sim time T_S (s since start) the mean wind is "
        "(N, E) m/s, gusts on top; repeatable, in increasing time order",
    )
    p.add_argument("--gps-noise-m", default="0", help="std dev of reported position noise (m)")
    p.add_argument("--max-speed-m-s", default="12", help="vehicle airspeed limit (m/s)")
    p.add_argument(
        "--drift",
        action="append",
        default=[],
        help="SEQ:DISTANCE_M:AZIMUTH_DEG[:DURATION_S], repeatable",
    )
    p.add_argument(
        "--fail",
        action="append",
        default=[],
        help="INDEX:T_S: vehicle INDEX (0-based) dies at sim time T_S and goes "
        "silent (its port stays bound); repeatable",
    )
    p.add_argument(
        "--radio-out",
        action="append",
        default=[],
        help="INDEX:START_S:END_S: vehicle INDEX (0-based) hears and sends nothing "
        "from sim time START_S until END_S, flying on; repeatable",
    )
    p.add_argument("--loss", default="0", help="packet loss probability, each direction")
    p.add_argument("--duplicate", default="0", help="packet duplication probability")
    p.add_argument("--reorder", default="0", help="packet reordering probability")
    p.add_argument("--delay-ms", default="0", help="one-way link delay (sim ms)")
    p.add_argument("--speedup", default="1", help="sim time runs K times faster than wall time")
    p.add_argument(
        "--lockstep-wall-s",
        default="0",
        help="lock-step with the ground station: wait up to this long (wall s) for it before a "
        "vehicle's timeouts could fire for want of it (0: off; for tests of a ground station)",
    )
    p.add_argument("--seed", default="0", help="seed of wind, noise and link faults")
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key, 64 hex digits")
    p.add_argument(
        "--signing-state-dir",
        default=None,
        help="where signing timestamps persist (default: ~/.local/state/sitl_harness)",
    )
    p.add_argument("--gcs-loss-action", default="rtl", help="rtl, hold or none")
    p.add_argument("--gcs-loss-timeout-s", default="5", help="GCS heartbeat loss failsafe (s)")
    p.add_argument(
        "--position-rate-hz",
        default=None,
        help="GLOBAL_POSITION_INT / LOCAL_POSITION_NED rate (default: 5 Hz)",
    )
    p.add_argument("--physics-hz", default="50", help="physics steps per sim second")
    p.add_argument(
        "--mission-capacity",
        default=None,
        help="mission items the vehicle holds per type (more: MAV_MISSION_NO_SPACE; "
        "default 1000 for px4, 650 for ardupilot as ArduCopter 4.7 SITL)",
    )
    p.add_argument(
        "--mission-ready-s",
        default=None,
        help="uploads get MAV_MISSION_NO_SPACE until this long after boot (default 0 "
        "for px4, 2 for ardupilot)",
    )
    p.add_argument(
        "--ekf-settle-s",
        default=None,
        help="not armable until this long after boot (default 0 for px4, 40 for "
        "ardupilot as ArduCopter 4.7 SITL)",
    )
    p.add_argument(
        "--no-land-detect",
        action="store_true",
        help="never detect a landing (ArduCopter in ground wind): no auto-disarm, "
        "a plain disarm is refused",
    )
    p.add_argument(
        "--endurance-s", default="3600", help="armed seconds from a full battery to an empty one"
    )
    p.add_argument(
        "--battery-swap-s",
        default="0",
        help="a vehicle disarmed on the ground this long gets a full battery (0: never)",
    )
    p.add_argument(
        "--charge-s",
        default="0",
        help="a charging pad: a vehicle disarmed on the ground charges from empty to "
        "full in this many seconds, steadily (0: none)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="log to stderr")
    return p


def _int(name: str, text: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise UsageError(f"{name}={text!r} is not an integer; give e.g. {name} {lo}") from None
    if not lo <= value <= hi:
        raise UsageError(f"{name}={value} must be within {lo}..{hi}")
    return value


def parse_settings(argv: Sequence[str], prog: str = PROG) -> tuple[SimSettings, dict[str, object]]:
    """Validate argv into simulation settings plus shell options (listen, gcs, speedup)."""
    a = build_parser(prog).parse_args(list(argv))
    vehicles = _int("--vehicles", a.vehicles, 1, 250)
    sysid_base = _int("--sysid-base", a.sysid_base, 1, 255)
    if sysid_base + vehicles - 1 > 255:
        raise UsageError(
            f"--sysid-base={sysid_base} with --vehicles={vehicles} exceeds sysid "
            f"255; use --sysid-base <= {256 - vehicles}"
        )
    listen_base = _int("--listen-base", a.listen_base, 0, 65535)
    if listen_base and listen_base + vehicles - 1 > 65535:
        raise UsageError(f"--listen-base={listen_base} + {vehicles} vehicles exceeds port 65535")
    flavour = a.flavour.lower()
    if flavour not in ("px4", "ardupilot"):
        raise UsageError(f"--flavour={a.flavour!r} must be px4 or ardupilot")
    plant = None if a.plant is None else a.plant.lower()
    if plant is not None and plant not in PLANTS:
        raise UsageError(f"--plant={a.plant!r} must be kinematic, ardupilot or px4")
    action = a.gcs_loss_action.lower()
    if action not in ("rtl", "hold", "none"):
        raise UsageError(f"--gcs-loss-action={a.gcs_loss_action!r} must be rtl, hold or none")
    lat, lon, alt = _parse_home(a.home)
    wind = WindSettings(
        w0_n_m_s=_float("--wind-n-m-s", a.wind_n_m_s),
        w0_e_m_s=_float("--wind-e-m-s", a.wind_e_m_s),
        gust_sigma_m_s=_float("--gust-m-s", a.gust_m_s, lo=0.0),
        gust_tau_s=_float("--gust-tau-s", a.gust_tau_s, lo=0.0, lo_open=True),
        turbulence_m_s=_float("--turbulence-m-s", a.turbulence_m_s, lo=0.0),
    )
    limits = VehicleLimits(
        max_speed_m_s=_float("--max-speed-m-s", a.max_speed_m_s, lo=0.0, lo_open=True),
        gps_noise_m=_float("--gps-noise-m", a.gps_noise_m, lo=0.0),
    )
    faults = FaultSettings(
        loss=_float("--loss", a.loss, lo=0.0, hi=1.0),
        duplicate=_float("--duplicate", a.duplicate, lo=0.0, hi=1.0),
        reorder=_float("--reorder", a.reorder, lo=0.0, hi=1.0),
        delay_s=_float("--delay-ms", a.delay_ms, lo=0.0, hi=60_000.0) / 1000.0,
    )
    overrides: tuple[tuple[int, float | None], ...] = ()
    if a.position_rate_hz is not None:
        hz = _float("--position-rate-hz", a.position_rate_hz, lo=0.0, hi=50.0, lo_open=True)
        overrides = (
            (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0 / hz),
            (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1.0 / hz),
        )
    key = _parse_key(a.signing_key) if a.signing_key is not None else None
    state_dir = None
    if key is not None:
        state_dir = (
            Path(a.signing_state_dir)
            if a.signing_state_dir
            else Path(os.path.expanduser("~/.local/state/sitl_harness"))
        )
    try:
        seed = int(a.seed)
    except ValueError:
        raise UsageError(f"--seed={a.seed!r} is not an integer") from None
    lockstep_wall_s = _float("--lockstep-wall-s", a.lockstep_wall_s, lo=0.0, hi=60.0)
    settings = SimSettings(
        vehicles=vehicles,
        home_lat_deg=lat,
        home_lon_deg=lon,
        home_alt_m=alt,
        home_spacing_m=_float("--home-spacing-m", a.home_spacing_m, lo=0.0),
        sysid_base=sysid_base,
        flavour=flavour,
        wind=wind,
        limits=limits,
        faults_in=faults,
        faults_out=faults,
        seed=seed,
        physics_hz=_float("--physics-hz", a.physics_hz, lo=1.0, hi=1000.0),
        signing_key=key,
        signing_state_dir=state_dir,
        gcs_loss_action=action,
        gcs_loss_timeout_s=_float(
            "--gcs-loss-timeout-s", a.gcs_loss_timeout_s, lo=0.0, lo_open=True
        ),
        drift_events=tuple(_parse_drift(d) for d in a.drift),
        timesync_period_s=_LOCKSTEP_TIMESYNC_S if lockstep_wall_s > 0 else 0.0,
        stream_overrides_s=overrides,
        mission_capacity_items=(
            None
            if a.mission_capacity is None
            else _int("--mission-capacity", a.mission_capacity, 1, 65535)
        ),
        mission_ready_s=(
            None
            if a.mission_ready_s is None
            else _float("--mission-ready-s", a.mission_ready_s, lo=0.0)
        ),
        ekf_settle_s=(
            None if a.ekf_settle_s is None else _float("--ekf-settle-s", a.ekf_settle_s, lo=0.0)
        ),
        land_detect=not a.no_land_detect,
        endurance_s=_float("--endurance-s", a.endurance_s, lo=0.0, lo_open=True),
        battery_swap_s=_float("--battery-swap-s", a.battery_swap_s, lo=0.0),
        charge_s=_float("--charge-s", a.charge_s, lo=0.0),
        wind_steps=_parse_wind_steps(a.wind_step),
        failures=tuple(_parse_failure(f, vehicles) for f in a.fail),
        radio_outages=tuple(_parse_radio_outage(r, vehicles) for r in a.radio_out),
        plant=plant,
    )
    shell: dict[str, object] = {
        "listen_host": a.listen_host,
        "listen_base": listen_base,
        "gcs": _parse_address(a.gcs),
        "speedup": _float("--speedup", a.speedup, lo=0.0, lo_open=True, hi=1e6),
        "lockstep_wall_s": lockstep_wall_s,
        "verbose": int(a.verbose),
    }
    return settings, shell


def _print_ready(addresses: list[VehicleAddress], flavour: str) -> None:
    for va in addresses:
        gcs = f"udpout:{va.gcs[0]}:{va.gcs[1]}" if va.gcs else "none"
        print(
            f"vehicle {va.index} sysid={va.sysid} compid=1 flavour={flavour} "
            f"listen=udpin:{va.listen[0]}:{va.listen[1]} gcs={gcs}",
            flush=True,
        )
    print(f"{PROG}: {len(addresses)} vehicle(s) running; Ctrl-C to stop", flush=True)


async def _run(settings: SimSettings, shell: dict[str, object]) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):  # non-main thread
            loop.add_signal_handler(sig, stop.set)
    sim = Simulation(settings)
    gcs = shell["gcs"]
    await serve(
        sim,
        listen_host=str(shell["listen_host"]),
        listen_base=int(str(shell["listen_base"])),
        gcs=gcs if isinstance(gcs, tuple) else None,
        speedup=float(str(shell["speedup"])),
        stop=stop,
        lockstep_wall_s=float(str(shell["lockstep_wall_s"])),
        on_ready=lambda addrs: _print_ready(addrs, settings.flavour),
    )


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Entry point; returns the exit status. ``prog`` names the command in its usage line and
    errors (``haucs sim`` when run through ``haucs``)."""
    args = sys.argv[1:] if argv is None else argv
    try:
        settings, shell = parse_settings(args, prog)
    except SystemExit as exc:  # --help
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except ValueError as exc:  # a settings dataclass refused a value
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    verbose = int(str(shell["verbose"]))
    level = {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        asyncio.run(_run(settings, shell))
    except OSError as exc:
        print(
            f"{PROG}: error: cannot open UDP socket: {exc} (choose another --listen-base "
            "or use 0 for free ports)",
            file=sys.stderr,
            flush=True,
        )
        return 2 if exc.errno in (98, 99, 13) else 1
    except KeyboardInterrupt:
        pass
    print(f"{PROG}: stopped", flush=True)
    return 0
