"""The camera actor as its own process, streaming a real video file."""

import queue
import subprocess
import sys

import cv2
import numpy as np
import pytest

from llmdrone.actors.vision.pad import decode_jpeg
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import actor, llmdrone

pytestmark = pytest.mark.integration


def write_video(path, frames: int = 10) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10, (160, 120))
    assert writer.isOpened()
    for i in range(frames):
        image = np.full((120, 160, 3), 20 * i, np.uint8)
        writer.write(image)
    writer.release()


@pytest.mark.timeout(90)
def test_camera_streams_a_video_file(router, site, tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video)
    frames: queue.Queue[m.Frame] = queue.Queue()
    infos: queue.Queue[m.CameraInfo] = queue.Queue()
    with actor("vision", router, site) as watcher:
        watcher.subscribe(keys.CAMERA_FRAME, frames.put)
        watcher.subscribe(keys.CAMERA_INFO, infos.put)
        process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "llmdrone",
                "actor",
                "camera",
                "--source",
                str(video),
                "--fps",
                "20",
                "--loop",
                "--connect",
                router,
                "--site",
                site,
            ]
        )
        try:
            first = frames.get(timeout=60)
            second = frames.get(timeout=10)
            info = infos.get(timeout=10)
        finally:
            process.terminate()
            assert process.wait(20) == 0
    assert second.seq > first.seq
    assert (first.width_px, first.height_px, first.format) == (160, 120, "jpeg")
    image = decode_jpeg(first.data)
    assert image is not None and image.shape == (120, 160, 3)
    assert (info.width_px, info.height_px) == (160, 120) and info.fx_px > 0


def test_a_missing_source_is_a_clear_error(router, site):
    result = llmdrone(
        "actor", "camera", "--source", "/nonexistent.mp4", "--connect", router, "--site", site, timeout=60
    )
    assert result.returncode != 0
    assert "cannot open '/nonexistent.mp4'" in result.stderr
