"""Time the bridge's MAVLink decode and encode per message; writes benchmarks/bridge.md.

Run: ``.venv/bin/python -m tools.bench_bridge``. Decoding is measured one datagram per call (as
UDP delivers PX4 telemetry) through ``MavlinkCodec.decode`` (framing, CRC, conversion to the
typed messages, clock offset); encoding through the codec's encoders. The last line estimates the
CPU share of the whole telemetry load at the rates BridgeConfig requests.
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.messages import RateSetpoint
from px4_bridge.codec import MavlinkCodec, px4_custom_mode
from px4_bridge.config import BridgeConfig

N = 4000
REPEATS = 9
NAN21 = [math.nan] * 21


def _telemetry() -> dict[str, Callable[[mavlink.MAVLink, int], bytes]]:
    def odom(m: mavlink.MAVLink, k: int) -> bytes:
        cov = list(NAN21)
        cov[0] = 0.01
        return m.odometry_encode(k * 20000, 1, 12, 1.0, 2.0, -3.0, (1, 0, 0, 0), 0.5, 0, 0, 0, 0, 0, cov, NAN21).pack(m)

    return {
        "HEARTBEAT": lambda m, k: m.heartbeat_encode(2, 12, 129, px4_custom_mode(6), 4).pack(m),
        "HIGHRES_IMU": lambda m, k: m.highres_imu_encode(
            k * 5000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0x3F
        ).pack(m),
        "ATTITUDE_QUATERNION": lambda m, k: m.attitude_quaternion_encode(
            k * 20, 1, 0, 0, 0, 0.1, 0.2, 0.3
        ).pack(m),
        "LOCAL_POSITION_NED": lambda m, k: m.local_position_ned_encode(k * 20, 1, 2, -3, 0.1, 0.2, 0.3).pack(m),
        "ODOMETRY": odom,
        "DISTANCE_SENSOR": lambda m, k: m.distance_sensor_encode(
            k * 20, 20, 1400, 345, 0, 0, 25, 0, signal_quality=90
        ).pack(m),
        "EXTENDED_SYS_STATE": lambda m, k: m.extended_sys_state_encode(0, 2).pack(m),
        "SYS_STATUS": lambda m, k: m.sys_status_encode(1, 1, 1, 0, 12150, 300, 60, 0, 0, 0, 0, 0, 0).pack(m),
        "BATTERY_STATUS": lambda m, k: m.battery_status_encode(
            0, 0, 0, 2500, [4100] * 3 + [65535] * 7, 1200, 0, 0, 70
        ).pack(m),
        "STATUSTEXT": lambda m, k: m.statustext_encode(6, b"Takeoff detected").pack(m),
        "COMMAND_ACK": lambda m, k: m.command_ack_encode(400, 0).pack(m),
    }


def _best_us(fn: Callable[[], None], n: int) -> tuple[float, float]:
    """(best, median) microseconds per item over REPEATS runs of n items."""
    per = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        fn()
        per.append((time.perf_counter() - t0) / n * 1e6)
    return min(per), float(np.median(per))


def main() -> int:
    cfg = BridgeConfig()
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rows: list[tuple[str, str, float, float]] = []
    decode_best: dict[str, float] = {}
    for name, make in _telemetry().items():
        packets = [make(ap, k) for k in range(N)]
        codec = MavlinkCodec(1, 191, datagrams=True)

        def run(packets: list[bytes] = packets, codec: MavlinkCodec = codec) -> None:
            t = 0.0
            for p in packets:
                t += 0.001
                codec.decode(p, t)

        best, med = _best_us(run, N)
        assert codec.stats["packets_ok"] == N * REPEATS, (name, codec.stats)
        decode_best[name] = best
        rows.append(("decode", name, best, med))

    codec = MavlinkCodec(1, 191)
    sp = RateSetpoint(1.0, np.array([0.1, 0.2, 0.3]), 0.5)
    encoders: dict[str, Callable[[], object]] = {
        "SET_ATTITUDE_TARGET": lambda: codec.encode_rate_setpoint(sp, 1, 1),
        "HEARTBEAT": lambda: codec.encode_heartbeat(),
        "COMMAND_LONG": lambda: codec.encode_command_long(400, (1, 0, 0, 0, 0, 0, 0), 1, 1),
        "SET_MESSAGE_INTERVAL": lambda: codec.encode_set_message_interval(105, 200.0, 1, 1),
        "STATUSTEXT (120 chars, 3 chunks)": lambda: codec.encode_statustext(6, "x" * 120, 1),
    }
    for name, fn in encoders.items():

        def run_enc(fn: Callable[[], object] = fn) -> None:
            for _ in range(N):
                fn()

        best, med = _best_us(run_enc, N)
        rows.append(("encode", name, best, med))

    # telemetry at the configured rates plus HEARTBEAT/SYS_STATUS at 1 Hz, and 100 Hz setpoints
    load = {
        "HIGHRES_IMU": cfg.rate_highres_imu_hz,
        "ATTITUDE_QUATERNION": cfg.rate_attitude_quaternion_hz,
        "LOCAL_POSITION_NED": cfg.rate_local_position_ned_hz,
        "ODOMETRY": cfg.rate_odometry_hz * 2,  # PX4's and the VIO's
        "DISTANCE_SENSOR": cfg.rate_distance_sensor_hz,
        "EXTENDED_SYS_STATE": cfg.rate_extended_sys_state_hz,
        "BATTERY_STATUS": cfg.rate_battery_status_hz,
        "HEARTBEAT": 1.0,
        "SYS_STATUS": 1.0,
    }
    enc_sp = next(r[2] for r in rows if r[1] == "SET_ATTITUDE_TARGET")
    us_per_s = sum(decode_best[k] * hz for k, hz in load.items()) + enc_sp * cfg.setpoint_rate_hz
    msgs_per_s = sum(load.values())

    lines = [
        "# Bridge benchmark: MAVLink decode / encode",
        "",
        f"Command: `.venv/bin/python -m tools.bench_bridge`; {N} messages x {REPEATS} runs each.",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}; load average {os.getloadavg()[0]:.1f} "
        f"(the machine is shared: other work inflates the times); "
        f"date {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}.",
        "Decode = `MavlinkCodec.decode` on one datagram (framing, CRC, typed message, clock offset).",
        "",
        "| direction | message | best us/msg | median us/msg |",
        "|---|---|---:|---:|",
    ]
    lines += [f"| {d} | {name} | {best:.1f} | {med:.1f} |" for d, name, best, med in rows]
    lines += [
        "",
        f"Telemetry load at the configured rates: {msgs_per_s:.0f} messages/s decoded plus "
        f"{cfg.setpoint_rate_hz:.0f} setpoints/s encoded = {us_per_s / 1e4:.2f} % of one core.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).resolve().parent.parent / "benchmarks" / "bridge.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
