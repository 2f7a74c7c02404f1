"""The paper's Fig. 7 / Fig. 9: positions and velocities of quadrotor and platform over time.

Three columns like the paper (x and y positions, velocities, height), the quadrotor in one colour
and the platform in another, with the first detection (t_d), the landing start (t_l) and the
touchdown (t_f) marked. Works from any series: ground truth from the simulator, or the estimates
from a flight log.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class FlightSeries:
    """Time series in world NED; heights are plotted up-positive."""

    t_s: np.ndarray  # (n,)
    quad_p_m: np.ndarray  # (n, 3)
    quad_v_m_s: np.ndarray  # (n, 3)
    platform_p_m: np.ndarray  # (n, 3), NaN where unknown
    platform_v_m_s: np.ndarray  # (n, 3)
    t_first_detection_s: float | None = None
    t_landing_start_s: float | None = None
    t_touchdown_s: float | None = None
    title: str = ""


def plot_flight(series: FlightSeries, path: Path | str) -> Path:
    """Write the figure to ``path`` (PNG, SVG or PDF by its suffix) and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(3, 3, figsize=(13, 8))  # the map (top right) has its own axes
    t = series.t_s
    labels = ("x (north)", "y (east)", "height (up)")
    for row in range(3):
        sign = -1.0 if row == 2 else 1.0
        ax_p, ax_v = axes[row, 0], axes[row, 1]
        ax_p.plot(t, sign * series.quad_p_m[:, row], color="tab:red", label="quadrotor")
        ax_p.plot(t, sign * series.platform_p_m[:, row], color="tab:blue", label="platform")
        ax_v.plot(t, sign * series.quad_v_m_s[:, row], color="tab:red")
        ax_v.plot(t, sign * series.platform_v_m_s[:, row], color="tab:blue")
        ax_p.set_ylabel(f"{labels[row]} [m]")
        ax_v.set_ylabel(f"v {labels[row].split()[0]} [m/s]")
    rel = series.quad_p_m - series.platform_p_m
    axes[0, 2].plot(series.quad_p_m[:, 1], series.quad_p_m[:, 0], color="tab:red")
    axes[0, 2].plot(series.platform_p_m[:, 1], series.platform_p_m[:, 0], color="tab:blue")
    axes[0, 2].set_xlabel("y (east) [m]")
    axes[0, 2].set_ylabel("x (north) [m]")
    axes[0, 2].set_aspect("equal", adjustable="datalim")
    axes[1, 2].plot(t, np.hypot(rel[:, 0], rel[:, 1]), color="tab:purple")
    axes[1, 2].set_ylabel("horizontal offset [m]")
    axes[2, 2].plot(t, -rel[:, 2], color="tab:purple")
    axes[2, 2].set_ylabel("height above deck [m]")
    marks = (
        (series.t_first_detection_s, "t_d", "tab:green"),
        (series.t_landing_start_s, "t_l", "tab:orange"),
        (series.t_touchdown_s, "t_f", "black"),
    )
    for ax in axes.flat:
        if ax is axes[0, 2]:
            continue
        if t.size:
            ax.set_xlim(float(t[0]), float(t[-1]))
        ax.grid(True, alpha=0.3)
        for t_mark, _, colour in marks:
            if t_mark is not None and np.isfinite(t_mark):
                ax.axvline(t_mark, color=colour, linestyle="--", linewidth=1.0)
    for t_mark, name, colour in marks:
        if t_mark is not None and np.isfinite(t_mark):
            axes[0, 0].text(t_mark, axes[0, 0].get_ylim()[1], f" {name}", color=colour, va="top")
    axes[0, 0].legend(loc="lower left", fontsize=8)
    for ax in axes[2, :2]:
        ax.set_xlabel("t [s]")
    axes[2, 2].set_xlabel("t [s]")
    fig.suptitle(series.title or "quadrotor and platform")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
