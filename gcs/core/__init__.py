"""Layer 0: what every layer uses: errors, geodesy and the local frame, frame-tagged coordinate
pairs, the event loop, help formatting.

Imports nothing else from gcs.
"""
