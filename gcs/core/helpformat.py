"""The help formatter of every ``haucs`` command and of the simulator: real defaults only.

Kept apart from ``gcs.cli.main`` so the simulator's command line (``sitl_harness.cli``) can use it
without importing the ground station.
"""

from __future__ import annotations

import argparse


class RealDefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in the help, but not "(default: None)" or "(default: [])" for options that have
    none (their help says what happens without them)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        default = action.default
        if default is None or default is argparse.SUPPRESS or default == []:
            return action.help or ""
        return super()._get_help_string(action) or ""
