"""The QoS profiles of the rig's topics, and the publisher options of the data publishers (one place).

- `QOS` (reliable, keep the last 1000, volatile): the rig's samples, /clock, the stats of the
  controller and the trajectory node, and every lockstep subscription. Deep history: a recorder
  that falls behind (lockstep runs faster than real time) still gets every sample as long as it is
  less than 1000 messages behind on a topic.
- `KEPT_QOS` (the same history, transient_local): what the controller and the trajectory node
  publish (/rig/torque_cmd, /impedance_controller/state, /virtual_position), in both modes. Why:
  the realtime rig can see that a recorder subscribes to those topics, not that the controller's
  or the trajectory node's writer has matched it; a recorder whose match completes just after the
  start would miss the first messages. A transient_local reader (the recorder asks for it when every
  offer is transient_local, as rosbag2 does) gets the kept history on matching; a volatile reader
  (the rig, the controller) gets none, so no old command or x0 is ever replayed to a node (and the
  rig drops any command that does not name its current sample anyway). Lockstep data do not depend
  on it (the controller pairs by stamp): bit-identical either way.
- `LATCHED_QOS` (reliable, depth 1, transient_local): /rig/run_start and /rig_sim/stats: a reader
  that joins late still gets the run's t_0 and the last counters.
- `REALTIME_INPUT_QOS` (reliable, the last 10): the realtime controller's inputs. A controller that
  falls behind must act on the newest sample, not work through a backlog of stale ones.
- `NO_EVENTS`: no default QoS-event handlers on the data publishers: each adds to every executor
  wait (about a third of a lockstep cycle, benchmarks/bench_graph.py); subscriptions keep theirs,
  so an incompatible QoS is still reported.
"""
from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

DEPTH = 1000  # messages kept per topic by the deep profiles

QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=DEPTH)
KEPT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
REALTIME_INPUT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
