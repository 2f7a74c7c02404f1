# The paper's simulated run (Fig. 7): figure-8 at 4.2 m/s.
seed: 7
time_limit_s: 180
area_m: {x: [-30, 30], y: [-30, 30]}
vehicle: {start_xy_m: [0, 0], start_yaw_deg: 0}
platform:
  path: figure8
  speed_m_s: 4.2
  radius_m: 8
  start_xy_m: [15, -10]
  heading_deg: 90
camera: {frame_loss: 0.2}
wind: {mean_m_s: 0.0, gust_m_s: 0.0}
