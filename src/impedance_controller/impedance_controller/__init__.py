"""Hogan's impedance control law (eq. 23, errata fixed) with end-point force feedback, no inverse kinematics."""
