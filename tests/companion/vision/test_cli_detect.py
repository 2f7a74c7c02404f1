import json

import cv2

from companion.cli import main
from tests.companion.vision.conftest import make_platform, make_truth


def _frames(tmp_path, renderer):
    good = tmp_path / "tag.png"
    cv2.imwrite(str(good), renderer.render(make_truth([0.2, 0.1, -5.0]), make_platform(), 0.0, gain=1.0))
    colour = tmp_path / "tag_colour.jpg"
    cv2.imwrite(str(colour), cv2.cvtColor(cv2.imread(str(good), 0), cv2.COLOR_GRAY2BGR))
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG not really")
    return good, colour, empty, corrupt


def test_json_lines_and_exit_2_on_bad_images(tmp_path, renderer, capsys):
    good, colour, empty, corrupt = _frames(tmp_path, renderer)
    missing = tmp_path / "missing.png"
    rc = main(["detect", str(good), str(empty), str(colour), str(missing), str(corrupt), "--json"])
    out, err = capsys.readouterr()
    lines = [json.loads(x) for x in out.splitlines()]
    assert rc == 2
    assert [x["image"] for x in lines] == [str(good), str(colour)]
    for x in lines:
        assert x["found"] is True and x["method"] == "circle"
        assert len(x["t_cam_m"]) == 3 and 4.0 < x["t_cam_m"][2] < 5.0
        assert {"total", "threshold", "quadrangle", "circle", "cross", "pnp"} == set(x["ms"])
    assert "empty.png: is empty" in err and "missing.png: no such file" in err and "corrupt.png" in err


def test_camera_file_is_honoured(tmp_path, renderer, capsys):
    good, *_ = _frames(tmp_path, renderer)
    cam = tmp_path / "cam.yaml"
    cam.write_text("image_width: 752\nimage_height: 480\ncamera_matrix: {data: [840, 0, 375.5, 0, 840, 239.5,"
                   " 0, 0, 1]}\ndistortion_coefficients: {data: [0, 0, 0, 0, 0]}\n")  # fmt: skip
    assert main(["detect", str(good), "--camera", str(cam), "--json"]) == 0
    z = json.loads(capsys.readouterr().out)["t_cam_m"][2]
    assert 8.0 < z < 10.0  # twice the focal length: twice the distance


def test_bad_calibration_file_exit_2(tmp_path, renderer, capsys):
    good, *_ = _frames(tmp_path, renderer)
    cam = tmp_path / "cam.yaml"
    cam.write_text("image_width: 752\n")
    assert main(["detect", str(good), "--camera", str(cam), "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "image_height" in err and str(cam) in err


def test_apriltag_from_config(tmp_path, april_renderer, capsys):
    img = tmp_path / "at.png"
    cv2.imwrite(str(img), april_renderer.render(make_truth([0.0, 0.0, -4.0]), make_platform(), 0.0, gain=1.0))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("vision: {detector: apriltag}\n")
    assert main(["detect", str(img), "--config", str(cfg), "--json"]) == 0
    line = json.loads(capsys.readouterr().out)
    assert line["method"] == "apriltag" and line["found"] is True
