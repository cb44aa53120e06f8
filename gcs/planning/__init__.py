"""Layer 1: from pond outlines to coverage and sampling plans (rotating calipers, BFP lines,
non-convex ponds and holes, the fleet split, sorties).

Imports only gcs.core.
"""
