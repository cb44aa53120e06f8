"""HAUCS ground control: farm loading, exact coverage planning, MAVLink missions and flight."""

__version__ = "0.1.0"
