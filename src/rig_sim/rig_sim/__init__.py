"""Simulated bench rig of Hogan 1987: pymunk two-link parallelogram arm, force joystick, rigid barrier, 12-bit A/D and D/A, LSI-11/23 timing."""
