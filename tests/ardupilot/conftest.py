"""The real-autopilot tier: ArduCopter SITL instances started and stopped per test.

Every test here is marked `ardupilot` and runs by default. It skips, saying why, only where the
SITL launcher (`../shared/ardupilot/sitl` beside the checkout, or `$HAUCS_ARDUPILOT_SITL`) is
absent. Instances come from `tests.support.sitl.launch`, each with a run directory under the
test's tmp path, and are stopped in teardown; our link runs on their clock's scale.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.support.sitl import SITL, Sitl, SitlError, launch

SPEEDUP = 10.0


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.ardupilot)


StartSitl = Callable[..., Sitl]


@pytest.fixture
def start_sitl(tmp_path: Path) -> Iterator[StartSitl]:
    """`start_sitl(lat, lon, sysid=1, udp_port=None, params=None, speedup=SPEEDUP)` starts an
    instance (params: ArduPilot parameters for EXTRA_PARM) and returns it once it answers."""
    if not SITL.is_file():
        pytest.skip(
            f"ArduCopter SITL not found at {SITL} (the shared/ardupilot folder beside "
            "the checkout, or $HAUCS_ARDUPILOT_SITL)"
        )
    started: list[Sitl] = []

    def start(
        lat: float,
        lon: float,
        *,
        sysid: int = 1,
        udp_port: int | None = None,
        params: dict[str, float] | None = None,
        speedup: float = SPEEDUP,
    ) -> Sitl:
        try:
            sitl = launch(
                lat,
                lon,
                tmp_path / "sitl",
                sysid=sysid,
                udp_port=udp_port,
                params=params,
                speedup=speedup,
                taken={s.index for s in started},
            )
        except SitlError as e:
            pytest.fail(str(e))
        started.append(sitl)
        return sitl

    yield start
    for sitl in started:
        sitl.stop()
