"""Experiment tooling for the emulated Hogan 1987 rig (never imported by the nodes)."""
