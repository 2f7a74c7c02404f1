"""State estimation (paper Sec. II-A and II-C); pure and synchronous, time passed in.

- ``vehicle_ekf.VehicleEkf``: IMU-driven error-state EKF corrected by the late visual-inertial pose
  (buffer and replay) and, before the first pose, by the rangefinder; ``state(t_s)``, ``health(t_s)``.
- ``px4_estimate.Px4EstimateSource``: PX4's own estimate behind the same ``state`` / ``health``.
- ``platform_ekf.PlatformEkf``: the platform from world-frame tag detections, the paper's
  non-holonomic model or constant turn rate, optionally as two IMM modes; ``update(det)``,
  ``predict(t_s)``, ``predict_many(times_s)``, ``estimate(t_s)``, ``lost(t_s)``.
- ``health.EstimatorHealth``: the named flags (False = healthy).
"""
