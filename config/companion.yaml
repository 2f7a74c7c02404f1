# deckland companion defaults. A user file given with --config is merged over this one; every key
# is checked on load (unknown keys, wrong types and out-of-range values stop start-up, exit 2).
bridge:
  url: udp://14540@127.0.0.1:14580   # bind 14540 (PX4 SITL sends there), send to PX4's 14580; fixed: PX4 latches onto the first peer
  setpoint_rate_hz: 100
camera:
  calibration_file: ""               # ROS camera_info YAML; empty = CONTRACTS.md defaults
  source: sitl
  rate_hz: 20
vision:
  detector: tag                      # tag (the paper's Algorithm 1) | apriltag (36h11)
estimation:
  vehicle:
    source: ekf                      # ekf (IMU + visual-inertial pose) | px4 (PX4's own estimate)
  platform:
    model: ctrv                      # nonholonomic (the paper's) | ctrv (turn rate in the state)
    init_detections: 2               # a platform driving past the edge of the view gives two or three
planning:
  rate_hz: 50
  n_candidates: 200
control:
  rate_hz: 100
mission:
  exploration_height_m: 13.0        # a 23.3 m x 14.9 m footprint; the tag 48 px across
  landing_descent_m_s: 1.0          # from the tracking height (3 m) in 3.3 s: between a fast figure-8's lobe changes
log:
  directory: logs
