"""Where a camera's images come from: an OpenCV device, a stream URL or a video file, opened
through cv2.VideoCapture, and opened again when it goes away, at a bounded rate, forever."""

from __future__ import annotations

import argparse
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

Kind = Literal["device", "stream", "file"]
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")

REMIND_EVERY_S = 60.0
"""While a source stays away, how often its status is said again (for viewers that come late)."""


def quiet_backends() -> None:
    """Leave saying why a source is away to the Reopener: OpenCV's and FFmpeg's own warnings would
    repeat at every try. Call before the first capture; OPENCV_FFMPEG_LOGLEVEL=16 in the
    environment shows FFmpeg's errors (a refused login, a wrong path) again."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")  # AV_LOG_FATAL
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


def kind_of(spec: str) -> Kind:
    """A device index (0) or a device path (/dev/video0), a URL (rtsp://, http://, ...) or a file."""
    if spec.isdigit() or spec.startswith("/dev/video"):
        return "device"
    if _URL.match(spec):
        return "stream"
    return "file"


def size_type(text: str) -> tuple[int, int]:
    """An argparse type: WIDTHxHEIGHT in pixels."""
    found = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not found or min(int(found[1]), int(found[2])) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size: write WIDTHxHEIGHT, e.g. 1280x720")
    return int(found[1]), int(found[2])


class Source:
    """One cv2.VideoCapture at a time over a source that may come and go."""

    def __init__(self, spec: str, size: tuple[int, int] | None = None, timeout_s: float = 5.0) -> None:
        self.spec = spec
        self.kind = kind_of(spec)
        self.size = size
        """The image size to ask a device for (streams and files give what they have)."""
        self.timeout_s = timeout_s
        """How long a stream may take to open, or to give its next frame, before it counts as gone."""
        self.capture: cv2.VideoCapture | None = None

    @property
    def live(self) -> bool:
        """A device or a stream runs on whether or not it is read; a file waits for its reader."""
        return self.kind != "file"

    @property
    def label(self) -> str:
        return {"device": "camera", "stream": "stream", "file": "video"}[self.kind] + f" {self.spec}"

    @property
    def is_open(self) -> bool:
        return self.capture is not None

    def open(self) -> bool:
        """Open the source (again); False when it is not there."""
        self.release()
        if self.kind == "device":
            capture = cv2.VideoCapture(int(self.spec) if self.spec.isdigit() else self.spec)
            if capture.isOpened() and self.size is not None:
                capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.size[0])
                capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size[1])
        elif self.kind == "stream":
            timeout_ms = round(self.timeout_s * 1000)
            capture = cv2.VideoCapture(
                self.spec,
                cv2.CAP_FFMPEG,
                [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, timeout_ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms],
            )
        else:
            if not Path(self.spec).is_file():
                return False
            capture = cv2.VideoCapture(self.spec)
        if not capture.isOpened():
            capture.release()
            return False
        self.capture = capture
        return True

    def grab(self) -> bool:
        """Take the next frame off the source without decoding it; False when none came."""
        return self.capture is not None and bool(self.capture.grab())

    def retrieve(self) -> np.ndarray | None:
        """The frame grab() took, decoded; None when it cannot be."""
        if self.capture is None:
            return None
        ok, image = self.capture.retrieve()
        return image if ok and image is not None and image.size else None

    def read(self) -> np.ndarray | None:
        return self.retrieve() if self.grab() else None

    def release(self) -> None:
        if self.capture is not None:
            self.capture.release()
            self.capture = None


class Reopener:
    """Opens a source until it opens or `keep_going()` says stop: one try at most every `every_s`
    however it fails (failing to open, or opening and then giving nothing), and no end to the tries.
    An outage is said once at error level through `say`, again at warning level every
    REMIND_EVERY_S while it lasts, and its end at info level."""

    def __init__(
        self,
        source: Source,
        every_s: float,
        say: Callable[[str, str], None],
        sleep: Callable[[float], bool],
    ) -> None:
        self.source = source
        self.every_s = every_s
        self.say = say
        self.sleep = sleep
        """Sleeps, and says whether to keep going (Actor.sleep)."""
        self._last_try = -float("inf")
        self._down_since: float | None = None
        self._reminded = 0.0

    def lost(self, why: str) -> None:
        """The open source stopped giving frames."""
        self.source.release()
        if self._down_since is None:
            self._down_since = self._reminded = time.monotonic()
            self.say("error", f"{self.source.label} {why}; retrying every {self.every_s:g} s")

    def open(self) -> bool:
        """Open the source, retrying; False only when told to stop."""
        while True:
            wait = self._last_try + self.every_s - time.monotonic()
            if wait > 0 and not self.sleep(wait):
                return False
            self._last_try = time.monotonic()
            if self.source.open():
                if self._down_since is not None:
                    self.say(
                        "info", f"{self.source.label} is back after {self._last_try - self._down_since:.0f} s"
                    )
                    self._down_since = None
                return True
            now = time.monotonic()
            if self._down_since is None:
                self._down_since = self._reminded = now
                self.say(
                    "error",
                    f"cannot open {self.source.label}{_why_not(self.source)}; "
                    f"retrying every {self.every_s:g} s",
                )
            elif now - self._reminded >= REMIND_EVERY_S:
                self._reminded = now
                self.say(
                    "warning",
                    f"still cannot open {self.source.label}, "
                    f"for {now - self._down_since:.0f} s now; retrying",
                )
            if not self.sleep(0):
                return False


def _why_not(source: Source) -> str:
    if source.kind == "device":
        return " (no such device, or another program holds it)"
    if source.kind == "stream":
        return f" (refused, unreachable, or nothing within {source.timeout_s:g} s)"
    if not Path(source.spec).exists():
        return " (no such file)"
    return " (not a video OpenCV can read)"
