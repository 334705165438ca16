# Defaults of the trajectory_virtual node (ROS params-file format): the circle of the
# test task of docs/rig-reference.md. SI units. Override with --params-file or -p name:=value.
# Lockstep when use_sim_time is true (one x0 per /clock), else realtime (one x0 per /rig/joint_pots
# sample, t = 0 at the rig's /rig/run_start).
trajectory_virtual:
  ros__parameters:
    profile: circle            # circle | fixed | line
    rate_hz: 111.1             # Hz, deprecated and ignored (x0 answers each sample of the rig)
    blend_s: 0.5               # s, a parameter change moves x0 to the new profile over this time
    frame_id: base             # frame of /virtual_position
    stats_period_s: 1.0        # s, period of the JSON counters on /trajectory_virtual/stats (wall time)
    realtime_priority: 0       # SCHED_FIFO 1-99 for every thread of the process, 0 = as started (what is granted is logged)
    circle:
      center_m: [0.0, 0.35]    # m, base frame
      radius_m: 0.10           # m
      direction: 1             # +1 counter-clockwise, -1 clockwise
      lap_time_s: 4.0          # s per lap at full speed
      start_phase_rad: -1.5707963267948966  # rad, -pi/2 = bottom of the circle
      ramp_s: 0.5              # s, angular speed ramps linearly from 0 over this time
    fixed:
      point_m: [0.0, 0.25]     # m, base frame
    line:
      start_m: [0.0, 0.25]     # m, base frame, x0 at the moment the line starts
      velocity_mps: [0.0, 0.05]  # m/s, constant
