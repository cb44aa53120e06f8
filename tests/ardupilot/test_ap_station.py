"""`haucs station` with three ArduCopter SITL instances on one UDP endpoint (sysids 1-3, each
streaming to it as AUPs on one radio would): a small farm is finished although one instance
is killed mid-round, its work flown by the others."""

from __future__ import annotations

import asyncio
import json
import math
import socket
from pathlib import Path
from typing import Any

import pytest

from gcs.planfile.read import load_fly_plans
from gcs.station.config import load_config
from gcs.station.journal import replay
from gcs.station.station import Station
from tests.ardupilot.conftest import SPEEDUP, StartSitl
from tests.support.ponds import ring

HOME = (27.535, -80.352)
WALL_LIMIT_S = 300.0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _farm(tmp_path: Path) -> Path:
    m_lon = 1 / (111_000 * math.cos(math.radians(HOME[0])))
    rings = [ring(HOME[0] + 0.0003, HOME[1] + (10 + 50 * i) * m_lon, 40, 30) for i in range(3)]
    path = tmp_path / "farm.geojson"
    path.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"name": f"P{i + 1}"},
                        "geometry": {"type": "Polygon", "coordinates": [r]},
                    }
                    for i, r in enumerate(rings)
                ],
            }
        )
    )
    return path


def _homes() -> list[tuple[float, float]]:
    step = 10.0 / (111_320.0 * math.cos(math.radians(HOME[0])))
    return [(HOME[0], HOME[1] + i * step) for i in range(3)]


def _config(tmp_path: Path, port: int) -> Path:
    aups = "".join(
        f"[[aup]]\nsysid = {i + 1}\nhome = [{h[0]!r}, {h[1]!r}]\n" for i, h in enumerate(_homes())
    )
    cfg = tmp_path / "station.toml"
    cfg.write_text(
        f'farm = "{_farm(tmp_path)}"\nconnect = "udpin:127.0.0.1:{port}"\nstate_dir = "state"\n'
        f'time_scale = {SPEEDUP}\n[plan]\nflavour = "ardupilot"\nswath_m = 10.0\n'
        "speed_m_s = 5.0\nalt_m = 7.0\n[wind]\nlimit_m_s = 12.0\nresume_m_s = 8.0\n"
        "[fleet]\nlost_after_s = 10.0\nposition_rate_hz = 10.0\nstatus_interval_s = 10.0\n"
        f"discovery_timeout_s = 30.0\n{aups}"
    )
    return cfg


def _events(cfg: Path) -> list[dict[str, Any]]:
    path = cfg.parent / "state" / "journal.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.mark.slow
def test_three_arducopters_finish_the_farm_with_one_killed_mid_round(
    start_sitl: StartSitl, tmp_path: Path
) -> None:
    port = _free_udp_port()
    sitls = [start_sitl(*h, sysid=i + 1, udp_port=port) for i, h in enumerate(_homes())]
    cfg = _config(tmp_path, port)

    async def run() -> Any:
        station = asyncio.create_task(Station(load_config(cfg)).run())
        # Kill sysid 3 once it has flown part of its own plan (the journal says so).
        while not station.done():
            if any(e["event"] == "progress" and e["plan"] == "aup-3" for e in _events(cfg)):
                sitls[2].kill()
                break
            await asyncio.wait((station,), timeout=0.2)
        return await station

    summary = asyncio.run(asyncio.wait_for(run(), WALL_LIMIT_S))
    ev = _events(cfg)
    print("summary:", summary.message, summary.aups)
    assert not sitls[2].alive()
    assert summary.finished, summary.message
    assert {a["sysid"]: a["state"] for a in summary.aups} == {1: "done", 2: "done", 3: "lost"}
    given = [e for e in ev if e["event"] == "reassign" and e["from_sysid"] == 3]
    assert given and {e["to_sysid"] for e in given} <= {1, 2}
    r = replay(cfg.parent / "state" / "journal.jsonl")
    for plan in load_fly_plans(cfg.parent / "state" / "plan" / "plan.json"):
        missing = set(range(len(plan.waypoints_n_e_m))) - r.resolved.get(plan.name, set())
        assert not missing, (plan.name, sorted(missing))
    assert all(s.alive() for s in sitls[:2])
