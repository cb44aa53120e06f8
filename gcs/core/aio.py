"""Running the ground station's coroutines: on uvloop's event loop where it is installed.

uvloop (libuv under asyncio's API) cuts the wait and dispatch between a datagram's arrival and
our handler, the part of a mission round trip that is ours; an upload of thousands of items is
made of round trips. Windows, which uvloop does not support, keeps asyncio's own loop.
"""

from __future__ import annotations

import asyncio
import importlib.util
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

#: The event loop `run` uses: "uvloop" or "asyncio".
LOOP = "uvloop" if importlib.util.find_spec("uvloop") is not None else "asyncio"


def run(main: Coroutine[Any, Any, T]) -> T:
    """`asyncio.run(main)`, on uvloop's loop when uvloop is installed."""
    if LOOP == "uvloop":
        import uvloop

        return uvloop.run(main)
    return asyncio.run(main)
