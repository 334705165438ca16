# The test task of Hogan (1987), figures 3 and 4 (docs/rig-reference.md): x0 goes once round
# a 0.10 m circle in 4 s (after a 0.5 s speed ramp); a rigid barrier at y = 0.40 m cuts it 5 cm deep.
# Target impedance M = 0.8 kg, B = 3 N s/m, K = 65.67 N/m (4.5 lbf/ft), from the nodes' default YAML.
name: paper_test_task
description: Hogan 1987 test task, with and without end-point force feedback
mode: lockstep
duration_s: 5.0
variants:
  - name: with_force_feedback
    figure: 3
    description: eq. 23 with the joystick force fed back (fig. 3)
    controller:
      force_feedback: true
  - name: without_force_feedback
    figure: 4
    description: the same algorithm with the force sensor disconnected (fig. 4)
    controller:
      force_feedback: false
