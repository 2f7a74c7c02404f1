"""Autopilot clock -> companion clock, from receive times alone.

The autopilot stamps its messages with its boot time (``time_boot_ms`` / ``time_usec``). A message
stamped ``t_ap`` and received at ``t_rx`` (companion clock) gives ``t_rx - t_ap = offset + latency``
with latency >= 0. The latency jitters (scheduling, USB, Wi-Fi), but its minimum over a few seconds
is small and steady, so the offset estimate is the running minimum of ``t_rx - t_ap`` over the last
``window_s`` seconds of receive time (a monotonic deque: O(1) amortised per sample). Converted
times are thus biased late by the minimum link latency (well under a millisecond on UDP loopback or
a 921600 baud UART carrying a few hundred messages per second); two-way TIMESYNC would remove that
bias. The window lets the estimate follow the slow drift between two crystals (tens of ppm).

A reboot of the autopilot shows as its boot time going backwards by more than ``reboot_backstep_s``
(smaller backward steps happen legitimately: streams stamp with the sample time, not the send time).
Then the window is cleared and the estimate restarts from the new boot. The 32-bit ``time_boot_ms``
wraps after 49.7 days of autopilot uptime, which would read as a reboot; flights are shorter.

Two-way TIMESYNC (when the link sends requests, ``timesync_rate_hz``) adds lower bounds: a request
sent at companion time ``t1`` and stamped ``tc`` by the autopilot gives ``t1 - tc = offset -
uplink latency``. The estimate is then the middle of [running max of lower bounds, running min of
upper bounds] over the same window, unbiased when both directions have the same minimum latency.
If the bounds cross (a clock step) the upper bound alone is used.
"""

from __future__ import annotations

import math
from collections import deque


class AutopilotClockOffset:
    """Running-minimum estimate of ``companion_time - autopilot_time`` (seconds)."""

    def __init__(self, window_s: float = 10.0, reboot_backstep_s: float = 0.5) -> None:
        if window_s <= 0.0 or reboot_backstep_s <= 0.0:
            raise ValueError("window_s and reboot_backstep_s must be positive")
        self.window_s = float(window_s)
        self.reboot_backstep_s = float(reboot_backstep_s)
        self._window: deque[tuple[float, float]] = deque()  # (t_rx_s, upper bound), increasing
        self._lower: deque[tuple[float, float]] = deque()  # (t_rx_s, lower bound), decreasing
        self._t_ap_max_s = -math.inf
        self.reboots = 0  # boot time went backwards this many times
        self.samples = 0
        self.round_trips = 0
        self.last_round_trip_s = math.nan  # the newest TIMESYNC round trip (uplink + downlink latency)

    @property
    def offset_s(self) -> float:
        """The current estimate; NaN before the first sample."""
        if not self._window:
            return math.nan
        upper = self._window[0][1]
        if self._lower and self._lower[0][1] <= upper:
            return 0.5 * (self._lower[0][1] + upper)
        return upper

    @property
    def offset_halfwidth_s(self) -> float:
        """Half the width of [lower, upper] bound: how far the estimate may be from the true offset
        (two-way TIMESYNC); NaN with upper bounds only, where the error is the unknown downlink latency."""
        if not self._window or not self._lower or self._lower[0][1] > self._window[0][1]:
            return math.nan
        return 0.5 * (self._window[0][1] - self._lower[0][1])

    @property
    def synced(self) -> bool:
        return bool(self._window)

    @property
    def autopilot_uptime_s(self) -> float:
        """The latest autopilot boot time seen (seconds), -inf before any."""
        return self._t_ap_max_s

    def observe(self, t_autopilot_s: float, t_received_s: float) -> bool:
        """Add one (autopilot stamp, receive time) pair; True when it revealed a reboot."""
        if not (math.isfinite(t_autopilot_s) and math.isfinite(t_received_s)):
            return False
        rebooted = self._check_reboot(t_autopilot_s)
        self._push(self._window, t_received_s, t_received_s - t_autopilot_s, upper=True)
        self.samples += 1
        return rebooted

    def observe_round_trip(self, t_sent_s: float, t_autopilot_s: float, t_received_s: float) -> bool:
        """A TIMESYNC answer: request sent at ``t_sent_s``, stamped ``t_autopilot_s``, back at
        ``t_received_s``; True when it revealed a reboot."""
        vals = (t_sent_s, t_autopilot_s, t_received_s)
        if not all(math.isfinite(v) for v in vals) or t_received_s < t_sent_s:
            return False
        rebooted = self._check_reboot(t_autopilot_s)
        self._push(self._window, t_received_s, t_received_s - t_autopilot_s, upper=True)
        self._push(self._lower, t_received_s, t_sent_s - t_autopilot_s, upper=False)
        self.round_trips += 1
        self.last_round_trip_s = t_received_s - t_sent_s
        return rebooted

    def _check_reboot(self, t_autopilot_s: float) -> bool:
        rebooted = t_autopilot_s < self._t_ap_max_s - self.reboot_backstep_s
        if rebooted:
            self._window.clear()
            self._lower.clear()
            self._t_ap_max_s = t_autopilot_s
            self.reboots += 1
        elif t_autopilot_s > self._t_ap_max_s:
            self._t_ap_max_s = t_autopilot_s
        return rebooted

    def _push(self, window: deque[tuple[float, float]], t_rx: float, bound: float, upper: bool) -> None:
        """Sliding-window min (upper bounds) or max (lower bounds) by a monotonic deque."""
        while window and (window[-1][1] >= bound if upper else window[-1][1] <= bound):
            window.pop()
        window.append((t_rx, bound))
        horizon = t_rx - self.window_s
        while len(window) > 1 and window[0][0] < horizon:
            window.popleft()
        # lower bounds exist only while round trips keep coming; old ones would drag the middle
        lower = self._lower
        while lower and lower[0][0] < horizon:
            lower.popleft()

    def to_companion(self, t_autopilot_s: float, t_received_s: float) -> float:
        """The companion time of an autopilot stamp; never later than its arrival.

        Before the first sample (or for a non-finite stamp) the arrival time is the best answer.
        """
        if not self._window or not math.isfinite(t_autopilot_s):
            return t_received_s
        return min(t_autopilot_s + self.offset_s, t_received_s)
