# Scenario 'current' of sim_loop.sh: as pool, with a 0.2 m/s cross current (east, across the pipe).
# Controllers: config/experiment.yaml (Sec. 5.2: v_r = 0.15, r_C = [0.5, 0, 0.5], controller
# model = diagonal Table 1 without damping, roll unactuated) EXCEPT three values, marked
# "differs from Sec. 5.2" below; simulator: true model = full Table 1, camera 7 Hz rendered.
# Initial camera centre p_C = [0.0, 0.3, -1.2063] (d* = 1.0063 m above the pipe axis);
# initial_position is that of B: p = p_C - R r_C.
#
# Why this scenario differs from Sec. 5.2 (deviations beyond the paper, scenario-level only;
# the control law is the paper's, config/experiment.yaml and config/simulation.yaml unchanged):
# With 0.15 m/s along and 0.2 m/s across the water the sway drag of Table 1 is
# (1.2 + 1700 |V_h|) 0.2 = 85 N against the 98 N of the single sway thruster, and the start
# (0.3 m east of the pipe, the current flowing east) needs an upstream transit at no more than
# ~0.017 m/s. While the camera is off to the side, q tilts about e1 and delta1_2 = |q| cos(theta)
# - |q*| goes negative (a steady 5 cm lateral offset balances a 12 cm height error): the vertical channel
# climbs. With the Sec. 5.2 values the vehicle climbs 3.5 m and is still 3.2 m high at 90 s.
#  1. inner_loop K_iV = K_V, K_iOmega = K_Omega (Sec. 5.2: 0.1 K): the integral carries 85 N
#     of drag; with 0.1 K its time constant K/K_i is 10 s, the lateral error reaches 0.7 m and
#     drives the climb; with K_i = K it is 1 s (of the order of the inner loop's M/K ~ 1.1 s).
#  2. outer_loop K2 = [0.4573, 1.5] (Sec. 5.2: [0.9, 1.5]): the vertical pair of Eq. (20),
#     s^2 + k21 s + k11 Q22, re-placed with the true Q22 = 0.01973 of the 0.2 m cylinder at d*
#     (the paper's gains imply Q22 ~ 0.075): K1 kept, k21 = 2 sqrt(k11 Q22) gives a double
#     pole at -0.229 instead of (-0.062, -0.838), i.e. the fastest slow pole for that k11. The
#     lateral pair with the true Q33 = 1.978 is already critically damped within 3 % (zeta
#     0.97, -0.75 +- 0.18j) and is kept.
#  3. duration_s = 120 (default 90): upstream transit, climb of ~2.3 m and descent take ~100 s;
#     the criteria are evaluated over the last 20 s.
# Max height error over the last 20 s (closed loop with exact features and the thruster model;
# the ROS loop agrees within ~1.5 cm): Sec. 5.2 values 3.5 m at 90 s, 3.0 m at 120 s (FAIL);
# 1. alone 6.9 cm at 120 s (FAIL); 2. alone 6.0 m (FAIL); 1. + 2. 2 mm at 120 s, 42 cm at 90 s.
# ROS loop, 1. + 2., 120 s: height 1.6 cm, lateral 3 mm, |delta1| 0.008, U 0.8 deg (pass).
# ./sim_loop.sh --scenario current
simulator:
  ros__parameters:
    mode: lockstep
    startup_settle_s: 2.0   # wall-clock pause once the peers are on the graph: every DDS endpoint pair matches (a first message lost to a late match changes the run)
    camera_latency_s: 0.05   # image -> borders latency modelled in lockstep (detection runs while the loop goes on); = outer_loop feature_latency_s
    physics_rate_hz: 100.0
    control_rate_hz: 50.0
    clock_rate_hz: 10.0   # /clock: timers (watchdogs >= 0.5 s, diagnostics 1 Hz) see sim time <= 0.1 s late; control runs on stamps
    camera_rate_hz: 7.0
    imu_rate_hz: 100.0
    dvl_rate_hz: 5.0
    duration_s: 120.0   # default 90 s elsewhere: see 3. above
    seed: 1
    current_v_f: [0.0, 0.2, 0.0]   # world NED [m/s]
    pipe_slope: 0.0
    pipe_radius: 0.1
    initial_position: [-0.483, 0.1706, -1.7063]
    initial_rpy_deg: [0.0, 0.0, 15.0]   # roll, pitch, yaw (ZYX)
    floor_texture: sand
    turbidity: 0.3
    image_transport: raw
    render_process: false   # in-process renderer, the frame rendered while the controllers compute (a child process, true, gives the same images; slower on 2 cores)
    camera_width: 320
    camera_height: 240
    camera_hfov_deg: 55.0
    r_C: [0.5, 0.0, 0.5]
    q_star: [0.0, 1.9901, 0.0]
    imu_gyro_noise_std: 0.0005
    imu_gyro_bias: [0.0002, -0.0001, 0.0001]
    imu_attitude_noise_std: 0.0005
    dvl_noise_std: 0.003
    dvl_latency_s: 0.0
    dvl_dropout_prob: 0.02
    thruster_max_N: 98.0
    thruster_time_constant_s: 0.1
    sensor_qos: reliable
    mass: 160.0   # true model = full Table 1
    r_G: [0.0, 0.0, 0.15]
    J: [88.0, 5.0, 10.0, 5.0, 110.0, 8.0, 10.0, 8.0, 70.0]
    M_A11: [20.0, 5.0, 10.0, 5.0, 320.0, 12.0, 10.0, 12.0, 320.0]
    M_A12: [1.0, 10.0, 4.0, 10.0, 1.0, 3.0, 4.0, 3.0, 0.5]
    D_Vl: [1.0, 1.2, 1.4]
    D_Vq: [30.0, 1700.0, 2550.0]
    D_Omega_l: [0.3, 0.2, 0.4]
    D_Omega_q: [3.0, 2.0, 4.0]
    buoyancy_ratio: 1.047
line_detector:
  ros__parameters:
    sensor_qos: reliable
    command_durability: transient_local   # lockstep: a first message lost to a late DDS match would change the run
outer_loop:
  ros__parameters:
    controller: proposed
    k_u: 0.5
    k_omega: 1.0
    K1: [2.65, 0.3]
    K2: [0.4573, 1.5]   # differs from Sec. 5.2 ([0.9, 1.5]): see 2. above
    q_star: [0.0, 1.9901, 0.0]
    v_r: 0.15
    r_C: [0.5, 0.0, 0.5]
    mu_epsilon: 0.05
    mu_n: 5
    pipeline_direction: 1
    use_mu: true
    R_body_from_optical: [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    rate_hz: 50.0
    feature_timeout_s: 1.0
    imu_timeout_s: 0.5
    sync_with_camera: true
    feature_latency_s: 0.05   # = simulator camera_latency_s: borders used 50 ms after their image, propagated with the gyro
    borders_wait_s: 2.0   # lockstep on a loaded machine: wait longer for announced borders
    max_waiting_ticks: 10   # lockstep: later ticks wait in order behind it (the borders come from the detector, the IMU samples from the simulator)
    rb_k: 0.3
    rb_mu: 1.6666666666666667
    rb_beta: 1.0
    rb_pipe_radius: 0.1
    frame_id: base_link
    sensor_qos: reliable
    command_durability: transient_local   # lockstep: a first message lost to a late DDS match would change the run
inner_loop:
  ros__parameters:
    trigger: imu   # tick on the IMU grid with the previous tick's references (one 20 ms period old): the loops side by side, as on a vehicle
    K_V: [145.4, 418.5, 480.0]
    K_Omega: [96.9, 124.7, 70.0]
    K_iV: [145.4, 418.5, 480.0]   # differs from Sec. 5.2 (0.1 K_V): see 1. above
    K_iOmega: [96.9, 124.7, 70.0]   # differs from Sec. 5.2 (0.1 K_Omega): see 1. above
    r_C: [0.5, 0.0, 0.5]
    roll_actuated: false
    mass: 160.0
    r_G: [0.0, 0.0, 0.15]
    J: [88.0, 0.0, 0.0, 0.0, 110.0, 0.0, 0.0, 0.0, 70.0]
    M_A11: [20.0, 0.0, 0.0, 0.0, 320.0, 0.0, 0.0, 0.0, 320.0]
    M_A12: [0.0, -24.0, 0.0, 24.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    D_Vl: [0.0, 0.0, 0.0]
    D_Vq: [0.0, 0.0, 0.0]
    D_Omega_l: [0.0, 0.0, 0.0]
    D_Omega_q: [0.0, 0.0, 0.0]
    buoyancy_ratio: 1.047
    F_max: [196.0, 98.0, 196.0]
    Gamma_max: [0.0, 68.6, 78.4]
    rate_hz: 50.0
    ref_timeout_s: 0.5
    dvl_timeout_s: 1.0
    imu_timeout_s: 0.5
    imu_match_timeout_s: 2.0   # lockstep on a loaded machine: a tick waits this long for the previous tick's references
    max_dt_s: 0.1
    frame_id: base_link
    sensor_qos: reliable
    command_durability: transient_local   # lockstep: a first message lost to a late DDS match would change the run
