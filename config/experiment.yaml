# The pool experiment of Sec. 5.2 (Girona 500): gains, v_r, r_C, and the controller model
# "Table 1 without off-diagonal elements, damping neglected".
line_detector:
  ros__parameters:
    # The detector thresholds are parameters too, under the names of
    # vision.detector.DetectorParams (defaults, ranges and meaning there; the node declares
    # them all with those descriptors). Override any of them here, e.g.
    #   min_confidence: 0.5
    use_compressed: false         # true: /camera/image_raw/compressed
    publish_debug_image: false    # /pipeline/debug_image, borders in red
    R_body_from_optical: [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # optical -> B, row-major
    sensor_qos: best_effort       # image and camera_info: best_effort | reliable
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
    use_mu: true                  # Eq. (22); false = Eq. (14b)
    R_body_from_optical: [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # optical -> B, row-major
    rate_hz: 50.0                 # IMU-triggered control ticks [Hz]
    feature_timeout_s: 1.0        # no valid borders this long -> stop and hold [s]
    imu_timeout_s: 0.5            # no IMU this long -> zero references [s]
    sync_with_camera: true        # a tick waits for the borders of an announced image
    borders_wait_s: 0.1           # at most this long (wall clock) [s]
    feature_latency_s: 0.0        # borders used from stamp + this on (0: when they arrive) [s]
    record_csv: ""                # the ticks' record, written at shutdown ('' = none)
    rb_k: 0.3                     # Rives-Borrelly comparison controller (Sec. 5.1)
    rb_mu: 1.6666666666666667     # 5/3
    rb_beta: 1.0
    rb_pipe_radius: 0.1           # [m], depth of the desired pose
    frame_id: base_link
    sensor_qos: best_effort       # /imu/data, /camera/camera_info: best_effort | reliable
inner_loop:
  ros__parameters:
    K_V: [145.4, 418.5, 480.0]
    K_Omega: [96.9, 124.7, 70.0]
    K_iV: [14.54, 41.85, 48.0]      # 0.1 K_V
    K_iOmega: [9.69, 12.47, 7.0]    # 0.1 K_Omega
    r_C: [0.5, 0.0, 0.5]
    roll_actuated: false            # Girona 500: Gamma_c1 = 0
    mass: 160.0
    r_G: [0.0, 0.0, 0.15]
    J: [88.0, 0.0, 0.0, 0.0, 110.0, 0.0, 0.0, 0.0, 70.0]
    M_A11: [20.0, 0.0, 0.0, 0.0, 320.0, 0.0, 0.0, 0.0, 320.0]
    # D = m (r_G)x + M_A12^T = 0: the off-diagonal block of M_T is neglected too
    M_A12: [0.0, -24.0, 0.0, 24.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    D_Vl: [0.0, 0.0, 0.0]
    D_Vq: [0.0, 0.0, 0.0]
    D_Omega_l: [0.0, 0.0, 0.0]
    D_Omega_q: [0.0, 0.0, 0.0]
    buoyancy_ratio: 1.047
    F_max: [196.0, 98.0, 196.0]   # [N] Girona 500: 2x98 N surge, 98 N sway, 2x98 N heave
    Gamma_max: [0.0, 68.6, 78.4]  # [N m] no roll authority; 2x98 N at 0.35 m, at 0.4 m
    rate_hz: 50.0                 # watchdog (hold wrench) rate [Hz]
    ref_timeout_s: 0.5            # no references this long -> hold wrench [s]
    dvl_timeout_s: 1.0            # no DVL this long -> hold without velocity feedback [s]
    imu_timeout_s: 0.5            # no IMU this long -> zero wrench [s]
    imu_match_timeout_s: 0.2      # a reference waits this long for its IMU sample (wall) [s]
    trigger: reference            # tick on references (reference) or on the IMU grid with the previous tick's references (imu)
    max_dt_s: 0.1                 # largest integrator step [s]
    frame_id: base_link
    sensor_qos: best_effort       # /imu/data, /dvl/twist: best_effort | reliable
simulator:
  ros__parameters:
    # The vehicle simulated for the pool experiment: true model = full Table 1 (the controller
    # above uses its diagonal without damping), camera at r_C, 7 Hz, Girona 500 thrusters.
    camera_rate_hz: 7.0
    r_C: [0.5, 0.0, 0.5]
    q_star: [0.0, 1.9901, 0.0]
    thruster_max_N: 98.0
    mass: 160.0
    r_G: [0.0, 0.0, 0.15]
    J: [88.0, 5.0, 10.0, 5.0, 110.0, 8.0, 10.0, 8.0, 70.0]
    M_A11: [20.0, 5.0, 10.0, 5.0, 320.0, 12.0, 10.0, 12.0, 320.0]
    M_A12: [1.0, 10.0, 4.0, 10.0, 1.0, 3.0, 4.0, 3.0, 0.5]
    D_Vl: [1.0, 1.2, 1.4]
    D_Vq: [30.0, 1700.0, 2550.0]
    D_Omega_l: [0.3, 0.2, 0.4]
    D_Omega_q: [3.0, 2.0, 4.0]
    buoyancy_ratio: 1.047
