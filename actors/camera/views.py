"""Where `camera calibrate` finds its views: a folder of images, a video file sampled over its
length, or a live source, from which it takes a view every --every-s that shows the board
somewhere new."""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from llmdrone.actors.camera.board import Detector, View
from llmdrone.actors.camera.source import Reopener, Source, quiet_backends
from llmdrone.base.errors import LlmDroneError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}


class ViewsError(LlmDroneError):
    """The views cannot be read at all: no such folder, no images, a video OpenCV cannot open."""


def gray(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def views(args: argparse.Namespace, detector: Detector, count: int) -> Iterator[tuple[str, np.ndarray]]:
    """The images of --images, --video or --source, each with a label to print: count views from
    a live source, or frames enough for count views from a video."""
    if args.images:
        yield from from_folder(args.images)
    elif args.video:
        yield from from_video(args.video, count)
    else:
        yield from from_live(args, detector, count)


def from_folder(folder: Path) -> Iterator[tuple[str, np.ndarray]]:
    if not folder.is_dir():
        raise ViewsError(f"{folder} is not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ViewsError(f"{folder} holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    print(f"looking for the board in {len(files)} images of {folder}", flush=True)
    for path in files:
        image = cv2.imread(str(path))
        if image is None:
            print(f"  {path.name}: not an image OpenCV can read; skipped")
            continue
        yield path.name, image


def from_video(path: Path, views: int) -> Iterator[tuple[str, np.ndarray]]:
    """Frames spread over a video: about three for each view wanted, as some lack the board."""
    source = Source(str(path))
    if source.kind != "file" or not source.open():
        raise ViewsError(f"cannot open {path} (no such file, or not a video OpenCV can read)")
    assert source.capture is not None
    count = int(source.capture.get(cv2.CAP_PROP_FRAME_COUNT))
    stride = max(1, count // (3 * views))
    every = f", every {stride}th" if stride > 1 else ""
    print(f"looking for the board in {path}" + (f", {count} frames{every}" if count > 0 else ""), flush=True)
    index = 0
    try:
        while source.grab():
            if index % stride == 0 and (image := source.retrieve()) is not None:
                yield f"frame {index}", image
            index += 1
    finally:
        source.release()


def from_live(args: argparse.Namespace, detector: Detector, wanted: int) -> Iterator[tuple[str, np.ndarray]]:
    """Views of a live source, one every --every-s that shows the board somewhere new."""
    quiet_backends()
    source = Source(args.source, size=args.size)
    reopener = Reopener(source, 2.0, lambda level, text: print(f"  {level}: {text}", flush=True), _sleep)
    print(
        f"taking {wanted} views of the board from {source.label}, one every {args.every_s:g} s: move it "
        "near and far, to every part of the image, and tilt it (Ctrl-C to stop and use what was taken)",
        flush=True,
    )
    taken: list[np.ndarray] = []
    last: View | None = None
    due = time.monotonic() + args.every_s
    said_none = 0.0
    try:
        while len(taken) < wanted:
            if not source.is_open and not reopener.open():
                break
            if not source.grab():
                reopener.lost("stopped giving frames")
                continue
            if time.monotonic() < due:
                continue
            image = source.retrieve()
            if image is None:
                continue
            due = time.monotonic() + args.every_s
            view = detector.find(gray(image))
            if view is None:
                if time.monotonic() - said_none > 3:
                    print("  no board in view", flush=True)
                    said_none = time.monotonic()
                continue
            diagonal = float(np.hypot(image.shape[0], image.shape[1]))
            if last is not None and _moved(last, view) < 0.02 * diagonal:
                print("  the board has not moved: move it to a new place or angle", flush=True)
                continue
            last = view
            taken.append(image)
            print(f"  view {len(taken)}/{wanted}: {len(view.image_points)} corners", flush=True)
            yield f"view {len(taken)}", image
    except KeyboardInterrupt:
        print(f"  stopped with {len(taken)} views", flush=True)
    finally:
        source.release()


def _moved(a: View, b: View) -> float:
    """How far the corners that two views share moved in the image, on average (px)."""
    where = {tuple(o): i for o, i in zip(a.object_points.tolist(), a.image_points, strict=True)}
    shifts = [
        float(np.hypot(*(i - where[tuple(o)])))
        for o, i in zip(b.object_points.tolist(), b.image_points, strict=True)
        if tuple(o) in where
    ]
    return float(np.mean(shifts)) if len(shifts) >= 4 else float("inf")


def _sleep(seconds: float) -> bool:
    time.sleep(seconds)
    return True
