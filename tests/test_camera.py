"""The camera actor: its options, the reopening of a source that goes away, and the actor as its own
process streaming a real video file or an HTTP stream, with and without a calibration file."""

from __future__ import annotations

import argparse
import queue
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest

from llmdrone.actors.camera.actor import Streamer
from llmdrone.actors.camera.calibration import Calibration
from llmdrone.actors.camera.source import Reopener, Source, kind_of
from llmdrone.actors.runtime import Actor
from llmdrone.actors.vision.pad import decode_jpeg
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import ROUTE_TIMEOUT_S, actor, llmdrone, wait_routed
from tests.synthetic_camera import MjpegServer


def write_video(path, frames: int = 10) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10, (160, 120))
    assert writer.isOpened()
    for i in range(frames):
        image = np.full((120, 160, 3), 20 * i, np.uint8)
        writer.write(image)
    writer.release()


@pytest.mark.integration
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


@pytest.mark.integration
def test_a_missing_source_is_a_clear_error(router, site):
    result = llmdrone(
        "actor", "camera", "--source", "/nonexistent.mp4", "--connect", router, "--site", site, timeout=60
    )
    assert result.returncode != 0
    assert "cannot open '/nonexistent.mp4'" in result.stderr


# --- options, and the reopening of a source, in milliseconds ----------------------------------------


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--jpeg-quality", "0", "JPEG quality is 1 to 100, not 0"),
        ("--jpeg-quality", "101", "JPEG quality is 1 to 100, not 101"),
        ("--fps", "0", "fps must be above 0, not 0"),
        ("--fps", "-5", "fps must be above 0, not -5"),
        ("--fps", "nan", "fps must be above 0, not nan"),
        ("--fps", "ten", "invalid fps value: 'ten'"),
        ("--size", "1280", "'1280' is not a size"),
        ("--retry-s", "0", "retry interval must be above 0"),
    ],
)
def test_bad_camera_options_are_argparse_errors(capsys, option, value, message):
    from llmdrone.cli import build_parser

    with pytest.raises(SystemExit) as stopped:
        build_parser().parse_args(["actor", "camera", option, value])
    assert stopped.value.code == 2
    assert message in capsys.readouterr().err


def test_camera_options_parse():
    from llmdrone.cli import build_parser

    args = build_parser().parse_args(
        [
            "actor",
            "camera",
            "--jpeg-quality",
            "40",
            "--fps",
            "2.5",
            "--size",
            "1280x720",
            "--source",
            "rtsp://cam/1",
        ]
    )
    assert (args.jpeg_quality, args.fps, args.size, args.source) == (40, 2.5, (1280, 720), "rtsp://cam/1")
    assert [kind_of(s) for s in ("0", "/dev/video2", "rtsp://h/s", "http://h:8080/v.mjpg", "a.mp4")] == [
        "device", "device", "stream", "stream", "file",
    ]  # fmt: skip


class StubActor:
    def __init__(self) -> None:
        self.published: list[tuple[object, object]] = []
        self.logs: list[tuple[str, str]] = []

    def publish(self, topic: object, msg: object) -> None:
        self.published.append((topic, msg))

    def log(self, level: str, text: str, **fields: object) -> None:
        self.logs.append((level, text))

    def sleep(self, seconds: float) -> bool:
        return True


def test_the_jpeg_quality_is_the_one_asked_for():
    image = np.random.default_rng(0).integers(0, 255, (120, 160, 3), np.uint8)
    sizes = {}
    for quality in (10, 95):
        stub = StubActor()
        args = argparse.Namespace(
            jpeg_quality=quality, name="c", calibration=None, focal_px=None, retry_s=1, fps=1
        )
        Streamer(stub, args, Source("x.mp4"), None).publish(image)
        frame = stub.published[0][1]
        assert isinstance(frame, m.Frame)
        sizes[quality] = len(frame.data)
    assert sizes[10] < sizes[95] / 2


class FlakySource(Source):
    """Opens on the given tries only."""

    def __init__(self, opens_on: set[int]) -> None:
        super().__init__("rtsp://nowhere/stream")
        self.opens_on = opens_on
        self.tries: list[float] = []

    def open(self) -> bool:
        self.tries.append(time.monotonic())
        return len(self.tries) in self.opens_on


def test_a_source_is_reopened_at_a_bounded_rate_and_its_outage_said_once():
    source = FlakySource({4, 5})
    said: list[tuple[str, str]] = []
    reopener = Reopener(
        source, 0.02, lambda level, text: said.append((level, text)), lambda s: time.sleep(s) or True
    )
    assert reopener.open()  # fails three times, opens on the fourth
    reopener.lost("stopped giving frames")
    assert reopener.open()  # the fifth try opens, but not before its time
    gaps = np.diff(source.tries)
    assert len(source.tries) == 5 and gaps.min() >= 0.02
    assert [level for level, _ in said] == ["error", "info", "error", "info"]
    assert said[0][1] == (
        "cannot open stream rtsp://nowhere/stream (refused, unreachable, or nothing within 5 s); "
        "retrying every 0.02 s"
    )
    assert said[2][1] == "stream rtsp://nowhere/stream stopped giving frames; retrying every 0.02 s"
    assert said[3][1].startswith("stream rtsp://nowhere/stream is back after")


def test_a_reopener_stops_when_told():
    source = FlakySource(set())
    sleeps: list[float] = []

    def sleep(seconds: float) -> bool:
        sleeps.append(seconds)
        return len(sleeps) < 3

    assert not Reopener(source, 10.0, lambda level, text: None, sleep).open()
    assert len(source.tries) <= 2


# --- the actor in its own process -----------------------------------------------------------------


class Watch:
    """What a camera actor publishes: frames, CameraInfo and its log lines, each in a queue."""

    def __init__(self, bus: Actor) -> None:
        self.bus = bus
        self.frames: queue.Queue[m.Frame] = queue.Queue()
        self.infos: queue.Queue[m.CameraInfo] = queue.Queue()
        self.logs: queue.Queue[m.LogMessage] = queue.Queue()

    def answers(self) -> bool:
        """The camera still runs and answers its health query, whatever its source is doing."""
        health = self.bus.query(keys.HEALTH["camera"], m.HealthRequest(), timeout_s=ROUTE_TIMEOUT_S)
        return health.actor == "camera"

    def log_until(self, text: str, timeout: float = 20) -> m.LogMessage:
        deadline = time.monotonic() + timeout
        seen = []
        while time.monotonic() < deadline:
            try:
                line = self.logs.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if text in line.text:
                return line
            seen.append(line.text)
        raise AssertionError(f"no log line with {text!r} in {seen}")

    def fresh_frame(self, timeout: float = 20) -> m.Frame:
        while not self.frames.empty():
            self.frames.get_nowait()
        return self.frames.get(timeout=timeout)


@contextmanager
def camera(router: str, site: str, *options: str) -> Iterator[tuple[subprocess.Popen[bytes], Watch]]:
    """A camera actor with the options, and what it publishes; stopped as `up` stops it."""
    with actor("vision", router, site) as watcher:
        watch = Watch(watcher)
        watcher.subscribe(keys.CAMERA_FRAME, watch.frames.put)
        watcher.subscribe(keys.CAMERA_INFO, watch.infos.put)
        watcher.subscribe(keys.LOGS["camera"], watch.logs.put)
        for topic in (keys.CAMERA_FRAME, keys.CAMERA_INFO, keys.LOGS["camera"]):  # before its first words
            wait_routed(router, topic.key(site))
        command = [
            sys.executable,
            "-m",
            "llmdrone",
            "actor",
            "camera",
            *options,
            "--connect",
            router,
            "--site",
            site,
        ]
        process = subprocess.Popen(command)
        try:
            yield process, watch
        finally:
            if process.poll() is None:
                process.terminate()
            process.wait(20)


def write_calibration(path: Path, width: int, height: int) -> Calibration:
    calibration = Calibration(
        camera="webcam", width_px=width, height_px=height, fx_px=2.0 * width, fy_px=2.1 * width,
        cx_px=width / 2 + 3, cy_px=height / 2 - 2, distortion=[-0.3, 0.1, 0.001, -0.002, 0.0], rms_px=0.2,
        views=15,
        date="2026-12-15T00:00:00Z", board={"kind": "checkerboard", "cols": 9, "rows": 6, "square_mm": 25.0},
    )  # fmt: skip
    calibration.save(path)
    return calibration


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_the_camera_publishes_its_calibration(router, site, tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video)
    full = write_calibration(tmp_path / "full.toml", 160, 120)
    with camera(
        router,
        site,
        "--source",
        str(video),
        "--loop",
        "--fps",
        "20",
        "--calibration",
        str(tmp_path / "full.toml"),
    ) as (
        process,
        watch,
    ):
        info = watch.infos.get(timeout=60)
        assert "intrinsics from" in watch.log_until("camera intrinsics from").text
        process.terminate()
        assert process.wait(20) == 0
    assert (info.width_px, info.height_px, info.fx_px, info.fy_px) == (160, 120, full.fx_px, full.fy_px)
    assert (info.cx_px, info.cy_px, info.distortion) == (full.cx_px, full.cy_px, full.distortion)

    # Made at twice the size, the calibration is scaled to the video's, and the camera says so.
    double = write_calibration(tmp_path / "double.toml", 320, 240)
    with camera(
        router,
        site,
        "--source",
        str(video),
        "--loop",
        "--fps",
        "20",
        "--calibration",
        str(tmp_path / "double.toml"),
    ) as (
        _,
        watch,
    ):
        info = watch.infos.get(timeout=60)
        warning = watch.log_until("CameraInfo scaled by 0.5")
    assert warning.level == "warning"
    assert (info.width_px, info.fx_px, info.fy_px) == (160, double.fx_px / 2, double.fy_px / 2)
    assert (
        info.cx_px == pytest.approx((double.cx_px + 0.5) / 2 - 0.5) and info.distortion == double.distortion
    )


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_without_a_calibration_the_camera_says_it_guesses(router, site, tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video)
    with camera(router, site, "--source", str(video), "--loop") as (_, watch):
        info = watch.infos.get(timeout=60)
        line = watch.log_until("no --calibration")
    assert line.level == "warning" and "guesses a focal length" in line.text
    assert (info.fx_px, info.distortion) == (160.0, [])


@pytest.mark.integration
def test_a_calibration_of_another_aspect_stops_the_camera_clearly(router, site, tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video)
    write_calibration(tmp_path / "wide.toml", 1280, 720)
    result = llmdrone(
        "actor", "camera", "--source", str(video), "--calibration", str(tmp_path / "wide.toml"),
        "--connect", router, "--site", site, timeout=60,
    )  # fmt: skip
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert (
        "the calibration is for 1280x720 images but the camera gives 160x120, another aspect ratio"
        in result.stderr
    )
    bad = llmdrone(
        "actor", "camera", "--calibration", str(tmp_path / "none.toml"), "--connect", router, "--site", site
    )
    assert bad.returncode != 0 and "cannot read the calibration file" in bad.stderr


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_a_stream_that_comes_and_goes_is_said_and_retried(router, site):
    images = [np.full((120, 160, 3), 40 * i, np.uint8) for i in range(5)]
    server = MjpegServer(images, fps=20)  # not serving yet: the stream refuses
    options = ("--source", server.url, "--fps", "10", "--retry-s", "0.5", "--timeout-s", "2")
    try:
        with camera(router, site, *options) as (process, watch):
            refused = watch.log_until(f"cannot open stream {server.url}", timeout=60)
            assert refused.level == "error" and "retrying every 0.5 s" in refused.text
            assert watch.answers() and process.poll() is None and watch.frames.empty()
            server.start()
            assert watch.log_until("is back").level == "info"
            first = watch.fresh_frame()
            assert (first.width_px, first.height_px) == (160, 120)
            server.stop()
            lost = watch.log_until(f"stream {server.url} stopped giving frames")
            assert lost.level == "error"
            assert watch.answers() and process.poll() is None
            server.start()
            watch.log_until("is back")
            assert watch.fresh_frame().seq > first.seq
            process.terminate()
            assert process.wait(20) == 0
    finally:
        server.stop()


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_a_looping_video_that_vanishes_is_waited_for(router, site, tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video, frames=4)
    with camera(router, site, "--source", str(video), "--loop", "--fps", "20", "--retry-s", "0.3") as (
        process,
        watch,
    ):
        watch.frames.get(timeout=60)
        video.rename(tmp_path / "away.avi")
        gone = watch.log_until("can no longer be opened")
        assert gone.level == "error" and f"video {video}" in gone.text
        assert watch.answers() and process.poll() is None
        (tmp_path / "away.avi").rename(video)
        watch.log_until("is back")
        watch.fresh_frame()
        process.terminate()
        assert process.wait(20) == 0
