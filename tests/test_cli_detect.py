"""`quadlog detect` on image files, folders and a log's camera topic."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from quadlog.camera import CameraModel
from quadlog.cli.main import run
from quadlog.config import CameraConfig
from quadlog.vision.render import flat_tag_pose, render_tag_frame

CAM = CameraModel.from_config(CameraConfig())


def _frame(tag_id: int, z: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    fr = render_tag_frame(CAM, np.eye(3), np.array([0.0, 0.0, -z]),
                          flat_tag_pose([0.05, -0.03, 0.0], 0.4), tag_id, 0.2,
                          np.random.default_rng(seed))
    return fr.gray, fr.corners_px


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> list[dict]:
    code = run(argv)
    out = capsys.readouterr()
    assert code == 0, out.err
    data = json.loads(out.out)
    assert isinstance(data, list)
    return data


def test_images_json_and_draw(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g1, c1 = _frame(4, 1.2, 0)
    g2, _ = _frame(9, 2.0, 1)
    cv2.imwrite(str(tmp_path / "a.png"), g1)
    cv2.imwrite(str(tmp_path / "b.png"), g2)
    cv2.imwrite(str(tmp_path / "empty.png"), np.full((480, 640), 120, np.uint8))
    draw = tmp_path / "draw"
    data = _json(capsys, ["detect", str(tmp_path / "a.png"), str(tmp_path / "b.png"),
                          str(tmp_path / "empty.png"), "--json", "--draw", str(draw)])
    assert [(d["image"], d["id"]) for d in data] == [(str(tmp_path / "a.png"), 4),
                                                      (str(tmp_path / "b.png"), 9)]
    d = data[0]
    assert d["family"] == "tag36h11" and isinstance(d["decision_margin"], float)
    assert np.abs(np.array(d["corners"]) - c1).max() < 0.3  # OpenCV px, documented order
    assert d["hamming"] == 0 and len(d["center"]) == 2
    assert "pose" not in d  # no camera known for bare image files
    assert sorted(p.name for p in draw.iterdir()) == ["a_det.png", "b_det.png", "empty_det.png"]
    ann = cv2.imread(str(draw / "a_det.png"))
    assert ann.shape == (480, 640, 3) and not np.array_equal(ann[..., 0], ann[..., 1])


def test_backend_flags_and_pose_with_config(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    g, _ = _frame(2, 1.5, 3)
    img = tmp_path / "f.png"
    cv2.imwrite(str(img), g)
    cfgf = tmp_path / "c.toml"
    cfgf.write_text("[vision]\ntag_size = 0.2\n")
    a = _json(capsys, ["detect", str(img), "--json", "--backend", "opencv"])
    b = _json(capsys, ["detect", str(img), "--json", "--decimate", "2", "--refine-edges",
                       "--corner-refine", "none", "--config", str(cfgf)])
    assert [x["id"] for x in a] == [x["id"] for x in b] == [2]
    assert a[0]["decision_margin"] is None and a[0]["hamming"] is None
    pose = b[0]["pose"]
    assert abs(pose["t_M_C"][2] - 1.5) < 0.02 and pose["tag_size"] == 0.2
    # human output
    assert run(["detect", str(img)]) == 0
    assert re.search(r"f\.png: id 2", capsys.readouterr().out)


def test_folder_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), _frame(i + 10, 1.0, i)[0])
    data = _json(capsys, ["detect", str(tmp_path), "--json"])
    assert [d["id"] for d in data] == [10, 11, 12]


def test_bad_inputs_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png at all")
    assert run(["detect", str(bad), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.png" in err[0] and "Traceback" not in err[0]
    assert run(["detect", str(tmp_path / "missing.jpg")]) == 2
    assert "missing.jpg" in capsys.readouterr().err
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    assert run(["detect", str(txt)]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert run(["detect", str(bad), "--backend", "nope"]) == 2


def test_real_reference_image(apriltag_real: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """With AprilTag's own corners, the CLI reproduces the library's reference output."""
    jpg = apriltag_real / "34139872896_defdb2f8d9_c.jpg"
    data = _json(capsys, ["detect", str(jpg), "--json", "--corner-refine", "none"])
    ref = []
    for line in jpg.with_suffix(".txt").read_text().splitlines():
        nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
        ref.append(np.array(nums[1:9]).reshape(4, 2) - 0.5)
    got = [np.array(d["corners"]) for d in data]
    sq = []
    for rc in ref:
        best = min(got, key=lambda c: np.linalg.norm(c.mean(0) - rc.mean(0)))
        assert np.linalg.norm(best.mean(0) - rc.mean(0)) < 1.0
        sq.extend(np.sum((best - rc) ** 2, axis=1))
    assert np.sqrt(np.mean(sq)) < 0.05


def test_log_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    writer = pytest.importorskip("quadlog.bagio.writer")
    path = tmp_path / "cam.mcap"
    truth = []
    with writer.LogWriter(path, fmt="mcap", image_encoding="png") as w:
        w.camera_info(1_000_000_000, CAM)
        for k in range(4):
            g, c = _frame(k + 20, 1.0 + 0.3 * k, k)
            truth.append(c)
            w.image(1_000_000_000 + k * 50_000_000, g)
    data = _json(capsys, ["detect", str(path), "--json", "--workers", "2"])
    assert [d["id"] for d in data] == [20, 21, 22, 23]
    assert {d["image"] for d in data} == {str(path)}
    assert [d["log_ns"] for d in data] == [1_000_000_000 + k * 50_000_000 for k in range(4)]
    assert [d["t_s"] for d in data] == pytest.approx([k * 0.05 for k in range(4)])
    assert run(["detect", str(path)]) == 0  # human output: seconds, not nanoseconds
    out = capsys.readouterr().out
    assert f"{path} at 0.150 s: id 23" in out and "1000000000" not in out
    for d, c in zip(data, truth, strict=True):
        assert np.abs(np.array(d["corners"]) - c).max() < 0.3
        assert "pose" in d and abs(d["pose"]["t_M_C"][2] - (1.0 + 0.3 * (d["id"] - 20))) < 0.02


def test_real_bags(real_bags: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A real ROS1 bag with an rgb8 Image: runs, no tags; a bag without camera: exit 2."""
    data = _json(capsys, ["detect", str(real_bags / "ros_numpy_images.bag"), "--json",
                          "--workers", "1"])
    assert data == []
    assert run(["detect", str(real_bags / "robot_localization_test2.bag")]) == 2
    err = capsys.readouterr().err
    assert "robot_localization_test2.bag" in err and "image" in err


def test_many_images_in_the_pool(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """>= 8 image files in a row go through the process pool (workers decode the bytes):
    same answers, same order; a damaged one is still one line and exit 2."""
    files = []
    for i in range(9):
        f = tmp_path / f"im{i}.jpg" if i % 2 else tmp_path / f"im{i}.png"
        cv2.imwrite(str(f), _frame(30 + i, 1.1, i)[0])
        files.append(str(f))
    data = _json(capsys, ["detect", *files, "--json", "--workers", "2"])
    assert [d["id"] for d in data] == list(range(30, 39))
    assert [d["image"] for d in data] == files
    one = _json(capsys, ["detect", files[3], "--json"])  # serial path, same corners
    assert np.allclose(one[0]["corners"], data[3]["corners"], atol=1e-9)
    bad = tmp_path / "im_bad.png"
    bad.write_bytes(b"\x89PNG garbage")
    assert run(["detect", *files, str(bad), "--json", "--workers", "2"]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "im_bad.png" in err[0]
    # a bad image is reported and detect goes on: the good ones' detections are all there,
    # wherever the bad one sits (it used to abort with nothing for the good ones)
    assert [d["id"] for d in json.loads(cap.out)] == list(range(30, 39))
    for order in ([str(bad), *files], [*files[:4], str(bad), *files[4:]]):
        assert run(["detect", *order, "--json", "--workers", "2"]) == 2
        cap = capsys.readouterr()
        assert [d["id"] for d in json.loads(cap.out)] == list(range(30, 39))
        assert len(cap.err.strip().splitlines()) == 1
    assert run(["detect", files[0], str(bad), "--json", "--workers", "1"]) == 2
    assert [d["id"] for d in json.loads(capsys.readouterr().out)] == [30]


def test_same_name_in_two_folders_and_tag_size_without_camera(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    cv2.imwrite(str(tmp_path / "a" / "f.png"), _frame(1, 1.2, 0)[0])
    cv2.imwrite(str(tmp_path / "b" / "f.png"), _frame(2, 1.2, 1)[0])
    code = run(["detect", str(tmp_path / "a"), str(tmp_path / "b"), "-j", "--tag-size", "0.2"])
    out = capsys.readouterr()
    assert code == 0
    data = json.loads(out.out)
    assert [d["image"] for d in data] == [str(tmp_path / "a" / "f.png"),
                                          str(tmp_path / "b" / "f.png")]
    assert all("pose" not in d for d in data)
    assert "no camera calibration" in out.err and "--camera-info" in out.err
    # with a calibration file the pose is there; an image of another size is an error
    calib = tmp_path / "ost.yaml"
    calib.write_text(f"""image_width: 640
image_height: 480
camera_matrix: {{rows: 3, cols: 3, data: {CAM.K.ravel().tolist()}}}
distortion_model: plumb_bob
distortion_coefficients: {{rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}}
""")
    data = _json(capsys, ["detect", str(tmp_path / "a" / "f.png"), "-j", "--camera-info",
                          str(calib)])
    assert abs(data[0]["pose"]["t_M_C"][2] - 1.2) < 0.02
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(_frame(1, 1.2, 0)[0], (320, 240)))
    assert run(["detect", str(small), "--camera-info", str(calib)]) == 2
    assert "the image is 320x240 but the camera calibration is 640x480" in capsys.readouterr().err


def test_detect_recover_on_a_damaged_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    writer = pytest.importorskip("quadlog.bagio.writer")
    path = tmp_path / "cam.mcap"
    with writer.LogWriter(path, fmt="mcap", image_encoding="png", chunk_size=4096) as w:
        w.camera_info(1_000_000_000, CAM)
        for k in range(6):
            w.image(1_000_000_000 + k * 50_000_000, _frame(k + 20, 1.2, k)[0])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    assert run(["detect", str(cut), "-j"]) == 2
    assert "--recover" in capsys.readouterr().err
    data = _json(capsys, ["detect", str(cut), "-j", "--recover", "-w", "1"])
    assert 0 < len(data) < 6


def test_many_images_of_another_size_than_the_calibration(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    files = []
    for i in range(8):  # the process-pool path
        f = tmp_path / f"s{i}.png"
        cv2.imwrite(str(f), cv2.resize(_frame(30 + i, 1.1, i)[0], (320, 240)))
        files.append(str(f))
    toml = tmp_path / "c.toml"
    toml.write_text("[camera]\nfx = 600.0\nfy = 600.0\n")
    assert run(["detect", *files, "-j", "-c", str(toml), "-w", "2"]) == 2
    err = capsys.readouterr().err
    assert "s0.png" in err and "320x240 but the camera calibration is 640x480" in err
