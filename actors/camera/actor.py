"""The camera actor: publishes JPEG frames and its CameraInfo from an OpenCV device, a stream URL
or a video file.

A device or a stream that goes away (unplugged, a network cut, a server restarted) is said on the
camera's log topic at error level and opened again, at most once every --retry-s, until it is back
or the actor is stopped. A video file plays at --fps, once or (--loop) again and again; one that
vanishes while it loops is treated the same way. With --calibration, CameraInfo carries the file's
intrinsics and distortion, scaled when the source gives images of another size of the same aspect
ratio; another aspect ratio is an error that stops the actor.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from llmdrone.actors.camera.calibration import Calibration, CalibrationError
from llmdrone.actors.camera.source import Reopener, Source, quiet_backends, size_type
from llmdrone.actors.runtime import Actor
from llmdrone.schemas import keys
from llmdrone.schemas.messages import CameraInfo, Frame

INFO_EVERY_S = 1.0
"""How often CameraInfo is published again, for subscribers that come late."""


def _quality(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 100:
        raise argparse.ArgumentTypeError(f"JPEG quality is 1 to 100, not {value}")
    return value


def _positive(what: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        value = float(text)
        if not (value > 0 and math.isfinite(value)):
            raise argparse.ArgumentTypeError(f"{what} must be above 0, not {text}")
        return value

    parse.__name__ = what  # argparse names the type in its error for a value float() refuses
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--source",
        default="0",
        help="an OpenCV device index (0) or path (/dev/video0), a stream URL (rtsp://, http://, "
        "...) or a video file (default 0)",
    )
    parser.add_argument(
        "--fps", type=_positive("fps"), default=10.0, help="frames per second to publish (default 10)"
    )
    parser.add_argument(
        "--name",
        default=None,
        help="camera name put in every frame (default: the instance's name with --instance, else camera)",
    )
    parser.add_argument("--loop", action="store_true", help="restart a video file at its end")
    parser.add_argument(
        "--jpeg-quality", type=_quality, default=90, metavar="1-100", help="JPEG quality (default 90)"
    )
    parser.add_argument(
        "--size",
        type=size_type,
        default=None,
        metavar="WxH",
        help="image size to ask a device for (default: the calibration's size, else the device's own)",
    )
    intrinsics = parser.add_mutually_exclusive_group()
    intrinsics.add_argument(
        "--calibration",
        type=Path,
        default=None,
        metavar="FILE",
        help="a calibration file of `llmdrone camera calibrate`: its intrinsics and distortion go "
        "out as CameraInfo",
    )
    intrinsics.add_argument(
        "--focal-px",
        type=_positive("focal length"),
        default=None,
        help="with no calibration, the focal length in pixels for CameraInfo (default: the image "
        "width, a 53 degree lens)",
    )
    parser.add_argument(
        "--retry-s",
        type=_positive("retry interval"),
        default=2.0,
        help="seconds between tries to open a source that went away (default 2)",
    )
    parser.add_argument(
        "--timeout-s",
        type=_positive("timeout"),
        default=5.0,
        help="seconds a stream may take to open or to give a frame before it counts as gone (default 5)",
    )


class Streamer:
    """Reads a source and publishes its frames and CameraInfo at the set rate."""

    def __init__(
        self, actor: Actor, args: argparse.Namespace, source: Source, calibration: Calibration | None
    ):
        self.actor = actor
        self.args = args
        self.source = source
        self.calibration = calibration
        self.reopener = Reopener(source, args.retry_s, actor.log, actor.sleep)
        self.seq = 0
        self._size: tuple[int, int] | None = None
        self._info_at = -math.inf
        self._intrinsics: Calibration | None = None

    def run(self) -> None:
        period = 1 / self.args.fps
        due = time.monotonic()
        frames_of_file = 0
        while not self.actor.stopping:
            if not self.source.is_open:
                if not self.reopener.open():
                    return
                frames_of_file = 0
                continue
            if self.source.live:
                # A live source is read as fast as it gives frames, so that what goes out is its
                # newest, and only the frames due are decoded.
                if not self.source.grab():
                    self.reopener.lost("stopped giving frames")
                    continue
                if time.monotonic() < due:
                    continue
                image = self.source.retrieve()
                if image is None:
                    continue
            else:
                image = self.source.read()
                if image is None:
                    if self.args.loop and frames_of_file:
                        # Opened again from its start rather than rewound, so that a file that
                        # has gone is noticed and waited for.
                        frames_of_file = 0
                        if not self.source.open():
                            self.reopener.lost("can no longer be opened to play it again")
                        continue
                    if frames_of_file == 0:
                        self.reopener.lost("gives no frames")
                        continue
                    self.actor.log(
                        "warning",
                        f"{self.source.label} ended after {frames_of_file} frames (--loop repeats it)",
                    )
                    while self.actor.sleep(0.5):
                        pass
                    return
                frames_of_file += 1
                if not self.actor.sleep(max(0.0, due - time.monotonic())):
                    return
            self.publish(image)
            due = max(due + period, time.monotonic() - period)

    def publish(self, image: np.ndarray) -> None:
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.args.jpeg_quality])
        if not ok:
            return
        self.seq += 1
        height, width = image.shape[:2]
        stamp = time.time_ns()
        self.actor.publish(
            keys.CAMERA_FRAME,
            Frame(
                stamp_ns=stamp,
                camera=self.args.name,
                seq=self.seq,
                format="jpeg",
                width_px=width,
                height_px=height,
                data=memoryview(jpeg.tobytes()),
            ),
        )
        now = time.monotonic()
        if (width, height) != self._size:
            self._size = (width, height)
            asked = self.source.size
            if self.source.kind == "device" and asked is not None and asked != (width, height):
                self.actor.log(
                    "warning",
                    f"asked {self.source.label} for {asked[0]}x{asked[1]} images; it gives {width}x{height}",
                )
            self._intrinsics = self._fit(width, height)
        elif now - self._info_at < INFO_EVERY_S:
            return
        self._info_at = now
        self.actor.publish(keys.CAMERA_INFO, self._info(stamp, width, height))

    def _fit(self, width: int, height: int) -> Calibration | None:
        """The calibration for images of this size; logs what it does."""
        if self.calibration is None:
            return None
        try:
            fitted = self.calibration.for_size(width, height)
        except CalibrationError as exc:
            self.actor.log("error", f"{self.args.calibration}: {exc}")
            raise SystemExit(f"camera: {self.args.calibration}: {exc}") from None
        if fitted is not self.calibration:
            c = self.calibration
            self.actor.log(
                "warning",
                f"{self.args.calibration} is for {c.width_px}x{c.height_px} images, the camera gives "
                f"{width}x{height}: CameraInfo scaled by {width / c.width_px:.3g} (calibrate at this "
                "size for the best accuracy)",
            )
        return fitted

    def _info(self, stamp: int, width: int, height: int) -> CameraInfo:
        if self._intrinsics is not None:
            return self._intrinsics.camera_info(stamp, self.args.name)
        focal = self.args.focal_px or float(width)
        return CameraInfo(
            stamp_ns=stamp,
            camera=self.args.name,
            width_px=width,
            height_px=height,
            fx_px=focal,
            fy_px=focal,
            cx_px=width / 2,
            cy_px=height / 2,
        )


def run(actor: Actor, args: argparse.Namespace) -> None:
    actor.stop_on_signals()
    args.name = args.name or keys.camera_name(actor.name)
    calibration = None
    if args.calibration is not None:
        try:
            calibration = Calibration.load(args.calibration)
        except CalibrationError as exc:
            raise SystemExit(f"camera: {exc}") from None
    quiet_backends()
    size = args.size
    if size is None and calibration is not None:
        size = (calibration.width_px, calibration.height_px)
    source = Source(args.source, size=size, timeout_s=args.timeout_s)
    if source.kind == "file" and not source.open():
        raise SystemExit(
            f"camera: cannot open {args.source!r} (no such file, or not a video OpenCV can read)"
        )
    if calibration is not None:
        actor.log(
            "info",
            f"camera intrinsics from {args.calibration}: {calibration.width_px}x{calibration.height_px}, "
            f"fx {calibration.fx_px:.1f} px, RMS {calibration.rms_px:.3f} px, {len(calibration.distortion)} "
            "distortion coefficients",
        )
    else:
        focal = f"{args.focal_px:g} px" if args.focal_px else "the image width in pixels (a 53 degree lens)"
        actor.log(
            "warning",
            f"no --calibration: CameraInfo guesses a focal length of {focal} and no distortion; "
            "`llmdrone camera calibrate` makes a calibration file",
        )
    actor.log("info", f"streaming {source.label} at {args.fps:g} fps")
    actor.log("info", "camera ready")
    try:
        Streamer(actor, args, source, calibration).run()
    finally:
        source.release()
    # Said before the session closes, so that a stop that hangs shows on which side of it.
    actor.log("info", "stopping")
    actor.close()
