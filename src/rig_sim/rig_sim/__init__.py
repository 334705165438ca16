"""Simulated bench rig of Hogan 1987: pymunk two-link parallelogram arm, force joystick, rigid barrier,
12-bit A/D and D/A, LSI-11/23 timing.

Modules: `config` (RigConfig, from config/rig_sim.yaml, the one source of defaults), `mechanism`
(pymunk model, `absolute_inertias`, `inverse_kinematics`), `interface` (A/D, D/A, speed limit,
D/A schedule; pure), `rig` (`Rig`, the core without ROS), `conversions` (messages), `node`
(the `rig_sim` console script: lockstep and realtime).

Decisions where the spec is silent:
- physics step: 36 steps per 9 ms cycle (0.25 ms): 35 steps per period of the 114 Hz tip mode,
  160 of the 25 Hz arm-on-joystick mode; pymunk's contact is first order in dt, and at 36 vs 72
  steps an impact transient agrees within 0.7 mm (tip), 0.9 % (first-impact impulse) and
  0.5 N on a 25 N joystick-spring peak (tests/test_rig_core.py::test_contact_transient_converges...).
- barrier: `barrier.point_m`/`normal` give the line where the tip's *centre* stops (the point
  L(q) models); the solid face lies tip_radius_m (5 mm) in front of it.
- elbow stops at q2 - q1 in [0.2, 2.94] rad (rigid): without them the parallelogram can flip
  at its change points (q2 - q1 = 0, pi).
- joint friction at motor 1, motor 2 and the elbow; the coupler's pivots frictionless.
- pivots' error_bias 1e-9 (pymunk's default lets the closed loop drift by > 0.1 mm).
- /rig/truth/joints position is the continuous (unwrapped) angle; the pots wrap to [-pi, pi).
- a refused command counts as a missed one for the watchdog (the controller answered, badly).
"""
