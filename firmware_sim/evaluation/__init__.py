"""Judging maps by their runs: the batch-simulation checks, the map checks of verify and the release gate, the goals of empc_lash."""
