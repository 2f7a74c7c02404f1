# The paper's real run (Fig. 9): a straight line at 1.2 m/s; the platform leaves the camera's view
# during the descent, so the last metres are flown on the platform model's prediction alone.
seed: 9
time_limit_s: 120
area_m: {x: [-30, 30], y: [-30, 30]}
vehicle: {start_xy_m: [0, 0], start_yaw_deg: 0}
platform:
  path: straight
  speed_m_s: 1.2
  start_xy_m: [-10, 4]
  heading_deg: 0
camera: {frame_loss: 0.2}
wind: {mean_m_s: 0.0, gust_m_s: 0.0}
