"""deckland check: the field-test checklist, against the vehicle (or the emulator).

Checks the autopilot link and heartbeat, that it is PX4 and which release, the PX4 parameters this
product needs (each with what it should be and why), the sensor rates over a window, the
companion's estimator fed with them, the battery, MAVLink signing, the camera (size, rate, the tag
held under it), the calibration file and the log disk; then asks the manual items (on a terminal;
``--yes`` confirms them; otherwise they fail as "not confirmed"). Every item is PASS, WARN or FAIL
with its reason. Exit 0 when nothing failed, 1 when something did, 2 on bad config or arguments.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import select
import sys
import time
from pathlib import Path
from typing import TextIO

ANSWER_TIMEOUT_S = 120.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, metavar="FILE", help="companion config merged over the defaults")
    parser.add_argument("--url", default=None, metavar="URL",
                        help="MAVLink URL (default: the config's bridge.url); for `deckland sitl` with its default "
                        "ports: udp://14540@127.0.0.1:14580")
    parser.add_argument("--yes", action="store_true", help="confirm the manual items without asking")
    parser.add_argument("--json", action="store_true", help="one JSON object per item on stdout")
    parser.add_argument("--report", default=None, metavar="FILE",
                        help="write the report as JSON to FILE and as text next to it (.txt)")
    parser.add_argument("--window", type=float, default=3.0, metavar="S", help="measurement window (default 3 s)")
    parser.add_argument("--timeout", type=float, default=5.0, metavar="S",
                        help="wait this long for the autopilot's heartbeat (default 5 s)")
    parser.add_argument("--no-camera", action="store_true", help="skip the camera and tag items")
    parser.add_argument("--mavsdk", action="store_true",
                        help="cross-check the link with MAVSDK afterwards (needs the mavsdk package)")


class LineReader:
    """Lines from a file descriptor with a timeout (a terminal or a pipe), without Python's buffering:
    a buffered readline could swallow the next answer where ``select`` no longer sees it."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._pending = b""

    def readline(self, timeout_s: float) -> str | None:
        """The next line without its newline; None on timeout or end of input."""
        end = time.monotonic() + timeout_s
        while b"\n" not in self._pending:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self.fd], [], [], left)[0]:
                return None
            chunk = os.read(self.fd, 1024)
            if not chunk:
                return None
            self._pending += chunk
        line, _, self._pending = self._pending.partition(b"\n")
        return line.decode("utf-8", "replace")


def manual_answers(keys_questions: list[tuple[str, str]], yes: bool, reader: LineReader | None,
                   stream_out: TextIO = sys.stderr, timeout_s: float = ANSWER_TIMEOUT_S) -> dict[str, bool | None]:
    """key -> True (yes), False (no) or None (not asked / no answer in ``timeout_s``)."""
    if yes:
        return {k: True for k, _ in keys_questions}
    answers: dict[str, bool | None] = {}
    for key, question in keys_questions:
        if reader is None:
            answers[key] = None
            continue
        stream_out.write(f"{question} [y/N] ")
        stream_out.flush()
        line = reader.readline(timeout_s)
        if line is None:
            stream_out.write("\n")
        answers[key] = None if line is None else line.strip().lower() in ("y", "yes")
    return answers


def main(args: argparse.Namespace) -> int:
    from companion.cli import UsageError
    from companion.config import load_companion_config
    from companion.ops import checklist as cl
    from companion.ops import probe
    from px4_bridge.transport import parse_url

    if not 0.5 <= args.window <= 60.0:
        raise UsageError(f"--window {args.window:g}: expected 0.5 .. 60 s")
    if not 0.5 <= args.timeout <= 120.0:
        raise UsageError(f"--timeout {args.timeout:g}: expected 0.5 .. 120 s")
    cfg = load_companion_config(args.config)  # ConfigError -> exit 2 naming the key
    url = args.url or cfg.bridge.url
    parse_url(url)  # UsageError -> exit 2 naming the URL
    exp = cl.Expectations()
    timing = probe.ProbeTiming(connect_timeout_s=args.timeout, window_s=args.window)
    t0 = time.time()
    names = [r.name for r in cl.PARAM_RULES]
    ap = asyncio.run(probe.probe_autopilot(cfg, url, names, timing, exp))
    camera = None if args.no_camera else probe.probe_camera(cfg, timing)
    calibration = probe.probe_calibration(cfg)
    disk = probe.probe_disk(cfg)
    mavsdk_obs = None
    if args.mavsdk:
        from companion.ops.mavsdk_probe import probe_mavsdk

        mavsdk_obs = probe_mavsdk(url, timeout_s=args.timeout)
    questions = list(cl.MANUAL_ITEMS)
    if camera is not None and camera.opened and camera.frames and camera.detections == 0:
        questions.insert(0, (cl.TAG_MANUAL_KEY, cl.TAG_MANUAL_QUESTION))
    interactive = sys.stdin.isatty()  # prompts go to stderr: --json output stays clean
    manual = manual_answers(questions, args.yes, LineReader(sys.stdin.fileno()) if interactive else None)
    obs = cl.Observations(link=ap.link, params=ap.params, streams=ap.streams, estimator=ap.estimator,
                          battery=ap.battery, camera=camera, calibration=calibration, disk=disk, manual=manual,
                          mavsdk=mavsdk_obs)
    items = cl.evaluate(obs, cfg, exp)
    if args.json:
        for item in items:
            print(json.dumps(item.to_json(), default=str))
    else:
        sys.stdout.write(cl.format_text(items))
    if args.report:
        path = Path(args.report)
        meta = {"url": url, "config": args.config, "started_unix_s": round(t0, 3),
                "duration_s": round(time.time() - t0, 2)}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(cl.report_json(items, meta))
        text_path = path.with_suffix(".txt") if path.suffix != ".txt" else path.with_name(path.name + ".txt")
        text_path.write_text(cl.format_text(items))
    return cl.exit_code(items)
