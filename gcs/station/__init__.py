"""Layer 6: the ground station: per-AUP scheduling, wind protection, lost AUPs, batteries,
restarts, its config, journal and work split.

Imports the layers below it only.
"""
