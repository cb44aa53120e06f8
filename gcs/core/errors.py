"""The one exception root of the ground station.

Every message states the thing, the value, the constraint and the fix, on one line, so the CLI can
print it as ``haucs: error: <message>`` without a traceback.
"""

from __future__ import annotations


class GcsError(Exception):
    """Root of every error the ground station raises on purpose."""


class InputError(GcsError, ValueError):
    """Bad input from a file or an argument (exit status 2)."""


class FarmError(InputError):
    """A defect in a farm file (exit status 2)."""


class PlanError(InputError):
    """Inputs that are individually valid but leave nothing sensible to plan."""


class OperationError(GcsError):
    """A well-formed operation that failed (exit status 1), e.g. a vehicle refused a mission."""


class ParamError(PlanError):
    """A planning input out of its range: its name, its value, why, and the fix.

    ``str(exc)`` names the input as the library does (``alt_m: 500; ...``); `render` lets the
    command line name its own option instead (``--alt-m: 500; ...``). ``fix`` may contain
    ``{name}``, replaced by that label.
    """

    def __init__(self, name: str, value: object, reason: str, fix: str) -> None:
        self.name = name
        self.value = value
        self.reason = reason
        self.fix = fix
        super().__init__(self.render(name))

    def render(self, label: str) -> str:
        """The one-line message with the input called ``label``."""
        value = f"{self.value:g}" if isinstance(self.value, float) else str(self.value)
        return f"{label}: {value}; {self.reason}; fix: {self.fix.format(name=label)}"


def plural(count: int, singular: str, plural_form: str | None = None) -> str:
    """``"1 line"``, ``"2 lines"``: a count with its noun agreeing."""
    word = singular if count == 1 else (plural_form or singular + "s")
    return f"{count} {word}"
