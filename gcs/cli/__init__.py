"""Layer 7: the `haucs` command line, the demo and the terminal status boards.

The only layer that may import sitl_harness (the simulator) and the only one that prints.
"""
