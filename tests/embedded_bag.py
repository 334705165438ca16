"""A small bag of the test task without DDS, for the analysis and animation tests.

The rig and controller cores run in one process (hogan_lab.stability.inprocess, the lockstep path the
nodes take, bit for bit); every sample is written with the project's recorder writer
(BagWriter) as the rig, trajectory and controller nodes publish it (docs/architecture.md):
the same topics, types, stamps and frames. Options leave out the controller's state (a bag
of another controller) or the configuration (a bag recorded by hand without it).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from hogan_lab.stability.inprocess import configs, run_embedded
from hogan_lab.base.nodeparams import default_params
from hogan_lab.bags.writer import BagWriter
from rig_bus.state_layout import STATE_FIELDS, STATE_INDEX, STATE_LABEL
from rig_bus.stamp import from_ns

TYPES = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "/rig/joint_pots": "sensor_msgs/msg/JointState",
    "/rig/joystick": "geometry_msgs/msg/WrenchStamped",
    "/virtual_position": "geometry_msgs/msg/PointStamped",
    "/rig/torque_cmd": "std_msgs/msg/Float64MultiArray",
    "/rig/truth/joints": "sensor_msgs/msg/JointState",
    "/rig/truth/tip": "geometry_msgs/msg/PointStamped",
    "/rig/truth/contact_force": "geometry_msgs/msg/WrenchStamped",
    "/impedance_controller/state": "std_msgs/msg/Float64MultiArray",
}
WATCHDOG_STAMP_NS = 123_456_789  # ns: a watchdog command's node-clock stamp, 0.123 s after t_0 (off the 9 ms grid)


def write_embedded_bag(path: Path, duration_s: float = 2.5, controller: dict[str, Any] | None = None,
                       with_state: bool = True, with_config: bool = True,
                       drop: tuple[str, ...] = (), epoch_ns: int | None = None,
                       run_start: bool = True, skip: tuple[int, ...] = (), watchdog_commands: int = 0,
                       config: dict[str, Any] | None = None) -> Path:
    """Run the test task embedded for duration_s (s) and write it as a rosbag2 folder at path.

    controller: overrides of impedance_controller parameters (e.g. {"force_feedback": False}).
    with_state: write /impedance_controller/state (x, F and flags only; M_actual and G zero).
    with_config: write the run configuration (rig, trajectory, controller, scenario) as the
    orchestrator does; without it the bag is one recorded by hand. drop: topics left out.
    epoch_ns: write the run as a realtime rig stamps it: every stamp (and sample label) shifted
    by this wall-clock t_0 (ns), no /clock, the scenario's mode "realtime", and (run_start) t_0
    on /rig/run_start, as the rig latches it. The samples' values are the lockstep run's.
    skip: sample indices k written as a realtime controller gives a sample up: no torque command, a state
    with skipped = 1 and the law's fields NaN (the other samples' values stay the run's, which answered all).
    watchdog_commands: that many zero-torque commands labelled with a stamp of no sample (t_0 +
    WATCHDOG_STAMP_NS + j ms), each with its state (stale = 1), as the realtime controller's watchdog sends them.
    config: the bag's configuration as given (e.g. hogan-record --all's node_parameters), instead of the
    orchestrator's sections of with_config.
    """
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PointStamped, WrenchStamped
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    ctrl_over = dict(controller or {})
    rig_cfg, ctrl_cfg, profile = configs(None, ctrl_over, None)
    truths: list[Any] = []
    emb = run_embedded(rig_cfg, ctrl_cfg, profile, duration_s, on_cycle=lambda rig, k: truths.append(rig.truth()))
    assert not emb.error, emb.error
    given = config
    config = None
    if with_config:
        config = {"rig": rig_cfg.to_dict(), "trajectory": default_params("trajectory_virtual"),
                  "controller": {**default_params("impedance_controller"), **ctrl_over},
                  "scenario": {"duration_s": duration_s, "mode": "lockstep", "name": "embedded"},
                  "variant": {"name": "embedded"}}
        if epoch_ns is not None:
            config["scenario"]["mode"] = "realtime"
    if given is not None:
        config = given
    types = dict(TYPES)
    if epoch_ns is not None:
        del types["/clock"]  # the realtime rig publishes no /clock
        if run_start:
            types["/rig/run_start"] = "builtin_interfaces/msg/Time"
    w = BagWriter(path, config, {"log_time_clock": "test (embedded)"})
    topics = [t for t in types if t not in drop and (with_state or t != "/impedance_controller/state")]
    for t in topics:
        w.add_topic(t, types[t])

    def stamp(t_ns: int) -> Time:
        return from_ns(t_ns)

    def put(topic: str, msg: Any, log_ns: int) -> None:
        if topic in topics:
            w.write(topic, serialize_message(msg), log_ns)

    t0_ns = epoch_ns or 0
    put("/rig/run_start", stamp(t0_ns), 10**9 - 1)
    for k, tr in enumerate(truths):
        t_ns = tr.t_ns + t0_ns
        st = stamp(t_ns)
        log = 10**9 + t_ns  # the recorder's clock: any increasing time will do
        put("/clock", Clock(clock=st), log)
        pots = JointState(name=["q1", "q2"], position=[float(v) for v in emb.q[k]])
        pots.header.stamp = st
        put("/rig/joint_pots", pots, log + 1)
        joy = WrenchStamped()
        joy.header.stamp, joy.header.frame_id = st, "joystick"
        joy.wrench.force.x, joy.wrench.force.y = (float(v) for v in emb.f_joystick[k])
        put("/rig/joystick", joy, log + 2)
        truth_j = JointState(name=["q1", "q2"], position=[float(v) for v in tr.q], velocity=[float(v) for v in tr.qd],
                             effort=[float(v) for v in tr.applied_torque])
        truth_j.header.stamp = st
        put("/rig/truth/joints", truth_j, log + 3)
        tip = PointStamped()
        tip.header.stamp, tip.header.frame_id = st, "base"
        tip.point.x, tip.point.y = (float(v) for v in tr.tip)
        put("/rig/truth/tip", tip, log + 4)
        cf = WrenchStamped()
        cf.header.stamp, cf.header.frame_id = st, "base"
        cf.wrench.force.x, cf.wrench.force.y = (float(v) for v in tr.contact_force)
        put("/rig/truth/contact_force", cf, log + 5)
        x0 = PointStamped()
        x0.header.stamp, x0.header.frame_id = st, "base"
        x0.point.x, x0.point.y = (float(v) for v in emb.x0[k])
        put("/virtual_position", x0, log + 6)
        if k not in skip:
            tau = Float64MultiArray(data=[float(v) for v in emb.torque[k]])
            tau.layout.dim = [MultiArrayDimension(label=f"sample_stamp_ns={t_ns}", size=2, stride=2)]
            put("/rig/torque_cmd", tau, log + 7)
        row = [0.0] * len(STATE_FIELDS)  # M_actual, G, xdot, compute time: zero (not recomputed here)
        row[STATE_INDEX["stamp"]] = t_ns * 1e-9
        row[STATE_INDEX["x"]:STATE_INDEX["y"] + 1] = [float(v) for v in emb.x[k]]
        row[STATE_INDEX["fx"]:STATE_INDEX["fy"] + 1] = [float(v) for v in emb.force[k]]
        if k in skip:  # given up: the law did not run
            row = [float("nan")] * len(STATE_FIELDS)
            row[STATE_INDEX["stamp"]] = t_ns * 1e-9
            for flag in ("singular", "stale"):
                row[STATE_INDEX[flag]] = 0.0
            row[STATE_INDEX["skipped"]] = 1.0
        state = Float64MultiArray(data=[float(v) for v in row])
        state.layout.dim = [MultiArrayDimension(label=STATE_LABEL, size=len(row), stride=len(row))]
        put("/impedance_controller/state", state, log + 8)
        if k == 20:  # the watchdog's zero commands, among the run's
            for j in range(watchdog_commands):
                wdc = Float64MultiArray(data=[0.0, 0.0])
                wdc.layout.dim = [MultiArrayDimension(label=f"sample_stamp_ns={t0_ns + WATCHDOG_STAMP_NS + j * 10**6}",
                                                      size=2, stride=2)]
                put("/rig/torque_cmd", wdc, log + 9)
                wds = [float("nan")] * len(STATE_FIELDS)  # its state: stale, the law's fields NaN
                wds[STATE_INDEX["stamp"]] = (t0_ns + WATCHDOG_STAMP_NS + j * 10**6) * 1e-9
                wds[STATE_INDEX["skipped"]], wds[STATE_INDEX["stale"]] = 0.0, 1.0
                state = Float64MultiArray(data=wds)
                state.layout.dim = [MultiArrayDimension(label=STATE_LABEL, size=len(wds), stride=len(wds))]
                put("/impedance_controller/state", state, log + 10)
    w.close()
    return Path(path)
