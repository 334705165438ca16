# Defaults of the simulated Hogan (1987) rig. ROS params-file format; the rig
# core (rig_sim.config.RigConfig) reads the same file, so this is the one
# source of defaults. SI units; every key names its unit.
rig_sim:
  ros__parameters:
    arm:                        # docs/rig-reference.md, parallelogram drive, absolute angles
      l1_m: 0.30                # link 1, shoulder to elbow
      l2_m: 0.30                # link 2, elbow to tip
      m1_kg: 0.60
      lc1_m: 0.15               # link 1 centre of mass from the shoulder
      ic1_kgm2: 0.0045          # link 1 inertia about its centre
      m2_kg: 0.55               # link 2 incl. the joystick housing
      lc2_m: 0.17               # link 2 centre of mass from the elbow
      ic2_kgm2: 0.0060
      crank_a_m: 0.06           # crank on motor 2 (points away from link 2)
      crank_m_kg: 0.15
      crank_lc_m: 0.03
      crank_ic_kgm2: 4.5e-5
      coupler_m_kg: 0.20        # coupler bar, length l1, centre at its middle
      coupler_ic_kgm2: 0.0015
      armature1_kgm2: 0.003     # motor 1 rotor, added to link 1
      armature2_kgm2: 0.003     # motor 2 rotor, added to the crank
      friction_viscous_nms: 0.005   # per joint: motor 1, motor 2, elbow
      friction_coulomb_nm: 0.01
      speed_limit_rads: 10.0    # motor no-load speed (back-EMF)
      elbow_min_rad: 0.2        # stops on q2 - q1: the parallelogram stays away from its
      elbow_max_rad: 2.94       # change points 0 and pi, where it could flip
    joystick:
      stiffness_npm: 10216.0    # 700 lbf/ft, each axis
      damping_nspm: 20.0
      tip_mass_kg: 0.02
      tip_radius_m: 0.005
      spring_length_m: 10.0     # rest length of each axis spring (long: acts along its axis)
    barrier:
      enabled: true
      point_m: [0.0, 0.40]      # a point of the line where the tip centre stops
      normal: [0.0, -1.0]       # outward normal of the face (towards the arm)
      friction: 0.0             # Coulomb coefficient tip/barrier
      half_length_m: 2.0
      depth_m: 0.5
      mount_stiffness_npm: 0.0  # N/m along the normal; 0 = rigid, static (the paper's concrete block)
      mount_damping_nspm: 2.0   # N s/m, only when mounted (zeta 0.1 at 1000 N/m with the mass below)
      mount_mass_kg: 0.1        # kg, the moving barrier, only when mounted
    adc:
      pot_bits: 12
      pot_range_rad: 6.283185307179586
      joy_bits: 12
      joy_full_scale_n: 20.0    # +- full scale
      pot_noise_lsb: 0.0        # Gaussian std before quantisation, 0 = off
      joy_noise_lsb: 0.0
      seed: 0
    dac:
      bits: 12
      full_scale_nm: 8.5        # +- full scale per motor
    timing:
      cycle_s: 0.009            # LSI-11/23 cycle T
      delay_s: 0.009            # command of sample k goes out at t_k + delay_s
    physics:
      substeps: 36              # per cycle: dt = 0.25 ms (convergence: tests/test_rig_core.py)
      iterations: 10            # pymunk solver iterations
      collision_slop_m: 1.0e-5
      joint_error_bias: 1.0e-9  # pivot error left after 1 s (pymunk default 0.9^60 drifts > 0.1 mm)
    initial:
      tip_m: [0.0, 0.25]        # at rest, tip here, elbow on the side q2 > q1
    mode: lockstep              # lockstep | realtime
    lockstep:
      resend_s: 0.2             # wall time before /clock and samples are sent again
      timeout_s: 1.0            # wall time before a sample's command is given up
      start_wait_s: 10.0        # wall time to wait for a /rig/torque_cmd publisher at start; longest warm-up
                                # (no sample given up until one answer came within timeout_s)
    start:                      # what the first sample waits for, in both modes (lockstep: also lockstep.start_wait_s)
      timeout_s: 30.0           # wall time; then it starts anyway, naming what is missing
      wait_for_readers: ""      # e.g. "trajectory_virtual": must read /rig/joint_pots and /rig/run_start (lockstep: /clock or the pots)
      wait_for_recorders: ""    # e.g. "hogan_recorder": must read every topic that has a publisher
    realtime_priority: 0        # SCHED_FIFO 1-99 for every thread of the process, 0 = off (what is granted is logged)
    markers: true               # /rig/markers (MarkerArray, frame base) with every sample; false = off
    watchdog_cycles: 3          # missed commands in a row before zero torque (0 = off)
    duration_s: 0.0             # simulated run length, 0 = forever
    autostart: false
    exit_when_done: true
