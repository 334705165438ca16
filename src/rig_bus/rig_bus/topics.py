"""Every topic and service name of the rig's graph, in one place (docs/architecture.md, "Topics").

The nodes, the lab (orchestrator, recorder, analysis) and the benchmarks import these names;
no other source file spells a topic out.
"""
from __future__ import annotations

CLOCK = "/clock"  # rosgraph_msgs/Clock, rig_sim (lockstep only): t_k
JOINT_POTS = "/rig/joint_pots"  # sensor_msgs/JointState, rig_sim: 12-bit pot values, rad
JOYSTICK = "/rig/joystick"  # geometry_msgs/WrenchStamped, rig_sim: 12-bit joystick force, N, link-2 frame
JOYSTICK_CLIPPED = "/rig/joystick_clipped"  # std_msgs/Bool, rig_sim: a joystick axis at full scale
TORQUE_CMD = "/rig/torque_cmd"  # std_msgs/Float64MultiArray, impedance_controller: [tau1, tau2] N m
VIRTUAL_POSITION = "/virtual_position"  # geometry_msgs/PointStamped, trajectory_virtual: x0, m
TRUTH_JOINTS = "/rig/truth/joints"  # sensor_msgs/JointState, rig_sim: true q, q', applied torque
TRUTH_TIP = "/rig/truth/tip"  # geometry_msgs/PointStamped, rig_sim: true tip position, m
# geometry_msgs/PointStamped, rig_sim, only with the barrier on a spring: where barrier.point_m is now, m
TRUTH_BARRIER = "/rig/truth/barrier"
TRUTH_CONTACT_FORCE = "/rig/truth/contact_force"  # geometry_msgs/WrenchStamped, rig_sim: force on the barrier, N
RUN_START = "/rig/run_start"  # builtin_interfaces/Time, rig_sim (realtime only): t_0, latched
CONTROLLER_STATE = "/impedance_controller/state"  # std_msgs/Float64MultiArray: rig_bus.state_layout
RIG_STATS = "/rig_sim/stats"  # std_msgs/String, JSON counters (latched)
CONTROLLER_STATS = "/impedance_controller/stats"  # std_msgs/String, JSON counters
TRAJECTORY_STATS = "/trajectory_virtual/stats"  # std_msgs/String, JSON counters
RIG_MARKERS = "/rig/markers"  # visualization_msgs/MarkerArray, rig_sim: mechanism, tip, barrier, force arrow (base)
VIRTUAL_POSITION_MARKER = "/virtual_position/marker"  # visualization_msgs/Marker, trajectory_virtual: x0 sphere
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray, every node: its counters (rig_bus.diagnostics)
RIG_START_SERVICE = "/rig_sim/start"  # std_srvs/Trigger: starts a rig not on autostart
# std_srvs/Trigger: a lockstep rig whose run is over back to its initial state, for the next run (t = 0)
RIG_RESET_SERVICE = "/rig_sim/reset"

STATS_TOPICS = (RIG_STATS, CONTROLLER_STATS, TRAJECTORY_STATS)
# Everything a run records (RUN_START only in realtime, CLOCK only in lockstep); a run whose barrier is on a
# spring records TRUTH_BARRIER too.
RECORDED = (CLOCK, JOINT_POTS, JOYSTICK, JOYSTICK_CLIPPED, TORQUE_CMD, VIRTUAL_POSITION, TRUTH_JOINTS, TRUTH_TIP,
            TRUTH_CONTACT_FORCE, CONTROLLER_STATE, *STATS_TOPICS, RIG_MARKERS, VIRTUAL_POSITION_MARKER, DIAGNOSTICS)
