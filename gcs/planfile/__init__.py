"""Layer 3: the plan's files: writing plan.json, QGC .plan, QGC WPL 110, GeoJSON and plan.png.

Imports the layers below it only.
"""
