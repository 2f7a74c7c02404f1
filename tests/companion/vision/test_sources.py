import time

import cv2
import numpy as np

from companion.clock import SimClock
from companion.vision.sources import ImageFolderSource, OpenCvSource, SitlStreamSource
from sitl.camera_stream import CameraStreamServer


def test_image_folder_in_name_order_with_errors_counted(tmp_path):
    for i in (0, 1, 3):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), np.full((48, 64, 3), 10 * i, np.uint8))
    (tmp_path / "002.png").write_bytes(b"broken")
    src = ImageFolderSource(tmp_path, SimClock(), rate_hz=10.0, t0_s=1.0)
    frames = [src.read() for _ in range(4)]
    assert frames[3] is None
    assert [f.seq for f in frames[:3]] == [0, 1, 3]
    np.testing.assert_allclose([f.t_s for f in frames[:3]], [1.0, 1.1, 1.3])
    assert frames[2].image.ndim == 2 and frames[2].image[0, 0] == 30
    assert src.stats.frames == 3 and src.stats.errors == 1 and src.stats.dropped == 1


def test_video_file_replay(tmp_path):
    path = tmp_path / "v.avi"
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for i in range(5):
        out.write(np.full((48, 64, 3), 40 * i, np.uint8))
    out.release()
    src = OpenCvSource(str(path), SimClock())
    frames = []
    while (f := src.read()) is not None:
        frames.append(f)
    assert len(frames) == 5 and frames[0].image.shape == (48, 64)
    np.testing.assert_allclose(np.diff([f.t_s for f in frames]), 0.05, atol=1e-3)
    assert src.stats.dropped == 0


def test_sitl_stream_roundtrip_counts_superseded_and_late_frames():
    server = CameraStreamServer(port=0)
    clock = SimClock(10.0)
    client = SitlStreamSource(clock, port=server.port, max_age_s=0.1)
    img = np.arange(480 * 752, dtype=np.uint32).astype(np.uint8).reshape(480, 752)
    for _ in range(100):
        server.publish(0, 9.95, img)
        if server.clients:
            break
        time.sleep(0.01)
    server.publish(1, 9.96, img)
    server.publish(3, 9.80, img)  # seq 2 never sent; this one is 0.2 s old when read
    got, deadline = [], time.monotonic() + 2.0
    while time.monotonic() < deadline and (not got or got[-1].seq != 3):
        f = client.read()
        if f is not None:
            got.append(f)
        time.sleep(0.005)
    server.close()
    client.close()
    assert got[-1].seq == 3 and got[-1].t_s == 9.80
    np.testing.assert_array_equal(got[-1].image, img)
    # frames 0..3 were sent except 2: every one not read is dropped, and the last one is late
    assert client.stats.frames + client.stats.dropped == 4 - 0
    assert client.stats.late >= 1


def test_open_source_from_config(tmp_path):
    import pytest

    from companion.config.schema import ConfigError
    from companion.vision.config import CameraConfig
    from companion.vision.sources import open_source

    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((8, 8), np.uint8))
    src = open_source(CameraConfig(source="files", files=str(tmp_path)), SimClock(2.0))
    assert isinstance(src, ImageFolderSource) and src.read().t_s == 2.0
    with pytest.raises(ConfigError):
        open_source(CameraConfig(source="files", files=str(tmp_path / "none.avi")), SimClock())
    with pytest.raises(ConfigError):
        open_source(CameraConfig(source="device", device=str(tmp_path / "video99")), SimClock())
