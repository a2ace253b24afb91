# Scenario 'pool' of sim_loop.sh: Sec. 5.2 pool experiment: pipe in view, offset laterally (0.3 m), in height (+0.2 m) and yaw (15 deg).
# Controllers: config/experiment.yaml (Sec. 5.2 gains with integral action, v_r = 0.15,
# r_C = [0.5, 0, 0.5], controller model = diagonal Table 1 without damping, roll
# unactuated); simulator: true model = full Table 1, camera 7 Hz rendered.
# Initial camera centre p_C = [0.0, 0.3, -1.2063] (d* = 1.0063 m above the pipe axis);
# initial_position is that of B: p = p_C - R r_C.
# ./sim_loop.sh --scenario pool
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
    duration_s: 90.0
    seed: 1
    current_v_f: [0.0, 0.0, 0.0]   # world NED [m/s]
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
    K2: [0.9, 1.5]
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
    K_iV: [14.54, 41.85, 48.0]
    K_iOmega: [9.69, 12.47, 7.0]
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
