"""ArduCopter's mission storage, against what a real ArduCopter read back.

`tests/data/ardupilot/readback.json` was recorded on ArduCopter 4.7 SITL with an independent
client (`tests/ardupilot/record_readback.py`). Two models must reproduce it exactly: the
read-back check's (`gcs.mavlink.ardupilot`) and the simulator's (`sitl_harness.ap_storage`); and the
check must still catch every real difference.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from typing import Any

import pytest

from gcs.mavlink.ardupilot import stored_item
from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import compare_items
from sitl_harness import ap_storage
from sitl_harness.mission_store import StoredItem
from tests.conftest import DATA

RECORD = json.loads((DATA / "ardupilot" / "readback.json").read_text())
ROWS = RECORD["items"]


def _f(v: float | None) -> float:
    return math.nan if v is None else float(v)


def _item(seq: int, row: list[Any]) -> MissionItem:
    frame, command, p1, p2, p3, p4, x, y, z = row[:9]
    autocontinue = row[9] if len(row) > 9 else 1
    return MissionItem(
        seq, frame, command, 0, autocontinue, _f(p1), _f(p2), _f(p3), _f(p4), x, y, float(z)
    )


UPLOADED = [_item(i, r["uploaded"]) for i, r in enumerate(ROWS)]
READ_BACK = [_item(i, r["read_back"]) for i, r in enumerate(ROWS)]


def _fields(it: Any) -> tuple[Any, ...]:
    return (
        it.frame,
        it.command,
        it.autocontinue,
        it.param1,
        it.param2,
        it.param3,
        it.param4,
        it.x,
        it.y,
        it.z,
    )


@pytest.mark.parametrize("seq", range(1, len(ROWS)))  # seq 0 is home: the vehicle's own
def test_both_models_give_what_arducopter_read_back(seq: int) -> None:
    up, real = UPLOADED[seq], READ_BACK[seq]
    assert _fields(stored_item(up)) == _fields(real)
    sim = StoredItem(
        seq,
        up.frame,
        up.command,
        0,
        up.autocontinue,
        up.param1,
        up.param2,
        up.param3,
        up.param4,
        up.x,
        up.y,
        up.z,
        0,
    )
    assert _fields(ap_storage.stored(sim)) == _fields(real)


def test_the_real_read_back_verifies_only_with_the_ardupilot_model() -> None:
    assert compare_items(UPLOADED, READ_BACK, flavour="ardupilot") == []
    assert len(compare_items(UPLOADED, READ_BACK, flavour="px4")) > 20


def _positioned() -> list[int]:
    return [i for i in range(1, len(ROWS)) if READ_BACK[i].x != 0]


@pytest.mark.parametrize(
    ("name", "change"),
    [
        ("latitude", lambda it: replace(it, x=it.x + 2)),
        ("longitude", lambda it: replace(it, y=it.y - 2)),
        ("altitude", lambda it: replace(it, z=it.z + 0.05)),
        ("command", lambda it: replace(it, command=19 if it.command == 16 else 16)),
        ("frame", lambda it: replace(it, frame=0 if it.frame != 0 else 3)),
    ],
)
def test_every_real_difference_still_fails(name: str, change: Any) -> None:
    for seq in _positioned():
        wrong = [*READ_BACK[:seq], change(READ_BACK[seq]), *READ_BACK[seq + 1 :]]
        problems = compare_items(UPLOADED, wrong, flavour="ardupilot")
        assert problems and problems[0].startswith(f"item {seq}:"), (name, seq)


def test_a_changed_hold_time_or_delay_fails() -> None:
    holds = [i for i in range(1, len(ROWS)) if READ_BACK[i].command in (16, 22, 21, 93)]
    for seq in holds:
        wrong = [
            *READ_BACK[:seq],
            replace(READ_BACK[seq], param1=READ_BACK[seq].param1 + 1),
            *READ_BACK[seq + 1 :],
        ]
        assert compare_items(UPLOADED, wrong, flavour="ardupilot"), seq


def test_order_and_count_matter() -> None:
    swapped = [READ_BACK[0], READ_BACK[2], READ_BACK[1], *READ_BACK[3:]]
    assert compare_items(UPLOADED, swapped, flavour="ardupilot")
    assert compare_items(UPLOADED, READ_BACK[:-1], flavour="ardupilot")[0].startswith("count")


def test_unmeasured_commands_are_compared_as_sent() -> None:
    loiter = MissionItem(1, 3, 19, 0, 1, 2.5, 0.0, 3.0, 0.0, 275_000_000, -803_000_000, 7.0)
    assert stored_item(loiter) == loiter
    assert compare_items(
        [READ_BACK[0], loiter], [READ_BACK[0], replace(loiter, param3=0.0)], flavour="ardupilot"
    )
