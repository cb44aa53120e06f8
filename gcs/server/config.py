"""The central server's configuration file (TOML; docs/farmbus.md, "The central server").

::

    listen = "127.0.0.1:8090"      # the page and API (HOST:PORT; 127.0.0.1 unless you name another)
    token_file = "server-token.txt"  # optional: operators' commands need this token
    separation_m = 30.0            # AUPs of different farms closer than this: a warning
    silent_after_s = 30.0          # a station not heard this long is shown silent
    command_timeout_s = 10.0       # a relayed command the station has not answered: an error
    tiles_url = "https://tile.openstreetmap.org/{z}/{x}/{y}.png"  # optional basemap
    tiles_attribution = "© OpenStreetMap contributors"

    [mqtt]
    url = "mqtt://127.0.0.1:1883"  # mqtts:// for TLS
    username = "server"
    password_file = "server.pw"
    farms = ["lh", "fp"]           # optional: only these farms (default: every farm)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gcs.core.tomlconf import Reader, load_toml
from gcs.station.config import BrokerConfig, read_broker, read_tiles, read_token
from gcs.web.server import parse_address

__all__ = ["ServerConfig", "load_server_config"]

_KEYS = (
    "listen",
    "token_file",
    "separation_m",
    "silent_after_s",
    "command_timeout_s",
    "tiles_url",
    "tiles_attribution",
    "mqtt",
)


@dataclass(frozen=True, slots=True)
class ServerConfig:
    """A validated central-server configuration (the module doc)."""

    source: Path
    listen: tuple[str, int]  # host, port
    broker: BrokerConfig
    farms: tuple[str, ...] = ()  # empty: every farm
    token: str | None = None
    separation_m: float = 30.0
    silent_after_s: float = 30.0
    command_timeout_s: float = 10.0
    tiles_url: str | None = None
    tiles_attribution: str = ""


def load_server_config(path: Path) -> ServerConfig:
    """Read and validate a central-server configuration file; `InputError` (one line)."""
    r = Reader(path)
    doc = load_toml(path)
    r.known(doc, _KEYS, "")
    listen = doc.get("listen", "127.0.0.1:8090")
    if not isinstance(listen, str) or not listen:
        raise r.fail("listen", listen, "must be HOST:PORT, e.g. 127.0.0.1:8090")
    address = parse_address(listen, f"{path}: listen=")
    mqtt = doc.get("mqtt")
    if not isinstance(mqtt, dict):
        raise r.fail("mqtt", mqtt, "must be a table ([mqtt] with url, username, password_file)")
    r.known(mqtt, ("url", "username", "password_file", "farms"), "mqtt.")
    broker = read_broker(r, mqtt, "mqtt.")
    farms = mqtt.get("farms", [])
    if not isinstance(farms, list) or not all(
        isinstance(f, str) and f and not any(c in f for c in "/+# \0") for f in farms
    ):
        raise r.fail("mqtt.farms", farms, "must be a list of farm ids (no spaces, '/', '+', '#')")
    tiles, attribution = read_tiles(r, doc, "")
    return ServerConfig(
        path,
        address,
        broker,
        tuple(farms),
        read_token(r, doc, "token_file"),
        r.number(doc, "separation_m", "", 30.0),
        r.number(doc, "silent_after_s", "", 30.0),
        r.number(doc, "command_timeout_s", "", 10.0),
        tiles,
        attribution,
    )
