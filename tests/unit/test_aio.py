"""gcs.core.aio: the ground station's coroutines run on uvloop where it is installed."""

from __future__ import annotations

import asyncio
import sys

import pytest

from gcs.core import aio


async def _loop_module() -> str:
    await asyncio.sleep(0)
    return type(asyncio.get_running_loop()).__module__


@pytest.mark.skipif(sys.platform == "win32", reason="uvloop does not support Windows")
def test_uvloop_is_installed_and_run_uses_it() -> None:
    assert aio.LOOP == "uvloop"  # a dependency off Windows: its absence is an install bug
    assert aio.run(_loop_module()).startswith("uvloop")


def test_without_uvloop_run_is_asyncio_s(monkeypatch: pytest.MonkeyPatch) -> None:
    async def fails() -> None:
        raise ValueError("from the coroutine")

    monkeypatch.setattr(aio, "LOOP", "asyncio")
    assert aio.run(_loop_module()).startswith("asyncio")
    with pytest.raises(ValueError, match="from the coroutine"):
        aio.run(fails())
