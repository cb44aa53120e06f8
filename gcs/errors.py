"""The one exception root of the ground station.

Every message states the thing, the value, the constraint and the fix, on one line, so the CLI can
print it as ``haucs: error: <message>`` without a traceback.
"""

from __future__ import annotations


class GcsError(Exception):
    """Root of every error the ground station raises on purpose."""


class InputError(GcsError, ValueError):
    """Bad input from a file or an argument (exit status 2)."""


class PlanError(InputError):
    """Inputs that are individually valid but leave nothing sensible to plan."""


class OperationError(GcsError):
    """A well-formed operation that failed (exit status 1), e.g. a vehicle refused a mission."""
