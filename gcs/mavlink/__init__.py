"""Layer 2: MAVLink without I/O: mission items, the mission transfer protocol, commands,
ArduPilot's stored form of items, .tlog recording.

Imports gcs.core and gcs.planning only.
"""
