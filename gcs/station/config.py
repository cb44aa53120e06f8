"""``haucs station CONFIG``: the TOML configuration, validated into a frozen `StationConfig`.

Paths are relative to the configuration file. Every defect is one `InputError` line naming the
file, the key, the value and the fix. Example (all keys but ``farm``, ``connect`` and the AUPs
have defaults)::

    farm = "farm.geojson"
    connect = "udpin:0.0.0.0:14550"
    state_dir = "station"          # plan files, journal.jsonl, status.json
    controller = "smc"             # smc | smc-fixed | p
    time_scale = 1.0               # > 1 only against a simulator run with --speedup
    signing_key_file = "key.hex"   # optional: MAVLink 2 signing, 64 hex digits in the file
    tlog = true                    # every MAVLink frame: state_dir/session-<UTC time>.tlog;
                                   # a path: that file, appended to; false: none
    http_token_file = "token.txt"  # optional: the live map's commands need this token
                                   # (haucs station --http); without it the map is read-only
    http_tiles_url = "https://tile.openstreetmap.org/{z}/{x}/{y}.png"  # optional basemap;
                                   # without it the ponds are drawn on a plain background
    http_tiles_attribution = "© OpenStreetMap contributors"

    [mqtt]                         # optional: the farm bus (docs/farmbus.md)
    url = "mqtt://127.0.0.1:1883"  # mqtts:// for TLS
    farm_id = "farm-1"             # in every topic: haucs/<farm_id>/...
    username = "station-1"
    password_file = "mqtt.pw"      # the password, one line
    do_threshold_mg_l = 3.0        # a pond reading below this is a distress call
    [mqtt.pond_threshold_mg_l]     # per pond, by the pond's name in the farm file
    "North 7" = 4.0

    [plan]                         # as haucs plan: swath_m, margin_m, alt_m, speed_m_s, ...
    swath_m = 20.0                 # mode = "sampling" with dwell_s, revisit_s, sample, ...

    [wind]
    limit_m_s = 10.0               # farm wind above this: every AUP lands on the water
    resume_m_s = 7.0               # ... and goes on once it is below this again
    hold_s = 5.0                   # the farm wind must stay above the limit this long
    wait_s = 300.0                 # on the water this long before one AUP probes the wind
    converge_s = 20.0              # an AUP's estimate counts once it tracked this long
    gust_limit_m_s = 15.0          # a weather station's gust above this protects as well
    weather_max_age_s = 120.0      # a weather reading (farm bus) older than this is ignored

    [fleet]
    rounds = 1                     # the farm this often, one round every plan.revisit_s (0: on)
    lost_after_s = 30.0            # no heartbeat this long: lost, its lines go to the others
    rejoin_wait_s = 300.0          # every AUP lost with its link: wait this long for one back
    position_rate_hz = 20.0
    status_interval_s = 5.0
    discovery_timeout_s = 30.0
    battery_reserve_pct = 25.0     # below this in flight: home to charge; its work to the others
    battery_ready_pct = 90.0       # ... and flies again from this charge on (or sooner
                                   # when its charge lasts for its next sortie)
    charge_wait_s = 120.0          # no rise in charge this long after plan.swap_s: nothing
                                   # charges it; its work goes to the others

    [[aup]]
    sysid = 1
    home = [27.5350, -80.3520]     # lat, lon of its take-off and landing pad
    name = "aup-1"                 # optional
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from gcs.core.errors import InputError, PlanError
from gcs.core.frames import LatLon
from gcs.core.tomlconf import Reader, load_toml
from gcs.link.endpoint import parse_signing_key
from gcs.planning.plan import PlanParams
from gcs.planning.sorties import DEFAULT_RESERVE_PCT

__all__ = [
    "AupConfig",
    "BrokerConfig",
    "FleetLimits",
    "MqttConfig",
    "StationConfig",
    "WindLimits",
    "load_config",
    "read_broker",
    "read_tiles",
    "read_token",
]

_CONTROLLERS = ("smc", "smc-fixed", "p")
_PLAN_KEYS = (
    "swath_m",
    "margin_m",
    "alt_m",
    "speed_m_s",
    "observation_points",
    "flavour",
    "acceptance_radius_m",
    "turn_s",
    "layer_m",
    "mode",
    "dwell_s",
    "revisit_s",
    "sample",
    "sample_alt_m",
    "endurance_s",
    "swap_s",
)


@dataclass(frozen=True, slots=True)
class AupConfig:
    """One AUP the station flies."""

    sysid: int
    name: str
    home_lat_lon_deg: LatLon


@dataclass(frozen=True, slots=True)
class WindLimits:
    """When the fleet goes down onto the water, and when it goes on (m/s and s)."""

    limit_m_s: float = 10.0
    resume_m_s: float = 7.0
    hold_s: float = 5.0
    wait_s: float = 300.0
    converge_s: float = 20.0
    gust_limit_m_s: float = 15.0  # a weather station's gust above this protects as well
    weather_max_age_s: float = 120.0  # a weather reading older than this is ignored


@dataclass(frozen=True, slots=True)
class FleetLimits:
    """Timing of the fleet (s, Hz)."""

    lost_after_s: float = 30.0
    rejoin_wait_s: float = 300.0  # every AUP lost with its link, work left: wait for one back
    position_rate_hz: float = 20.0
    status_interval_s: float = 5.0
    discovery_timeout_s: float = 30.0
    battery_reserve_pct: float = DEFAULT_RESERVE_PCT  # below this in flight: home to charge
    battery_ready_pct: float = 90.0  # a charging AUP flies again from this charge on
    # no rise in a charging AUP's charge this long after the plan's swap_s: nothing charges it
    charge_wait_s: float = 120.0
    rounds: int = 1  # rounds of the farm, one every plan.revisit_s; 0: until stopped


@dataclass(frozen=True, slots=True)
class BrokerConfig:
    """An MQTT broker and the credentials to log in with (the farm bus, docs/farmbus.md)."""

    host: str
    port: int
    tls: bool
    username: str | None = None
    password: str | None = None  # from password_file


@dataclass(frozen=True, slots=True)
class MqttConfig:
    """The farm bus (docs/farmbus.md): the broker, the farm's id, the station's credentials,
    and the dissolved-oxygen thresholds of distress calls (mg/L)."""

    broker: BrokerConfig
    farm_id: str
    do_threshold_mg_l: float = 3.0
    pond_threshold_mg_l: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True, slots=True)
class StationConfig:
    """A validated station configuration."""

    source: Path
    farm: Path
    connect: str
    state_dir: Path
    controller: str
    time_scale: float
    plan: PlanParams
    wind: WindLimits
    fleet: FleetLimits
    aups: tuple[AupConfig, ...]
    signing_key: bytes | None = None  # from signing_key_file; the timestamp persists in state_dir
    tlog: Path | bool = True  # True: state_dir/session-<UTC time>.tlog; a file; False: none
    http_token: str | None = None  # from http_token_file: the live map's commands need it
    http_tiles_url: str | None = None  # the live map's basemap ({z}/{x}/{y}); None: plain
    http_tiles_attribution: str = ""
    mqtt: MqttConfig | None = None  # [mqtt]: the farm bus; None: none


def _aup(r: Reader, index: int, raw: Any) -> AupConfig:
    where = f"aup[{index}]."
    if not isinstance(raw, dict):
        raise r.fail(f"aup[{index}]", raw, "must be a table ([[aup]] with sysid and home)")
    r.known(raw, ("sysid", "home", "name"), where)
    sysid = raw.get("sysid")
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
        raise r.fail(where + "sysid", sysid, "must be an integer in 1..255")
    home = raw.get("home")
    if (
        not isinstance(home, list)
        or len(home) != 2
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in home)
        or not (abs(home[0]) <= 90 and abs(home[1]) <= 180)
    ):
        raise r.fail(where + "home", home, "must be [LAT, LON] in degrees, latitude first")
    name = raw.get("name", f"aup-{index + 1}")
    if not isinstance(name, str) or not name:
        raise r.fail(where + "name", name, "must be a non-empty string")
    return AupConfig(sysid, name, LatLon(float(home[0]), float(home[1])))


def load_config(path: Path) -> StationConfig:
    """Read and validate a station configuration file."""
    r = Reader(path)
    doc = load_toml(path)
    r.known(
        doc,
        (
            "farm",
            "connect",
            "state_dir",
            "controller",
            "time_scale",
            "signing_key_file",
            "tlog",
            "http_token_file",
            "http_tiles_url",
            "http_tiles_attribution",
            "plan",
            "wind",
            "fleet",
            "aup",
            "mqtt",
        ),
        "",
    )
    farm = r.path(doc, "farm", None)
    connect = doc.get("connect")
    if not isinstance(connect, str) or not connect:
        raise r.fail("connect", connect, "must be a connection URL, e.g. udpin:0.0.0.0:14550")
    controller = doc.get("controller", "smc")
    if controller not in _CONTROLLERS:
        raise r.fail("controller", controller, f"must be one of {', '.join(_CONTROLLERS)}")
    time_scale = r.number(doc, "time_scale", "", 1.0)

    raw_aups = doc.get("aup")
    if not isinstance(raw_aups, list) or not raw_aups:
        raise r.fail("aup", raw_aups, "must list the AUPs: one [[aup]] table each (sysid, home)")
    aups = tuple(_aup(r, i, a) for i, a in enumerate(raw_aups))
    seen: set[int] = set()
    for a in aups:
        if a.sysid in seen:
            raise r.fail("aup.sysid", a.sysid, "is given twice; every AUP needs its own sysid")
        seen.add(a.sysid)

    plan_t = r.table(doc, "plan")
    r.known(plan_t, _PLAN_KEYS, "plan.")

    wind_t = r.table(doc, "wind")
    r.known(wind_t, tuple(f.name for f in fields(WindLimits)), "wind.")
    wind = WindLimits(
        **{
            f.name: r.number(wind_t, f.name, "wind.", getattr(WindLimits(), f.name))
            for f in fields(WindLimits)
        }
    )
    if wind.resume_m_s > wind.limit_m_s:
        raise r.fail(
            "wind.resume_m_s", wind.resume_m_s, f"must not exceed wind.limit_m_s={wind.limit_m_s:g}"
        )
    if wind.gust_limit_m_s < wind.limit_m_s:
        raise r.fail(
            "wind.gust_limit_m_s",
            wind.gust_limit_m_s,
            f"must not be below wind.limit_m_s={wind.limit_m_s:g}",
        )
    fleet_t = r.table(doc, "fleet")
    r.known(fleet_t, tuple(f.name for f in fields(FleetLimits)), "fleet.")
    rounds = fleet_t.get("rounds", 1)
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 0:
        raise r.fail("fleet.rounds", rounds, "must be an integer >= 0 (0: until stopped)")
    fleet = FleetLimits(
        **{
            f.name: r.number(fleet_t, f.name, "fleet.", getattr(FleetLimits(), f.name))
            for f in fields(FleetLimits)
            if f.name != "rounds"
        },
        rounds=rounds,
    )
    if not fleet.battery_reserve_pct < fleet.battery_ready_pct <= 100.0:
        raise r.fail(
            "fleet.battery_ready_pct",
            fleet.battery_ready_pct,
            f"must be above fleet.battery_reserve_pct={fleet.battery_reserve_pct:g} and <= 100",
        )
    if not 2.0 <= fleet.position_rate_hz <= 50.0:
        raise r.fail("fleet.position_rate_hz", fleet.position_rate_hz, "must be within 2..50 Hz")
    try:  # every sortie of the plan lands with the station's reserve left
        plan = PlanParams(
            **plan_t,
            aups=len(aups),
            homes_lat_lon_deg=tuple(a.home_lat_lon_deg for a in aups),
            reserve_pct=fleet.battery_reserve_pct,
        )
    except (PlanError, TypeError) as exc:
        raise InputError(f"{path}: [plan]: {exc}") from None
    key = None
    if "signing_key_file" in doc:
        key_path = r.path(doc, "signing_key_file", None)
        try:
            text = key_path.read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as exc:
            raise r.fail("signing_key_file", str(key_path), f"cannot be read ({exc})") from None
        try:
            key = parse_signing_key(text)
        except InputError:
            raise r.fail(
                "signing_key_file", str(key_path), "must hold 64 hex digits (a 32-byte key)"
            ) from None
    tlog = doc.get("tlog", True)
    if not isinstance(tlog, bool):
        if not isinstance(tlog, str) or not tlog:
            raise r.fail(
                "tlog",
                tlog,
                "must be true (state_dir/session-<UTC time>.tlog), a "
                "path (a string, relative to this file) or false (no log)",
            )
        tlog = r.path(doc, "tlog", None)
    token = read_token(r, doc, "http_token_file")
    tiles, attribution = read_tiles(r, doc, "http_")
    mqtt = _mqtt(r, doc["mqtt"]) if "mqtt" in doc else None
    return StationConfig(
        path,
        farm,
        connect,
        r.path(doc, "state_dir", "station"),
        controller,
        time_scale,
        plan,
        wind,
        fleet,
        aups,
        key,
        tlog,
        token,
        tiles,
        attribution,
        mqtt,
    )


def read_broker(r: Reader, raw: dict[str, Any], where: str) -> BrokerConfig:
    """`url` (``mqtt://HOST:PORT``, ``mqtts://`` for TLS), `username` and `password_file` of
    table `raw` (`where`: its name in errors, e.g. ``mqtt.``)."""
    url = raw.get("url")
    parts = urlsplit(url) if isinstance(url, str) else None
    try:
        port = parts.port if parts is not None else None
    except ValueError:
        port = -1
    if (
        parts is None
        or parts.scheme not in ("mqtt", "mqtts")
        or not parts.hostname
        or port == -1
        or parts.path not in ("", "/")
    ):
        raise r.fail(where + "url", url, "must be mqtt://HOST:PORT (or mqtts:// for TLS)")
    tls = parts.scheme == "mqtts"
    user = raw.get("username")
    if user is not None and (not isinstance(user, str) or not user):
        raise r.fail(where + "username", user, "must be a non-empty string")
    password = None
    if "password_file" in raw:
        password, pw_path = r.secret(raw, "password_file", where)
        if user is None:
            raise r.fail(where + "password_file", str(pw_path), f"needs {where}username beside it")
    return BrokerConfig(
        parts.hostname, port if port is not None else (8883 if tls else 1883), tls, user, password
    )


def read_token(r: Reader, doc: dict[str, Any], key: str) -> str | None:
    """The bearer token in the file `key` names (None without the key): one token of 16 or
    more characters without spaces."""
    if key not in doc:
        return None
    token, token_path = r.secret(doc, key)
    if len(token) < 16 or any(c.isspace() for c in token):
        raise r.fail(
            key,
            str(token_path),
            "must hold one token of 16 or more characters without spaces (e.g. the output "
            "of: python3 -c 'import secrets; print(secrets.token_urlsafe(24))')",
        )
    return token


def read_tiles(r: Reader, doc: dict[str, Any], prefix: str) -> tuple[str | None, str]:
    """The live map's basemap: `prefix` + ``tiles_url`` (a template with {z}, {x}, {y}; None:
    no basemap) and `prefix` + ``tiles_attribution``."""
    tiles = doc.get(prefix + "tiles_url")
    if tiles is not None and (
        not isinstance(tiles, str)
        or not tiles.startswith(("https://", "http://"))
        or not all(k in tiles for k in ("{z}", "{x}", "{y}"))
    ):
        raise r.fail(
            prefix + "tiles_url",
            tiles,
            "must be a tile URL template with {z}, {x} and {y}, e.g. "
            "https://tile.openstreetmap.org/{z}/{x}/{y}.png",
        )
    attribution = doc.get(prefix + "tiles_attribution", "")
    if not isinstance(attribution, str):
        raise r.fail(prefix + "tiles_attribution", attribution, "must be a string")
    return tiles, attribution


def _mqtt(r: Reader, raw: Any) -> MqttConfig:
    """The [mqtt] table."""
    if not isinstance(raw, dict):
        raise r.fail("mqtt", raw, "must be a table ([mqtt] with url and farm_id)")
    keys = ("url", "farm_id", "username", "password_file", "do_threshold_mg_l")
    r.known(raw, (*keys, "pond_threshold_mg_l"), "mqtt.")
    broker = read_broker(r, raw, "mqtt.")
    farm_id = raw.get("farm_id")
    if not isinstance(farm_id, str) or not farm_id or any(c in farm_id for c in "/+# \0"):
        raise r.fail("mqtt.farm_id", farm_id, "must be a name without spaces, '/', '+' or '#'")
    default = r.number(raw, "do_threshold_mg_l", "mqtt.", 3.0)
    per = raw.get("pond_threshold_mg_l", {})
    if not isinstance(per, dict):
        raise r.fail("mqtt.pond_threshold_mg_l", per, 'must be a table: "pond name" = mg/L')
    ponds = tuple(
        (str(name), r.number(per, name, "mqtt.pond_threshold_mg_l.", default)) for name in per
    )
    return MqttConfig(broker, farm_id, default, ponds)
