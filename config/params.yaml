# ROS 2 parameters of the vla_biped node graph (rcl params-file format).
#   ros2 launch vla_biped walk.launch.py                 (uses this file)
#   ros2 run vla_biped plant --ros-args --params-file config/params.yaml
#   biped walk                                           (the embedded runtime reads it too)
# Every value here equals the node's declared default; the controller's gains and the
# model-card open choices default to config/model.yaml (see docs/topics.md).
/**:
  ros__parameters:
    use_sim_time: true         # (the plant, the clock's source, and the recorder stay off it)
    config: ''                 # model file ('' = the package's config/model.yaml)
    control_period: 0.0002     # [s] controller period, a multiple of the sampling time (ZOH)
    wait_for: [controller, vision, recorder]  # rclpy start handshake: subscribers to wait for ([none]: none)
    startup_timeout_s: 30.0    # [s] rclpy: start (plant) / subscribe (controller, vision) anyway after this

plant:
  ros__parameters:
    duration_s: 30.0           # [s] simulated time of the run
    command_timeout_s: 1.0     # [s] wall clock to wait for a command at a control instant
    timeout_policy: zero       # zero | hold: torque applied when the command is late
    max_missed_commands: 10    # consecutive timeouts that end the run (controller lost)
    tf_decimation: 50          # /tf every 50 periods (100 Hz)
    contact_decimation: 10     # /contact/* every 10 periods (500 Hz)
    energy_decimation: 500     # /energy every 500 periods (10 Hz: 2.5 ms of Python kinematics each), and at the end
    clock_decimation: 50       # /clock every 50 periods (100 Hz), and before any event / on-change message
    ground_truth_decimation: 50  # /head_pose/ground_truth every 50 periods (100 Hz); 1 for head_source vision

controller:
  ros__parameters:
    case: 4                    # paper case 1-5 (0 = explicit gains kpz and d)
    kpz: -1.0                  # [N/m] Visual Lifting gain Kp_z (-1 = the case's)
    d: -1.0                    # feedforward gain D (-1 = the case's)
    head_source: state         # state (ideal vision: the head point of the state) | vision (/head_pose of each state) | estimate (camera: newest estimate)
    estimate_policy: hold      # head_source estimate: hold the last estimate | predict it with the encoders

vision:
  ros__parameters:
    mode: ideal                # ideal: the true head pose (the paper's assumption) | camera
    pixel_noise_px: 0.5        # camera: pixel noise sigma [px]
    frame_rate_hz: 100.0       # camera: 1 / frame_rate a multiple of the sampling time
    latency_s: 0.02            # camera: image to estimate [s]
    seed: 0                    # camera: seed of the pixel noise
    target: ahead              # camera: ahead (board 3 m ahead) | overhead (ceiling board)
    psi_point: ''              # camera: the head point whose pose the camera sees ('' = the model's)

robot_state_publisher:
  ros__parameters:
    publish_frequency: 100.0   # [Hz] of simulated time, as the plant's /tf

recorder:
  ros__parameters:
    bag_path: ''               # '' = vla_biped_<date>-<time> in the current directory
    compression: zstd          # per MCAP chunk: zstd | lz4 | none
    chunk_size: 1048576        # [bytes] a SIGKILL loses at most one chunk
    flush_interval_s: 1.0      # [s] simulated: end a chunk at least this often
    derive_tf: auto            # rclpy: derive /tf, /tf_static, /robot_description where tf2_msgs is missing (auto | true | false)
    tf_decimation: 50          # derived /tf: as the plant's tf_decimation
    publish_frequency: 100.0   # derived /tf: as robot_state_publisher's publish_frequency
    metadata: ['vla_biped.source=rclpy']  # rclpy: extra bag custom_data, 'key=value'
    lockstep_batches: true     # rclpy: /joint_states and the command from the plant's and controller's batches (/vla_biped/batch/...); false: read them directly (another graph's writers)
