# deckland PX4 emulator defaults: the paper's vehicle (1.0 kg, thrust-to-weight 1.85), PX4 SITL's
# ports and home, sensor models. A file given with --config is merged over this one.
vehicle:
  model: F450
  mass_kg: 1.0
  thrust_to_weight: 1.85
  gear_height_m: 0.22     # landing feet below the centre of mass (and the rangefinder)
  physics_rate_hz: 200    # every lockstep rate divides it (IMU 200, control 100, plan 50, camera 20 Hz);
                          # the check flight and the landings hold as at 400 (benchmarks/lockstep.md)
sensors:
  imu_rate_hz: 200
  vio_rate_hz: 40
  vio_latency_s: 0.03
link:
  api_port: 14540
  gcs_port: 14550
params:
  COM_OF_LOSS_T: 1.0
  COM_OBL_RC_ACT: 4        # offboard loss -> Land (no RC on this vehicle)
  COM_FAIL_ACT_T: 5.0
  COM_DISARM_LAND: 2.0
  COM_RCL_EXCEPT: 4        # bit 2: ignore RC loss in offboard
  MPC_THR_HOVER: 0.54      # thrust-to-weight 1.85 with thrust linear in the command
