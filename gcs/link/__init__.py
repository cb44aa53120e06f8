"""Layer 4: the asyncio MAVLink link (UDP, TCP, serial; signing; the heartbeat deadman) and the
vehicle clock check.

Imports the layers below it only.
"""
