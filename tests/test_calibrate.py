"""`llmdrone camera calibrate` on boards rendered through a known camera with known distortion, and
the calibration file it writes."""

from __future__ import annotations

import struct
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from llmdrone.actors.camera.board import Board
from llmdrone.actors.camera.calibration import Calibration, CalibrationError
from tests.conftest import llmdrone
from tests.synthetic_camera import DISTORTION, SIZE, Camera, K, MjpegServer, render, write_video

CHECKERBOARD = Board("checkerboard", 9, 6, 25.0)
CHARUCO = Board("charuco", 7, 5, 30.0, 22.0)
CHECKERBOARD_ARGS = ("--checkerboard", "9x6", "--square-mm", "25")
CHARUCO_ARGS = ("--charuco", "7x5", "--square-mm", "30", "--marker-mm", "22")


def calibration(**changes: object) -> Calibration:
    fields: dict[str, object] = {
        "camera": "cam",
        "width_px": 640,
        "height_px": 480,
        "fx_px": 520.0,
        "fy_px": 515.0,
        "cx_px": 324.5,
        "cy_px": 236.0,
        "distortion": [-0.28, 0.09, 0.0, 0.0, 0.0],
        "rms_px": 0.1,
        "views": 12,
        "date": "2026-12-15T00:00:00Z",
        "board": CHECKERBOARD.fields(),
    }
    return Calibration(**(fields | changes))  # type: ignore[arg-type]


# --- the file, in milliseconds ----------------------------------------------------------------------


def test_a_calibration_file_reads_back_as_written(tmp_path):
    path = tmp_path / "cam.toml"
    calibration().save(path)
    assert Calibration.load(path) == calibration()
    assert tomllib.loads(path.read_text())["board"]["kind"] == "checkerboard"
    info = Calibration.load(path).camera_info(5, "cam")
    assert (info.fx_px, info.cy_px, info.distortion) == (520.0, 236.0, [-0.28, 0.09, 0.0, 0.0, 0.0])


def test_a_calibration_scales_to_a_size_of_the_same_aspect():
    half = calibration().for_size(320, 240)
    assert (half.width_px, half.fx_px, half.fy_px) == (320, 260.0, 257.5)
    assert (half.cx_px, half.cy_px) == pytest.approx((162.0, 117.75))  # pixel centres: (c + .5) s - .5
    assert half.distortion == calibration().distortion
    assert calibration().for_size(640, 480) is not None


def test_a_calibration_of_another_aspect_is_refused():
    with pytest.raises(CalibrationError, match="640x480 images but the camera gives 640x360"):
        calibration().for_size(640, 360)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("fx_px = [", "bad.toml is not valid: "),
        (
            "width_px = 640\nheight_px = 480\nfx_px = 1.0\nfy_px = 1.0\ncx_px = 1.0\n",
            "missing required field `cy_px`",
        ),
        (
            "width_px = 640\nheight_px = 480\nfx_px = 1.0\nfy_px = 1.0\ncx_px = 1.0\ncy_px = 1\nfocus = 3\n",
            "unknown field `focus`",
        ),
        (calibration(fx_px=-1.0).to_toml(), "not positive and finite"),
        (calibration(distortion=[0.1, 0.2]).to_toml(), "has 2 distortion coefficients"),
    ],
)
def test_a_bad_calibration_file_is_a_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=message):
        Calibration.load(path)
    with pytest.raises(CalibrationError, match="cannot read the calibration file"):
        Calibration.load(tmp_path / "missing.toml")


@pytest.mark.parametrize("board", [CHECKERBOARD, CHARUCO], ids=["checkerboard", "charuco"])
def test_a_printed_board_has_its_size_and_is_found(tmp_path, board):
    path = tmp_path / "board.png"
    width_mm, height_mm, square_mm = board.write_png(path, dpi=150, margin_mm=15)
    cols, rows = board.squares()
    assert square_mm == pytest.approx(board.square_mm, abs=25.4 / 150 / 2)
    assert (width_mm, height_mm) == pytest.approx((cols * square_mm + 30, rows * square_mm + 30), abs=0.2)
    png = path.read_bytes()
    assert png[37:41] == b"pHYs" and struct.unpack(">II", png[41:49]) == (round(150 / 0.0254),) * 2
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    view = board.detector().find(cv2.resize(image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    assert view is not None and len(view.image_points) == (cols - 1) * (rows - 1)


# --- the command, on rendered views ---------------------------------------------------------------


@pytest.fixture(scope="module")
def views() -> dict[str, list[np.ndarray]]:
    camera = Camera(K, DISTORTION, SIZE)
    return {"checkerboard": render(CHECKERBOARD, camera), "charuco": render(CHARUCO, camera)}


def write_images(folder: Path, images: list[np.ndarray]) -> Path:
    folder.mkdir()
    for n, image in enumerate(images):
        cv2.imwrite(str(folder / f"view{n:02d}.png"), image)
    return folder


def radial(distortion: list[float], r: np.ndarray) -> np.ndarray:
    k = list(distortion) + [0.0] * 5
    return 1 + k[0] * r**2 + k[1] * r**4 + k[4] * r**6


def check_calibration(path: Path, views: int, fix_k3: bool = False) -> dict[str, float]:
    """The calibration in the file is the rendering camera's; returns its relative errors."""
    c = Calibration.load(path)
    assert (c.width_px, c.height_px, c.views) == (*SIZE, views)
    errors = {
        "fx": c.fx_px / K[0, 0] - 1,
        "fy": c.fy_px / K[1, 1] - 1,
        "cx": c.cx_px / K[0, 2] - 1,
        "cy": c.cy_px / K[1, 2] - 1,
    }
    assert all(abs(e) < 0.01 for e in errors.values()), errors
    assert 0 < c.rms_px < 0.5
    # The distortion as the image sees it: the radial factor over where the views put the board
    # (k2 and k3 trade against each other, and beyond the data they part).
    r = np.linspace(0, 0.5, 20)
    errors["radial"] = float(np.abs(radial(c.distortion, r) - radial(list(DISTORTION), r)).max())
    assert errors["radial"] < 0.01, errors
    assert c.distortion[0] < 0 and abs(c.distortion[0] - DISTORTION[0]) < 0.05
    assert max(abs(c.distortion[2]), abs(c.distortion[3])) < 0.002
    if fix_k3:
        assert c.distortion[4] == 0.0 and abs(c.distortion[1] - DISTORTION[1]) < 0.05
    assert c.date.endswith("Z") and c.camera == "webcam"
    return errors


@pytest.mark.integration
def test_calibrate_a_checkerboard_from_images(tmp_path, views):
    folder = write_images(tmp_path / "views", views["checkerboard"])
    out = tmp_path / "cam.toml"
    result = llmdrone(
        "camera", "calibrate", "--images", str(folder), *CHECKERBOARD_ARGS, "--name", "webcam",
        "-o", str(out), "--draw", str(tmp_path / "drawn"), timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "RMS reprojection error" in result.stdout and "over 12 views" in result.stdout
    assert "view00.png: board found, 54 corners" in result.stdout
    print(check_calibration(out, 12))
    assert Calibration.load(out).board == CHECKERBOARD.fields()
    assert len(list((tmp_path / "drawn").glob("*.png"))) == 12


@pytest.mark.integration
def test_calibrate_a_checkerboard_from_a_video(tmp_path, views):
    video = tmp_path / "board.avi"
    write_video(str(video), views["checkerboard"], repeat=2)
    out = tmp_path / "cam.toml"
    result = llmdrone(
        "camera", "calibrate", "--video", str(video), *CHECKERBOARD_ARGS, "--views", "12", "--fix-k3",
        "--name", "webcam", "-o", str(out), timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "over 12 views" in result.stdout
    print(check_calibration(out, 12, fix_k3=True))


@pytest.mark.integration
def test_calibrate_a_charuco_board_from_images(tmp_path, views):
    folder = write_images(tmp_path / "views", views["charuco"])
    out = tmp_path / "cam.toml"
    result = llmdrone(
        "camera", "calibrate", "--images", str(folder), *CHARUCO_ARGS, "--name", "webcam", "-o", str(out),
        timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    print(check_calibration(out, 12))
    assert Calibration.load(out).board == CHARUCO.fields() | {"dictionary": "5X5_100"}


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_calibrate_from_a_live_stream(tmp_path, views):
    server = MjpegServer(views["checkerboard"], fps=20).start()
    out = tmp_path / "cam.toml"
    try:
        result = llmdrone(
            "camera", "calibrate", "--source", server.url, *CHECKERBOARD_ARGS, "--views", "10",
            "--every-s", "0.12", "--name", "webcam", "-o", str(out), timeout=45,
        )  # fmt: skip
    finally:
        server.stop()
    assert result.returncode == 0, result.stderr
    assert "view 10/10: 54 corners" in result.stdout
    print(check_calibration(out, 10))


@pytest.mark.integration
def test_a_folder_without_the_board_is_refused(tmp_path, views):
    folder = write_images(
        tmp_path / "views", [np.full((480, 640, 3), 128, np.uint8)] * 3 + views["checkerboard"][:2]
    )
    out = tmp_path / "cam.toml"
    result = llmdrone(
        "camera", "calibrate", "--images", str(folder), *CHECKERBOARD_ARGS, "-o", str(out), timeout=60
    )
    assert result.returncode == 1
    assert "only 2 of 5 views show the 9x6 checkerboard" in result.stderr
    assert "Traceback" not in result.stderr and not out.exists()
    wrong = llmdrone("camera", "calibrate", "--images", str(folder), "--checkerboard", "10x7", timeout=60)
    assert wrong.returncode == 1 and "only 0 of 5 views" in wrong.stderr and "inner corners" in wrong.stderr


@pytest.mark.integration
def test_no_views_and_bad_options_are_clear_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    empty = llmdrone("camera", "calibrate", "--images", str(tmp_path / "empty"), "--checkerboard", "9x6")
    assert empty.returncode == 2 and "holds no images" in empty.stderr and "Traceback" not in empty.stderr
    missing = llmdrone("camera", "calibrate", "--video", str(tmp_path / "none.mp4"), "--checkerboard", "9x6")
    assert missing.returncode == 2 and "cannot open" in missing.stderr
    file = llmdrone("camera", "calibrate", "--source", str(tmp_path / "a.mp4"), "--checkerboard", "9x6")
    assert file.returncode == 2 and "for a video file, give --video" in file.stderr
    bad = llmdrone("camera", "calibrate", "--images", str(tmp_path), "--checkerboard", "9")
    assert bad.returncode == 2 and "'9' is not COLSxROWS" in bad.stderr
    board = tmp_path / "board.png"
    printed = llmdrone(
        "camera", "calibrate", "--charuco", "7x5", "--square-mm", "30", "--print-board", str(board)
    )
    assert printed.returncode == 0 and board.exists() and "Print it at 100% scale" in printed.stdout
