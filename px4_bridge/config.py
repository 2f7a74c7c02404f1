"""The bridge's configuration section (``bridge:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded


@dataclass(frozen=True)
class BridgeConfig:
    # udpin://HOST:PORT (listen), udpout://HOST:PORT (send), udp://LOCAL_PORT@HOST:PORT (bind a fixed
    # local port and send to HOST:PORT), serial:///dev/ttyS1:921600, tcp://HOST:PORT.
    # PX4 SITL's API link is `mavlink start -u 14580 -o 14540`: PX4 listens on 14580 and sends to
    # 14540, so the companion binds 14540 (where PX4 sends before it has heard anyone) and talks to 14580.
    url: str = "udp://14540@127.0.0.1:14580"
    system_id: int = bounded(1, 1, 255)
    component_id: int = bounded(191, 1, 255)  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = bounded(1, 1, 255)
    target_component: int = bounded(1, 0, 255)
    setpoint_rate_hz: float = bounded(100.0, 5.0, 500.0, "Hz")
    heartbeat_rate_hz: float = bounded(1.0, 0.2, 10.0, "Hz")
    command_timeout_s: float = bounded(0.5, 0.05, 10.0, "s")
    command_retries: int = bounded(3, 0, 20)
    # requested stream rates (MAV_CMD_SET_MESSAGE_INTERVAL), Hz; 0 leaves the autopilot's default,
    # -1 stops the stream (PX4's "onboard" mode sends ATTITUDE at 100 Hz and GLOBAL_POSITION_INT at
    # 50 Hz, which nothing here reads: half the downlink's packets on a serial link)
    rate_highres_imu_hz: float = bounded(200.0, -1.0, 1000.0, "Hz")
    rate_attitude_quaternion_hz: float = bounded(50.0, -1.0, 500.0, "Hz")
    rate_local_position_ned_hz: float = bounded(50.0, -1.0, 500.0, "Hz")
    rate_odometry_hz: float = bounded(50.0, -1.0, 500.0, "Hz")
    rate_distance_sensor_hz: float = bounded(50.0, -1.0, 500.0, "Hz")
    rate_extended_sys_state_hz: float = bounded(5.0, -1.0, 100.0, "Hz")
    rate_battery_status_hz: float = bounded(1.0, -1.0, 100.0, "Hz")
    rate_attitude_hz: float = bounded(-1.0, -1.0, 500.0, "Hz")
    rate_global_position_int_hz: float = bounded(-1.0, -1.0, 500.0, "Hz")
    # PX4's own estimate (ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ODOMETRY) while the companion
    # flies on its own EKF (estimation.vehicle.source: ekf), replacing the three rates above: -1
    # stops them (nothing reads them then), a low rate keeps PX4's estimate in the flight log
    rate_px4_estimate_own_ekf_hz: float = bounded(-1.0, -1.0, 500.0, "Hz")
    # --- added by the bridge (all optional, defaults shown) ---
    vio_component_id: int = bounded(197, 1, 255)  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    heartbeat_timeout_s: float = bounded(3.0, 0.5, 30.0, "s")  # autopilot lost after this silence
    command_in_progress_timeout_s: float = bounded(5.0, 0.1, 120.0, "s")  # after MAV_RESULT_IN_PROGRESS
    stream_retry_s: float = bounded(5.0, 0.5, 120.0, "s")  # re-request a stream whose request timed out
    offboard_warmup_s: float = bounded(1.5, 1.0, 10.0, "s")  # setpoint streaming before OFFBOARD (PX4: >1 s)
    time_offset_window_s: float = bounded(10.0, 0.5, 600.0, "s")  # running-minimum window of the offset
    time_reboot_backstep_s: float = bounded(0.5, 0.01, 60.0, "s")  # boot time going back this far = reboot
    # two-way TIMESYNC requests (0 = off); 10 Hz as MAVROS: the answers also tell the uplink's health
    timesync_rate_hz: float = bounded(10.0, 0.0, 50.0, "Hz")
    tcp_reconnect_s: float = bounded(1.0, 0.05, 60.0, "s")
    service_rate_hz: float = bounded(20.0, 1.0, 200.0, "Hz")  # Bridge: command retries / stream requests
    # MAVLink 2 signing (px4_bridge/signing.py): the 0600 key file shared with the autopilot; "" = off.
    # require_signed: with a key, drop unsigned packets from the autopilot (PX4's exceptions pass).
    signing_key_file: str = ""
    require_signed: bool = True
