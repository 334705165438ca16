# The paper's test task with each control law of impedance_controller.laws (docs/controller-interface.md,
# "The control law"): `hogan-run examples/laws_scenario.yaml`, then `hogan-analyze` on each bag.
# Same rig, same 9 ms, 12-bit interface, same target M = 0.8 kg, B = 3 N s/m, K = 65.67 N/m (the YAML's).
name: laws_test_task
description: the paper's test task under eq. 23, Jacobian-transpose K/B and admittance control
mode: lockstep
duration_s: 5.0
variants:
  - name: eq23
    description: Hogan's eq. 23 with force feedback (fig. 3)
    controller:
      law: eq23
      force_feedback: true
  - name: jt_pd
    description: tau = J^t [K (x0 - L(q)) - B J q'], no inertia shaping, no force feedback
    controller:
      law: jt_pd
  - name: admittance
    description: the measured force drives M, B, K to a reference x_c, tracked by a joint PD (admittance.*)
    controller:
      law: admittance
      force_feedback: true
