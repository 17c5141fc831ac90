"""What C libraries and numpy print on their own becomes quadlog's warning lines.

Findings: `quadlog detect` on a JPEG that libjpeg warns about ("Corrupt JPEG data: premature end
of data segment", printed by OpenCV's decoder straight to fd 2) printed libjpeg's line on stderr
and "0 tags in 1 frames" (exit 0) on wrong pixels; on a log, the frame was detected the same way
with the line on stderr; a numpy RuntimeWarning during a command printed Python's two-line
warning text instead of a quadlog line naming the place.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from test_replay_bad_samples import bad_frames_log  # noqa: F401 - the module's fixture

from quadlog.cli.main import run


def _corrupt_jpeg(path: Path) -> Path:
    img = (np.random.default_rng(0).random((64, 64)) * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    b = bytearray(buf.tobytes())
    for i in range(400, 420):
        b[i] = 0xFF if i % 2 else 0xD9
    path.write_bytes(bytes(b))
    return path


def test_detect_on_a_corrupt_jpeg_names_it_and_libjpeg_stays_quiet(tmp_path, capfd):
    p = _corrupt_jpeg(tmp_path / "bad.jpg")
    code = run(["detect", str(p)])
    err = capfd.readouterr().err
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert all(ln.startswith("quadlog: ") for ln in lines), err  # no bare libjpeg line
    assert f"{p}: cannot read image (corrupt image data: Corrupt JPEG data" in err


def test_detect_on_a_log_with_a_corrupt_frame_warns_in_quadlog_words(bad_frames_log, capfd):  # noqa: F811
    path, _cfg = bad_frames_log
    code = run(["detect", str(path), "--json"])
    err = capfd.readouterr().err
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert all(ln.startswith("quadlog: ") for ln in lines), err
    assert ("1 frames skipped (compressed image (jpeg) does not decode: corrupt image data: "
            "Corrupt JPEG") in err


def test_numpy_runtime_warning_becomes_one_quadlog_line(tmp_path, capfd, monkeypatch):
    import quadlog.cli.cmd_detect as cd

    cv2.imwrite(str(tmp_path / "a.png"), np.full((32, 32), 128, np.uint8))
    orig = cd._read_image

    def read(p: Path) -> np.ndarray:
        for _ in range(3):
            np.sqrt(np.array([-1.0]))
        return orig(p)

    monkeypatch.setattr(cd, "_read_image", read)
    code = run(["detect", str(tmp_path / "a.png")])
    err = capfd.readouterr().err
    assert code == 0, err
    assert "RuntimeWarning" not in err
    assert ("quadlog: warning: invalid value encountered in sqrt "
            "(at tests/test_cli_stderr_noise.py" in err or
            "quadlog: warning: invalid value encountered in sqrt (at test_cli_stderr_noise.py"
            in err), err
    assert "3 times" in err
