"""A fixed CPU workload that says how fast this machine runs the kind of code the lockstep runs.

The benchmarks run on shared virtual machines whose speed differs from one session to the next
(the same commit's default landing took 2.0 s on one and 10.9 s on another). ``reference_s`` times
a fixed mix (plain-float arithmetic in a Python loop, the way the emulator's and the filters'
per-step code is written, and a 15x15 matrix product chain, the vehicle EKF's covariance step);
a table that prints it beside its timings can be compared with one made on another machine.
"""

from __future__ import annotations

import math
import time

import numpy as np

REPEAT = 5


def _workload() -> float:
    s = 0.0
    x, y, z = 0.1, 0.2, 0.3
    for i in range(200_000):
        x, y, z = y * 0.5 + z * 0.25, z * 0.5 - x * 0.125, math.sqrt(x * x + y * y + 1.0) + i * 1e-9
        s += x - y + z
    f = np.eye(15) + 0.001 * np.ones((15, 15))
    p = np.eye(15)
    for _ in range(5_000):
        p = f @ p @ f.T
        p *= 0.5
    return s + float(p[0, 0])


def reference_s(repeat: int = REPEAT) -> float:
    """Best of ``repeat`` timings of the fixed workload, in seconds (lower is a faster machine)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        _workload()
        best = min(best, time.perf_counter() - t0)
    return best


if __name__ == "__main__":
    print(f"reference workload: {reference_s():.3f} s")
