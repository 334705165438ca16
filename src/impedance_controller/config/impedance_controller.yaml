# Defaults of the impedance_controller node (ROS params-file format): the target impedance of
# fig. 3 and the rig of docs/rig-reference.md. SI units. Override with --params-file or -p name:=value.
# Every parameter may be changed while the node runs; it takes effect at the next cycle.
impedance_controller:
  ros__parameters:
    mode: lockstep             # lockstep (the rig waits for each answer) | realtime (wall clock); inputs paired by stamp
    rate_hz: 111.1             # Hz, A/D sampling rate (the LSI-11's 9 ms cycle)
    velocity_period_s: 0.009   # s, T dividing the backward difference: the LSI-11 cycle (rig_sim cycle_s); 0 = 1 / rate_hz
    stale_cycles: 3            # samples given up in a row before commanding zero torque
    input_deadline_s: 0.006    # s, realtime: wait for a sample's other inputs at most this long after its first
    realtime_priority: 0       # SCHED_FIFO priority asked for at start (1-99); 0 = normal scheduling
    torque_limit_nm: 8.5       # N m, |tau| clip before publishing (the D/A range)
    law: eq23                  # eq23 (Hogan's eq. 23) | jt_pd (J^t K, B; no M, no force feedback) | admittance | a plugin
    law_params: "{}"           # a plugin law's own parameters, one JSON object
    force_feedback: true       # false: the joystick reading is replaced by zero (fig. 4); eq23 and admittance
    stats_period_s: 1.0        # s, period of /impedance_controller/stats (wall time)
    M: [0.8, 0.0, 0.0, 0.8]    # kg, target inertia, row-major 2x2 (or a diagonal of 2)
    B: [3.0, 0.0, 0.0, 3.0]    # N s/m, target damping
    K: [65.67, 0.0, 0.0, 65.67]  # N/m, target stiffness (4.5 lbf/ft)
    admittance:                # law admittance: joint PD tracking q_c = IK(x_c), tau = kp (q_c - q) - kd q'
      # kp_i = 0.03 I_ii / T^2, kd_i = 0.22 I_ii / T (I11, I22 below, T = 9 ms): omega_n = 19 rad/s,
      # zeta = 0.64 per joint; the sampled loop with its one-cycle D/A delay has spectral radius <= 0.94
      # for every coupling I12 cos(q2 - q1) (tests/test_laws.py); kp twice as stiff (0.06 I/T^2) is unstable.
      kp_nm_per_rad: [28.0, 9.5]   # N m/rad, joint 1, joint 2
      kd_nms_per_rad: [1.9, 0.64]  # N m s/rad
    model:                     # the controller's model of the arm (absolute angles)
      l1_m: 0.30               # m, link 1
      l2_m: 0.30               # m, link 2 to the tip
      i11_kgm2: 0.0765         # kg m^2
      i22_kgm2: 0.0258         # kg m^2
      i12_kgm2: 0.0263         # kg m^2
      singular_sigma_m: 0.02   # m, sigma_min(J) below which the law damps J^-1
