"""Layer 5: flying one or more AUPs: the sliding-mode tracking law, the lean governor, upload and
verify, the per-AUP flight loop and its report.

Imports the layers below it only.
"""
