"""Farm-bus scale benchmark: 3 stations x 20 AUPs x 60 ponds reporting at 1 Hz through one
broker on this machine, then the same with the broker restarted once mid-run.

Everything is real and on 127.0.0.1: one Mosquitto (password file, ACL, persistence), and per
farm a simulator process with 20 PX4 AUPs at real time (speed-up 1, 10 Hz positions), a
`haucs station` process flying them on a sampling round of the 60-pond farm (a copy shifted
5 km east per farm, `missions/lh_farm_60_ponds.geojson`) and publishing its status and the
20 AUP states every second, and a pond-sensor gateway (a `gcs.bus.client.BusClient` in this
process, with its outbox and reconnection) publishing each of the 60 ponds' readings at 1 Hz
(QoS 1, each stamped with the time it is sent). The central server's bus client
(`gcs.server.relay.ServerBus`) runs here too and takes every station's status and events.
`--calls` readings per farm are below the DO threshold: distress calls, timed from the sensor's
publish to the station's reaction (its journal's ``distress`` record, by the record's own wall
time, as the server received it).

Printed, one JSON object: for each run (``steady``, ``broker_restart``) and each farm, the
readings sent and those the station took once (``readings``; ``lost`` = sent - taken,
``repeats``: sent again by QoS 1 after a reconnection and judged once), the readings' age on
arrival at the station (from the time they carry to the station's handling: p50, p99, ms; the
station's own figure, `StationBus.stats`), the distress calls' reaction times, the events the server
missed (gaps in the station's numbering), and the CPU seconds per wall second of each station,
each simulator and this process over the measured window (not the broker's: it is restarted in
one run).

Run: ``python tests/bench/bus_bench.py [--stations 3] [--aups 20] [--seconds 60] [--calls 3]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import itertools
import json
import math
import os
import platform
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from gcs.bus.client import BusClient  # noqa: E402
from gcs.server.config import ServerConfig  # noqa: E402
from gcs.server.farms import FarmBook  # noqa: E402
from gcs.server.relay import ServerBus  # noqa: E402
from gcs.station.config import BrokerConfig  # noqa: E402
from sitl_harness.process import SimulatorProcess, cpu_s_of, vehicle_args  # noqa: E402
from tests.support.broker import Broker, farm_acl, until  # noqa: E402
from tests.support.sim_process import free_udp_port  # noqa: E402

FARM = ROOT / "missions" / "lh_farm_60_ponds.geojson"
SHIFT_DEG = 5_000 / (111_320.0 * math.cos(math.radians(37.7)))  # 5 km east per farm
OUTAGE_S = 3.0


def _farm(folder: Path, i: int) -> tuple[Path, list[str], tuple[float, float]]:
    """Farm `i`: the 60-pond farm shifted 5 km east per i; its file, pond names, first corner."""
    doc = json.loads(FARM.read_text())
    for f in doc["features"]:
        for ring in f["geometry"]["coordinates"]:
            for pt in ring:
                pt[0] += i * SHIFT_DEG
    path = folder / f"farm-{i}.geojson"
    path.write_text(json.dumps(doc))
    lon, lat = doc["features"][0]["geometry"]["coordinates"][0][0]
    return path, [f["properties"]["name"] for f in doc["features"]], (lat, lon)


def _station_config(folder: Path, farm: Path, farm_id: str, home: tuple[float, float],
                    aups: int, port: int, broker: Broker) -> Path:  # fmt: skip
    step = 20.0 / (111_320.0 * math.cos(math.radians(home[0])))
    pads = "".join(
        f"[[aup]]\nsysid = {k + 1}\nhome = [{home[0]!r}, {home[1] + k * step!r}]\n"
        for k in range(aups)
    )
    (folder / f"{farm_id}.pw").write_text(f"pw-{farm_id}")
    text = (
        f'farm = "{farm}"\nconnect = "udpin:127.0.0.1:{port}"\nstate_dir = "state-{farm_id}"\n'
        '[plan]\nmode = "sampling"\ndwell_s = 60.0\nspeed_m_s = 8.0\nendurance_s = 7200.0\n'
        "[fleet]\nposition_rate_hz = 10.0\nstatus_interval_s = 1.0\ndiscovery_timeout_s = 30.0\n"
        f'{pads}[mqtt]\nurl = "mqtt://127.0.0.1:{broker.port}"\nfarm_id = "{farm_id}"\n'
        f'username = "st-{farm_id}"\npassword_file = "{farm_id}.pw"\n'
    )
    cfg = folder / f"station-{farm_id}.toml"
    cfg.write_text(text)
    return cfg


def _pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def _ms(x: float | None) -> float | None:
    return None if x is None else round(1000.0 * x, 2)


async def _run(args: argparse.Namespace, restart: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="haucs-bus-bench-") as tmp:
        folder = Path(tmp)
        farm_ids = [f"f{i + 1}" for i in range(args.stations)]
        users = {"server": "pw-server"} | {f"st-{f}": f"pw-{f}" for f in farm_ids}
        users |= {f"sensor-{f}": f"pw-sensor-{f}" for f in farm_ids}
        acl = farm_acl({f"st-{f}": f for f in farm_ids}, {f"sensor-{f}": f for f in farm_ids})
        broker = Broker(folder / "broker", users, acl)
        broker.start()
        sims: list[SimulatorProcess] = []
        stations: list[subprocess.Popen[bytes]] = []
        tasks: list[asyncio.Task[None]] = []
        try:
            ponds: dict[str, list[str]] = {}
            for i, fid in enumerate(farm_ids):
                path, ponds[fid], corner = _farm(folder, i)
                port = free_udp_port()
                sims.append(
                    SimulatorProcess(
                        ["--vehicles", str(args.aups), *vehicle_args(corner, port, 1.0),
                         "--home-spacing-m", "20", "--position-rate-hz", "10",
                         "--endurance-s", "7200", "--seed", str(i + 1)],
                        stderr_path=folder / f"sim-{fid}.log",
                    )
                )  # fmt: skip
                cfg = _station_config(folder, path, fid, corner, args.aups, port, broker)
                with (folder / f"station-{fid}.log").open("w") as err:
                    stations.append(
                        subprocess.Popen(
                            [sys.executable, "-m", "gcs.cli", "station", str(cfg), "-v"],
                            stdout=subprocess.DEVNULL,
                            stderr=err,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"),
                        )
                    )
            server_cfg = ServerConfig(
                folder / "server.toml",
                ("127.0.0.1", 0),
                BrokerConfig("127.0.0.1", broker.port, False, "server", users["server"]),
                tuple(farm_ids),
            )
            book = FarmBook(server_cfg.farms)
            server = ServerBus(server_cfg, book)
            tasks.append(asyncio.create_task(server.run()))
            sensors = {
                fid: BusClient(
                    BrokerConfig(
                        "127.0.0.1", broker.port, False, f"sensor-{fid}", users[f"sensor-{fid}"]
                    ),
                    f"sensor-{fid}",
                    (),
                    lambda _t, _p: None,
                    f"sensors {fid}",
                )
                for fid in farm_ids
            }
            tasks += [asyncio.create_task(s.run()) for s in sensors.values()]

            def flying(fid: str) -> int:
                st = book.farms[fid].status or {}
                return sum(1 for a in st.get("aups", []) if a.get("state") == "flying")

            await until(
                lambda: all(flying(f) >= args.aups // 2 for f in farm_ids),
                "half of every station's AUPs flying",
                180.0,
            )
            # The window: every pond of every farm at 1 Hz, each with its own phase.
            rng = random.Random(7)
            sent = dict.fromkeys(farm_ids, 0)
            calls: dict[tuple[str, str], float] = {}  # (farm, pond) -> the call's publish time
            call_ponds = {f: rng.sample(ponds[f], args.calls) for f in farm_ids}  # low DO
            call_at = {f: [args.seconds * (k + 1) / (args.calls + 1) for k in range(args.calls)]
                       for f in farm_ids}  # fmt: skip
            cpu0 = {p.pid: cpu_s_of(p.pid) for p in [*stations, *(s.proc for s in sims)]}
            own0, t0 = time.process_time(), time.monotonic()
            period_s = 1.0 / args.rate_hz
            due = {(f, p): t0 + rng.random() * period_s for f in farm_ids for p in ponds[f]}
            restarted = False
            while (elapsed := time.monotonic() - t0) < args.seconds:
                if restart and not restarted and elapsed >= args.seconds / 2:
                    broker.stop()
                    await asyncio.sleep(OUTAGE_S)  # the sensors buffer, the stations fly on
                    broker.start()
                    restarted = True
                    continue
                mono = time.monotonic()
                for (f, p), at in due.items():
                    if at > mono:
                        continue
                    due[(f, p)] = at + period_s
                    low = call_at[f] and p == call_ponds[f][0] and elapsed >= call_at[f][0]
                    now = time.time()
                    stamp = dt.datetime.fromtimestamp(now, dt.UTC).isoformat()
                    do = 2.0 if low else round(6.5 + rng.uniform(-0.5, 0.5), 2)
                    sensors[f].publish(
                        f"haucs/{f}/pond/{p}/reading",
                        {"do_mg_l": do, "temp_c": 29.0, "time": stamp},
                    )
                    sent[f] += 1
                    if low:
                        calls[(f, p)] = now
                        call_at[f].pop(0)
                        call_ponds[f].pop(0)
                await asyncio.sleep(0.01)
            window_s = time.monotonic() - t0
            cpu1 = {pid: cpu_s_of(pid) for pid in cpu0}
            own_cpu = time.process_time() - own0
            await until(lambda: all(s.queued == 0 for s in sensors.values()), "sensors drained")

            def taken(fid: str) -> int:
                return int(((book.farms[fid].status or {}).get("bus") or {}).get("readings", 0))

            # The stations' counts as their next statuses say (1 s apart); a shortfall after
            # 20 s is reported as lost readings.
            with contextlib.suppress(AssertionError):
                await until(lambda: all(taken(f) >= sent[f] for f in farm_ids), "all taken", 20.0)
        finally:
            for t in tasks:
                t.cancel()
            for p in stations:
                p.terminate()
            for p in stations:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(20)
            for s in sims:
                s.stop()
            broker.stop()
        out: dict[str, Any] = {"window_s": round(window_s, 1), "farms": {}}
        for k, fid in enumerate(farm_ids):
            bus = (book.farms[fid].status or {}).get("bus") or {}
            ids = [e["id"] for e in book.farms[fid].events]
            gaps = sum(b - a - 1 for a, b in itertools.pairwise(ids) if b > a + 1)
            # The station's reaction: its journal's record of the call (its wall time, ms).
            accepted = {
                e["pond"]: dt.datetime.fromisoformat(e["wall"]).timestamp()
                for e in book.farms[fid].events
                if e.get("event") == "distress"
            }
            lat = [accepted[c[1]] - t for c, t in calls.items() if c[0] == fid and c[1] in accepted]
            pid = stations[k].pid
            c0, c1 = cpu0.get(pid), cpu1.get(pid)
            out["farms"][fid] = {
                "readings_sent": sent[fid],
                "readings_taken": bus.get("readings"),
                "lost": None if bus.get("readings") is None else sent[fid] - bus["readings"],
                "repeats": bus.get("repeats"),
                "bad": bus.get("bad"),
                "reading_age_p50_ms": _ms(bus.get("reading_age_p50_s")),
                "reading_age_p99_ms": _ms(bus.get("reading_age_p99_s")),
                "distress_calls": len([c for c in calls if c[0] == fid]),
                "distress_reaction_ms": [round(1000 * x, 1) for x in sorted(lat)],
                "events_heard": len(ids),
                "events_missed": gaps,
                "station_cpu_s_per_wall_s": None if c0 is None or c1 is None
                else round((c1 - c0) / window_s, 3),
            }  # fmt: skip
        sim_cpu = [
            (cpu1[s.proc.pid] - cpu0[s.proc.pid]) / window_s  # type: ignore[operator]
            for s in sims
            if cpu0.get(s.proc.pid) is not None and cpu1.get(s.proc.pid) is not None
        ]
        out["simulators_cpu_s_per_wall_s"] = [round(x, 3) for x in sim_cpu]
        out["bench_process_cpu_s_per_wall_s"] = round(own_cpu / window_s, 3)
        all_lat = [x for f in out["farms"].values() for x in f["distress_reaction_ms"]]
        out["distress_reaction_ms_p50"] = _pct(all_lat, 0.5)
        out["distress_reaction_ms_max"] = max(all_lat) if all_lat else None
        out["broker_restarted"] = restart
        return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stations", type=int, default=3)
    p.add_argument("--aups", type=int, default=20)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rate-hz", type=float, default=1.0)
    p.add_argument("--calls", type=int, default=3)
    args = p.parse_args()
    result = {
        "steady": asyncio.run(_run(args, restart=False)),
        "broker_restart": asyncio.run(_run(args, restart=True)),
        "stations": args.stations,
        "aups_per_station": args.aups,
        "ponds_per_station": 60,
        "rate_hz": args.rate_hz,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
