"""What MAVLink 2 signing costs; writes benchmarks/signing.md.

Run: ``.venv/bin/python -m tools.bench_signing``. Measured per packet, best of ``REPEATS``: the
bridge's encoding of SET_ATTITUDE_TARGET and its decoding of HIGHRES_IMU (framing, CRC, the
signature and timestamp checks, conversion), unsigned and signed; and one second of the
companion's link against the emulator (the emulator stepped at 400 Hz, the link at 100 Hz, every
byte passed both ways), unsigned and signed, as wall time per simulated second.
"""

from __future__ import annotations

import datetime
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from companion.messages import RateSetpoint
from px4_bridge.codec import MavlinkCodec
from px4_bridge.config import BridgeConfig
from px4_bridge.link import AutopilotLink
from px4_bridge.signing import SigningKeyStore
from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.scenario import load_scenario

N = 4000
REPEATS = 7
LINK_REPEATS = 5
KEY = bytes(range(1, 33))


def best_us(fn: Callable[[], None], n: int) -> float:
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) / n * 1e6


def codec_pair(signed: bool) -> tuple[MavlinkCodec, MavlinkCodec]:
    companion = MavlinkCodec(1, 191, datagrams=True)
    px4 = MavlinkCodec(1, 1, datagrams=True)
    if signed:
        companion.enable_signing(KEY, 1_000_000)
        px4.enable_signing(KEY, 1_000_000)
    return companion, px4


def encode_us(signed: bool) -> float:
    companion, _ = codec_pair(signed)
    sp = RateSetpoint(t_s=1.0, rates_rad_s=np.array([0.1, -0.2, 0.05]), thrust_norm=0.55)

    def run() -> None:
        for _ in range(N):
            companion.encode_rate_setpoint(sp, 1, 1)

    return best_us(run, N)


def decode_us(signed: bool) -> float:
    pkts_per_repeat = []
    for _ in range(REPEATS):
        _, px4 = codec_pair(signed)
        m = px4.mav
        pkts_per_repeat.append([px4._pack(m.highres_imu_encode(k * 5000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03,
                                                               0, 0, 0, 0, 0, 0, 0, 0x3F, 0)) for k in range(N)])
    times = []
    for pkts in pkts_per_repeat:
        companion, _ = codec_pair(signed)  # fresh stream state: every packet is new
        t0 = time.perf_counter()
        for k, pkt in enumerate(pkts):
            companion.decode(pkt, k * 0.005)
        times.append(time.perf_counter() - t0)
        assert companion.stats["packets_ok"] == N, companion.stats
    return min(times) / N * 1e6


def link_s_per_sim_s(key: str, seconds: float = 2.0) -> tuple[float, int]:
    sitl = load_sitl_config(overrides={"signing": {"key_file": key}})
    em = Px4Emulator(sitl, load_scenario("default"), np.random.default_rng(1))
    link = AutopilotLink(BridgeConfig(signing_key_file=key, target_component=1), datagrams=True)
    dt = 1.0 / 400.0
    packets = 0
    t0 = time.perf_counter()
    for i in range(int(seconds / dt)):
        em.step(dt)
        for pkt in em.drain("api"):
            packets += 1
            link.receive(pkt, em.t_s)
        if i % 4 == 0:
            link.tick(em.t_s, healthy=True)
            link.send_setpoint(RateSetpoint(t_s=em.t_s, rates_rad_s=np.zeros(3), thrust_norm=0.0))
        for pkt in link.drain():
            packets += 1
            em.receive(pkt, em.t_s, "api")
    wall = time.perf_counter() - t0
    if key:
        assert link.codec.signing is not None and link.stats["signing_bad_signature"] == 0
        assert em.endpoint.stats["signing_rejected"] == 0
    return wall / seconds, packets


def main() -> None:
    rows = []
    enc = (encode_us(False), encode_us(True))
    dec = (decode_us(False), decode_us(True))
    rows.append(("bridge encode SET_ATTITUDE_TARGET", *enc))
    rows.append(("bridge decode HIGHRES_IMU (one datagram)", *dec))
    with tempfile.TemporaryDirectory() as tmp:
        key = str(Path(tmp) / "key")
        SigningKeyStore(key).save(KEY, 1_000_000)
        link_s_per_sim_s("")  # warm-up: the first emulator loads JSBSim and the dialect tables
        off_runs, on_runs = [], []
        for _ in range(LINK_REPEATS):  # interleaved, so that a busy spell hits both alike
            off_runs.append(link_s_per_sim_s("")[0])
            on_runs.append(link_s_per_sim_s(key))
        link_off = min(off_runs)
        link_on = min(r[0] for r in on_runs)
        packets = on_runs[0][1]
    lines = [
        "# MAVLink 2 signing cost",
        "",
        f"Measured by `python -m tools.bench_signing` on {datetime.date.today().isoformat()}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs (shared with other jobs; "
        f"best of {REPEATS} for the per-packet rows, of {LINK_REPEATS} interleaved runs for the link row).",
        "",
        "| what | unsigned | signed | added by signing |",
        "|---|---:|---:|---:|",
    ]
    for name, off, on in rows:
        lines.append(f"| {name}, us/packet | {off:.1f} | {on:.1f} | {on - off:+.1f} |")
    lines.append(f"| emulator + companion link, wall s per simulated s ({packets // 2} packets/s both ways) | "
                 f"{link_off:.3f} | {link_on:.3f} | {link_on - link_off:+.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(__file__).resolve().parents[1] / "benchmarks" / "signing.md"
    out.write_text(text)


if __name__ == "__main__":
    main()
