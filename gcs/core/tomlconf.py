"""Reading TOML configuration files with one-line errors that name the file, the key, the value
and the fix (the station's and the central server's configurations)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import tomllib

from gcs.core.errors import InputError

__all__ = ["Reader", "load_toml"]


def load_toml(path: Path) -> dict[str, Any]:
    """The document of TOML file `path`; `InputError` when it cannot be read or parsed."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror}); fix: check the path") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc}); fix: correct the file") from None


class Reader:
    """Typed reads of the tables of configuration file `source` (paths relative to it)."""

    def __init__(self, source: Path) -> None:
        self.source = source

    def fail(self, key: str, value: Any, fix: str) -> InputError:
        """The one-line error for `key` = `value`, with what to do (`fix`)."""
        return InputError(f"{self.source}: {key}={value!r} {fix}")

    def number(self, table: dict[str, Any], key: str, where: str, default: float) -> float:
        """A number > 0 (`default` when absent); `where` prefixes the key in errors."""
        value = table.get(key, default)
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not (math.isfinite(value) and value > 0)
        ):
            raise self.fail(where + key, value, "must be a number > 0")
        return float(value)

    def table(self, doc: dict[str, Any], key: str) -> dict[str, Any]:
        """The sub-table `key` ({} when absent)."""
        value = doc.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(key, value, f"must be a table ([{key}])")
        return value

    def known(self, table: dict[str, Any], allowed: tuple[str, ...], where: str) -> None:
        """Refuse a key of `table` not in `allowed` (a typo must not be silently ignored)."""
        for key in table:
            if key not in allowed:
                raise self.fail(
                    where + key, table[key], f"is not a known key; use one of {', '.join(allowed)}"
                )

    def secret(self, doc: dict[str, Any], key: str, where: str = "") -> tuple[str, Path]:
        """The one line of the file named by `key` (a token, a password) and its path."""
        path = self.path(doc, key, None)
        try:
            return path.read_text(encoding="utf-8").strip(), path
        except (OSError, UnicodeDecodeError) as exc:
            raise self.fail(where + key, str(path), f"cannot be read ({exc})") from None

    def path(self, doc: dict[str, Any], key: str, default: str | None) -> Path:
        """A path (relative to the configuration file's folder)."""
        value = doc.get(key, default)
        if not isinstance(value, str) or not value:
            raise self.fail(key, value, "must be a path (a string, relative to this file)")
        p = Path(value).expanduser()
        return p if p.is_absolute() else self.source.parent / p
