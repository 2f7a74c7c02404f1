"""Run every benchmark script in turn (``make bench``); each rewrites its own benchmarks/*.md.

Run: ``.venv/bin/python -m tools.bench_all [--skip NAME ...]``. The scripts run one after another in
child processes (a benchmark must not share a CPU with another), each with its own arguments'
defaults; a failing one is reported and the rest still run, and the exit code is 1 when any failed.
The campaigns (tools.fault_campaign, tools.latency_campaign, ``deckland campaign``) and the
evaluations (tools.eval_vision, tools.eval_platform_ekf) take minutes to an hour and are run on
their own.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

BENCHMARKS = (
    "bench_bridge",
    "bench_signing",
    "bench_dynamics",
    "bench_emulator",
    "bench_estimation",
    "bench_control",
    "bench_planning",
    "bench_vision",
    "bench_replay",
    "bench_control_cycle",
    "bench_lockstep",
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--skip", nargs="*", default=[], choices=BENCHMARKS, metavar="NAME")
    args = parser.parse_args(argv)
    failed: list[str] = []
    for name in BENCHMARKS:
        if name in args.skip:
            continue
        print(f"== tools.{name}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run([sys.executable, "-m", f"tools.{name}"]).returncode
        print(f"== tools.{name}: exit {rc}, {time.perf_counter() - t0:.0f} s", flush=True)
        if rc != 0:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
