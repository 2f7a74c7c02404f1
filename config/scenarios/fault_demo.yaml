# The paper's Fig. 9 run with faults injected (sitl/faults.py lists every kind and its keys): the camera
# goes black for 2 s while tracking, the rangefinder throws short spikes during the descent, and a
# gust pushes the vehicle sideways. Times are simulated seconds from the start.
seed: 9
time_limit_s: 60
area_m: {x: [-30, 30], y: [-30, 30]}
vehicle: {start_xy_m: [0, 0], start_yaw_deg: 0}
platform:
  path: straight
  speed_m_s: 1.2
  start_xy_m: [-10, 4]
  heading_deg: 0
camera: {frame_loss: 0.2}
wind: {mean_m_s: 0.0, gust_m_s: 0.0}
faults:
  camera_black: {t_s: 10.0, duration_s: 2.0}
  range_spike: {t_s: 14.0, duration_s: 6.0, probability: 0.1, distance_m: [0.2, 0.8]}
  gust: {t_s: 12.0, duration_s: 3.0, velocity_m_s: [0.0, 3.0, 0.0], rise_s: 1.0}
