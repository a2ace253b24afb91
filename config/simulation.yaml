# Defaults = the simulations of Sec. 5.1 (Table 1 and the gains listed there).
# ros2 run pipeline_servo <node> --ros-args --params-file config/simulation.yaml
# Matrices are flat lists, row-major (9 numbers); a diagonal gain is the list of its diagonal.
line_detector:
  ros__parameters:
    opencv_threads: 1             # OpenCV parallel-loop threads in this process (1: small images, small computer)
    # The detector thresholds are parameters too, under the names of
    # vision.detector.DetectorParams (defaults, ranges and meaning there; the node declares
    # them all with those descriptors). Override any of them here, e.g.
    #   min_confidence: 0.5
    use_compressed: false         # true: /camera/image_raw/compressed
    publish_debug_image: false    # /pipeline/debug_image, borders in red
    R_body_from_optical: [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # optical -> B, row-major
    sensor_qos: best_effort       # image and camera_info: best_effort | reliable
    command_durability: volatile  # borders, references, wrench: volatile | transient_local (late subscriptions get the last 10)
outer_loop:
  ros__parameters:
    controller: proposed          # proposed | rives_borrelly
    k_u: 6.0                      # Eq. (14a)
    k_omega: 0.5                  # Eq. (14a)
    K1: [41.36, 3.31]             # Eq. (15), diag
    K2: [3.8, 5.0]                # Eq. (15), diag
    q_star: [0.0, 1.9901, 0.0]    # 1 m above a 0.2 m pipe
    v_r: 1.0                      # [m/s]
    r_C: [0.0, 0.0, 0.0]          # [m], camera offset in B
    mu_epsilon: 0.05              # Eq. (22)
    mu_n: 5                       # Eq. (22)
    pipeline_direction: 1
    use_mu: true                  # Eq. (22); false = Eq. (14b)
    R_body_from_optical: [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # optical -> B, row-major
    rate_hz: 50.0                 # IMU-triggered control ticks [Hz]
    feature_timeout_s: 1.0        # no valid borders this long -> stop and hold [s]
    imu_timeout_s: 0.5            # no IMU this long -> zero references [s]
    sync_with_camera: true        # a tick waits for the borders of an announced image
    borders_wait_s: 0.1           # at most this long (wall clock) [s]
    max_waiting_ticks: 1          # ticks that may wait in order for announced borders (a newer one serves the oldest)
    feature_latency_s: 0.0        # borders used from stamp + this on (0: when they arrive) [s]
    record_csv: ""                # the ticks' record, written at shutdown ('' = none)
    rb_k: 0.3                     # Rives-Borrelly comparison controller (Sec. 5.1)
    rb_mu: 1.6666666666666667     # 5/3
    rb_beta: 1.0
    rb_pipe_radius: 0.1           # [m], depth of the desired pose
    frame_id: base_link
    sensor_qos: best_effort       # /imu/data, /camera/camera_info: best_effort | reliable
    command_durability: volatile  # borders, references, wrench: volatile | transient_local (late subscriptions get the last 10)
inner_loop:
  ros__parameters:
    K_V: [330.8, 922.1, 960.0]    # Eq. (24)
    K_Omega: [351.8, 438.7, 280.0]
    K_iV: [0.0, 0.0, 0.0]
    K_iOmega: [0.0, 0.0, 0.0]
    r_C: [0.0, 0.0, 0.0]
    roll_actuated: true
    # Controller model = Table 1 (exact model, Sec. 5.1)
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
    command_durability: volatile  # borders, references, wrench: volatile | transient_local (late subscriptions get the last 10)
simulator:
  ros__parameters:
    opencv_threads: 1             # OpenCV parallel-loop threads in this process (1: small images, small computer)
    r_C: [0.0, 0.0, 0.0]          # [m], camera offset in B (as the controllers')
    q_star: [0.0, 1.9901, 0.0]    # for the recorded height error
    # True model = Table 1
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
