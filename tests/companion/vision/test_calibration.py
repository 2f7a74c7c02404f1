import numpy as np
import pytest

from companion.config import default_config_path
from companion.config.schema import ConfigError
from companion.vision.calibration import CameraCalibration, calibration_from_config, load_calibration


def test_defaults_match_contracts():
    c = calibration_from_config("")
    assert (c.width, c.height) == (752, 480)
    assert c.k[0, 0] == 420.0 and c.k[1, 1] == 420.0 and c.k[0, 2] == 375.5 and c.k[1, 2] == 239.5
    assert not c.has_distortion


def test_embedded_camera_info_file_loads():
    c = load_calibration(default_config_path("camera_default.yaml"))
    np.testing.assert_allclose(c.k, CameraCalibration().k)
    assert c.dist.shape == (5,)


def test_distortion_read(tmp_path):
    f = tmp_path / "cam.yaml"
    f.write_text(
        "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [500, 0, 320, 0, 501, 240,"
        " 0, 0, 1]}\ndistortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, data: [-0.2, 0.05,"
        " 0.001, 0.0, 0.0]}\n"
    )
    c = load_calibration(f)
    assert c.width == 640 and c.k[1, 1] == 501.0 and c.dist[0] == -0.2 and c.has_distortion


@pytest.mark.parametrize(
    "text, key",
    [
        ("image_height: 480\n", "image_width"),
        ("image_width: 752\nimage_height: 480\n", "camera_matrix.data"),
        ("image_width: 752\nimage_height: 480\ncamera_matrix: {data: [1, 2, 3]}\n", "camera_matrix.data"),
        ("image_width: 752\nimage_height: 480\ncamera_matrix: {data: [420, 0, 1, 0, 420, 1, 0, 0, 1]}\n"
         "distortion_coefficients: {data: [0, 0]}\n", "distortion_coefficients.data"),
        ("image_width: 752\nimage_height: 480\ncamera_matrix: {data: [420, 0, 1, 0, x, 1, 0, 0, 1]}\n",
         "camera_matrix.data[4]"),
        ("[not, a, mapping]\n", "(top level)"),
    ],
)
def test_bad_files_name_the_key(tmp_path, text, key):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_calibration(f)
    assert exc.value.key == key and str(f) in str(exc.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError):
        load_calibration(tmp_path / "nope.yaml")


def test_scaled_to_halves_the_focal_length():
    c = CameraCalibration().scaled_to(376, 240)
    assert c.k[0, 0] == 210.0 and c.k[0, 2] == pytest.approx(187.5)
