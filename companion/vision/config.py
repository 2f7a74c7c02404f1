"""The camera and detector configuration sections (``camera:``, ``vision:``)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded, choice


@dataclass(frozen=True)
class CameraConfig:
    # a ROS camera_info YAML; empty = the defaults of CONTRACTS.md (752x480, f 420 px)
    calibration_file: str = ""
    source: str = choice("sitl", ("sitl", "device", "files"))
    device: str = "/dev/video0"  # or a GStreamer pipeline ending in appsink
    files: str = ""  # a video file or an image folder, for replay
    rate_hz: float = bounded(20.0, 1.0, 200.0, "Hz")
    stream_host: str = "127.0.0.1"  # the SITL camera stream (source: sitl, real-time SITL)
    stream_port: int = bounded(5600, 1, 65535)
    max_frame_age_s: float = bounded(0.1, 0.001, 10.0, "s")  # older on arrival: counted as late
    # rotation camera -> body (rows), default: looking down, image top = forward
    r_body_cam: tuple[float, ...] = bounded((0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    t_body_cam_m: tuple[float, float, float] = bounded((0.0, 0.0, 0.05), -2.0, 2.0, "m")

    def validate(self) -> str:
        import numpy as np

        if len(self.r_body_cam) != 9:
            return "r_body_cam: must have 9 values (a 3x3 rotation, row by row)"
        r = np.asarray(self.r_body_cam).reshape(3, 3)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            return "r_body_cam: must be a rotation matrix (orthonormal, det +1)"
        return ""


@dataclass(frozen=True)
class VisionConfig:
    detector: str = choice("tag", ("tag", "apriltag"))
    tag_square_m: float = bounded(1.20, 0.05, 10.0, "m")
    ring_outer_diameter_m: float = bounded(1.00, 0.05, 10.0, "m")
    ring_width_m: float = bounded(0.10, 0.01, 1.0, "m")
    cross_length_m: float = bounded(0.60, 0.05, 10.0, "m")
    cross_width_m: float = bounded(0.12, 0.01, 1.0, "m")
    apriltag_size_m: float = bounded(1.20, 0.05, 10.0, "m")
    apriltag_id: int = bounded(0, 0, 586)
    min_tag_px: float = bounded(20.0, 4.0, 1000.0, "px")
    ransac_reproj_px: float = bounded(2.0, 0.1, 50.0, "px")
    workers: int = bounded(1, 1, 8)  # detector threads off the event loop
