"""A short history of the vehicle's pose, to place a detection with the pose at its capture time.

Frames are captured tens of milliseconds before their detection arrives; the tag's world position
must use the vehicle's pose at the capture time, not the current one (the paper's body-to-world
step). Poses are kept at the control rate and interpolated (linear in position, normalised linear in
the quaternion, which is accurate for the few degrees between samples).
"""

from __future__ import annotations

from collections import deque

import numpy as np


class PoseHistory:
    def __init__(self, span_s: float = 2.0) -> None:
        self.span_s = span_s
        self._t: deque[float] = deque()
        self._p: deque[np.ndarray] = deque()
        self._q: deque[np.ndarray] = deque()

    def add(self, t_s: float, p_m: np.ndarray, q_wxyz: np.ndarray) -> None:
        if self._t and t_s <= self._t[-1]:
            return
        self._t.append(t_s)
        self._p.append(np.asarray(p_m, dtype=float).copy())
        self._q.append(np.asarray(q_wxyz, dtype=float).copy())
        while self._t and self._t[0] < t_s - self.span_s:
            self._t.popleft()
            self._p.popleft()
            self._q.popleft()

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Pose at ``t_s``, or None when ``t_s`` is outside the kept span (by more than 50 ms)."""
        if not self._t or t_s < self._t[0] - 0.05 or t_s > self._t[-1] + 0.05:
            return None
        ts = self._t
        if t_s <= ts[0]:
            return self._p[0], self._q[0]
        if t_s >= ts[-1]:
            return self._p[-1], self._q[-1]
        lo, hi = 0, len(ts) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if ts[mid] <= t_s:
                lo = mid
            else:
                hi = mid
        w = (t_s - ts[lo]) / (ts[hi] - ts[lo])
        p = (1.0 - w) * self._p[lo] + w * self._p[hi]
        q0, q1 = self._q[lo], self._q[hi]
        if float(np.dot(q0, q1)) < 0.0:
            q1 = -q1
        q = (1.0 - w) * q0 + w * q1
        return p, q / np.linalg.norm(q)
