"""End to end in real time: `deckland sitl` (the PX4 emulator and its rendered camera stream) and
`deckland run` (the companion app reading that stream) as two processes, flying the landing
mission of config/scenarios/paper_fig9.yaml (the platform drives a straight line at 1.2 m/s past
the start; the scenario's 20 % frame loss applies to the stream).

Everything on free ports: the emulator's MAVLink links and its camera (``link.camera_port: 0``,
the port read from the ready line). What is observed comes from outside the app: the app's flight
log (the fused detections, the mission's transitions, the received MAVLink) and the emulator's
stdout (its touchdown lines) and stderr (steps dropped to keep real time, camera counts).

What is asserted is the tracking phase: the stream's frames reach the detector, detections are
fused, the mission goes EXPLORATION -> TRACKING -> LANDING, and the detected tag positions agree
with the platform's true path at the frames' capture times (the emulator-clock stamps mapped with
the bridge's autopilot clock offset: a stamp off by dt would put the tag 1.2 m/s * dt off). The
touchdown (the emulator's line: surface, offset, relative speed, tilt) is printed, not asserted:
on this shared 2-core machine the landing in real time is not reliable. Runs seen while the other
helpers' campaigns loaded it (load 7 to 18): with the default ``mission.max_link_delay_s`` 0.12 s,
4 of 5 ended in PX4 Hold (one stall of either process gives one TIMESYNC round trip over 0.12 s,
kept for the 1 s until the next) and one aborted the descent on "state estimate lost"; with the
0.4 s this test uses, 6 of 7 landed on the pad (offset 0.03 to 0.05 m, 0.47 to 0.75 m/s) and one
aborted the descent (1.07 m off the deck, then "state estimate lost", PX4 Land). The lockstep run
of the same scenario (tests/sitl/test_mission_sim.py) is where the landing is asserted.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.ops.flightlog import EventLogReader, decode_bytes
from sitl.ports import free_udp_port_pair

REPO = Path(__file__).resolve().parents[2]
DECKLAND = (sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())")
SCENARIO = REPO / "config" / "scenarios" / "paper_fig9.yaml"
# the lockstep run of this scenario: first detection 8.2 s, LANDING 14.8 s, touchdown 20.3 s
RUN_LIMIT_S = 40.0
TOUCHDOWN = re.compile(r"touchdown at t = ([\d.]+) s on the (deck|ground)[^,]*, offset ([\d.na]+) m, "
                       r"relative speed (-?[\d.]+) m/s, tilt ([\d.]+) deg")
PLATFORM_START_M = (-10.0, 4.0)  # paper_fig9.yaml: straight along +x (heading 0) at 1.2 m/s
PLATFORM_SPEED_M_S = 1.2


_free_port_pair = free_udp_port_pair


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _autopilot_offset_s(records: list[dict[str, object]]) -> float:
    """companion - emulator clock: the minimum of arrival - time_boot_ms over LOCAL_POSITION_NED."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    best = np.inf
    for r in records:
        if r["k"] != "rx":
            continue
        for m in parser.parse_buffer(decode_bytes(str(r["b"]))) or []:
            if m.get_type() == "LOCAL_POSITION_NED":
                best = min(best, float(r["t"]) - 1e-3 * m.time_boot_ms)  # type: ignore[arg-type]
    return float(best)


@pytest.mark.slow
def test_deckland_run_tracks_the_moving_platform_from_the_stream_in_real_time(tmp_path: Path) -> None:
    api_port, gcs_port = _free_port_pair(40), _free_port_pair(4020)
    sitl_cfg = tmp_path / "sitl.yaml"
    sitl_cfg.write_text(f"link:\n  api_port: {api_port}\n  gcs_port: {gcs_port}\n  camera_port: 0\n")
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OPENCV_LOG_LEVEL": "ERROR"}
    sitl = subprocess.Popen([*DECKLAND, "sitl", "--config", str(sitl_cfg), "--scenario", str(SCENARIO), "--verbose"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    run: subprocess.Popen[str] | None = None
    lines: list[str] = []
    try:
        assert sitl.stdout is not None
        ready = sitl.stdout.readline()
        why = sitl.stderr.read() if sitl.poll() is not None and sitl.stderr else ""
        assert ready.startswith("deckland sitl: ready"), ready + why
        found = re.search(r"camera tcp 127\.0\.0\.1:(\d+) at 20 Hz", ready)
        assert found is not None, ready
        out = sitl.stdout
        reader = threading.Thread(target=lambda: lines.extend(iter(out.readline, "")), daemon=True)
        reader.start()
        cfg = tmp_path / "companion.yaml"
        # a link slower than mission.max_link_delay_s (0.12 s) for 0.5 s hands to PX4 Hold: on this
        # shared machine one process stalls that long now and then, and one TIMESYNC round trip
        # (1 Hz) holds its value for a second (module docstring)
        cfg.write_text(f"camera:\n  source: sitl\n  stream_port: {found.group(1)}\n"
                       "mission:\n  max_link_delay_s: 0.4\n")
        t0 = time.monotonic()
        run = subprocess.Popen(
            [*DECKLAND, "run", "--start", "--config", str(cfg), "--url", f"udp://{api_port}@127.0.0.1:{api_port + 40}",
             "--log", str(tmp_path / "logs"), "--duration", str(RUN_LIMIT_S)],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        # the app ends by itself once the mission has landed and PX4 disarmed, or at --duration
        _, run_err = run.communicate(timeout=RUN_LIMIT_S + 20.0)
        wall_s = time.monotonic() - t0
    finally:
        if run is not None and run.poll() is None:
            run.kill()
            run.wait(timeout=5)
        _stop(sitl)
    sitl_err = sitl.stderr.read() if sitl.stderr else ""
    stopped = re.search(r"stopped at t = ([\d.]+) s after (\d+) steps \((\d+) dropped", sitl_err)
    camera = re.search(r"camera (\{.*\})", sitl_err)
    (run_dir,) = (tmp_path / "logs").iterdir()
    records = list(EventLogReader(run_dir))
    transitions = [(float(r["t"]), str(r["to"]), str(r["why"])) for r in records if r["k"] == "tr"]
    detections = [r for r in records if r["k"] == "det"]
    end = records[-1]
    states = [to for _, to, _ in transitions]
    touchdowns = [m.group(0) for m in (TOUCHDOWN.search(line) for line in lines) if m]
    print(f"wall {wall_s:.1f} s; emulator {stopped.group(0) if stopped else sitl_err[-500:]}; camera "
          f"{camera.group(1) if camera else None}; app {run_err.strip().splitlines()[-1:]}")
    print("transitions", [(round(t - transitions[0][0], 2), to, why) for t, to, why in transitions])
    print("touchdowns", touchdowns)
    assert end["k"] == "end" and end["control_ticks"] > 1000, end
    assert len(touchdowns) == len(lines), lines  # after the ready line: only well-formed touchdown lines
    assert stopped is not None, sitl_err[-2000:]
    # the stream: frames at 20 Hz of emulator time, 20 % lost by the scenario, into the app's detector
    assert int(end["frames"]) > 0.5 * 20.0 * 0.8 * (float(end["t"]) - transitions[0][0]), end
    # the tracking phase
    assert states[:6] == ["idle", "preflight", "takeoff", "exploration", "tracking", "landing"], transitions
    t_track = transitions[4][0]
    assert detections and float(detections[0]["capture_t"]) <= t_track
    assert len(detections) >= 20, len(detections)
    # the detected tag against the platform's true path at each frame's capture time (emulator clock)
    offset_s = _autopilot_offset_s(records)
    errors = []
    for d in detections:
        t_emu = float(d["capture_t"]) - offset_s
        truth = np.array([PLATFORM_START_M[0] + PLATFORM_SPEED_M_S * t_emu, PLATFORM_START_M[1]])
        errors.append(float(np.hypot(*(np.asarray(d["p_world"], float)[:2] - truth))))
    err = np.array(errors)
    print(f"{len(detections)} detections from t_emu {float(detections[0]['capture_t']) - offset_s:.2f} s; "
          f"horizontal error median {np.median(err):.3f} m, 90th percentile {np.percentile(err, 90):.3f} m")
    assert np.median(err) < 0.25 and np.percentile(err, 90) < 0.5
