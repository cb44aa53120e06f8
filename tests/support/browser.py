"""Headless Debian chromium for the browser tests (driven by Playwright, which downloads no
browser here): where it is, the flags it runs with, and where screenshots go
(``$HAUCS_TEST_ARTIFACTS``, default ``test-artifacts/`` in the checkout)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from tests.conftest import ROOT

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def artifacts() -> Path:
    """The folder for screenshots (made if missing)."""
    folder = Path(os.environ.get("HAUCS_TEST_ARTIFACTS", ROOT / "test-artifacts"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder
