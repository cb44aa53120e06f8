"""Fixtures of the simulator-in-the-loop tests."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.support.station_fleet import fleet_factory


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Callable[..., Path]]:
    """Three simulated AUPs and their station's configuration (`fleet_factory`)."""
    yield from fleet_factory(tmp_path)
