# The example controller run by the orchestrator: `hogan-run examples/jt_scenario.yaml`
# (docs/controller-interface.md, "Run it with the orchestrator").
name: jt_example
description: examples/jt_controller.py instead of impedance_controller, on the paper's task
mode: lockstep
duration_s: 5.0
controller_executable: jt_controller.py  # relative: from the current folder, else this file's folder
# controller_node: jt_controller         # the default: the executable's stem
controller:                              # jt_controller's own parameters (it checks them itself)
  K_npm: 200.0
  B_nspm: 10.0
variants:
  - name: jt
