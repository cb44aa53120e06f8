"""A kinematic AUP simulator that speaks MAVLink 2 over UDP like a PX4 or ArduPilot vehicle."""

__version__ = "0.1.0"
