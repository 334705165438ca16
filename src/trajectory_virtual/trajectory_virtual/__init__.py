"""Streams the virtual position x0 of an impedance controller (circle, fixed point, line)."""
