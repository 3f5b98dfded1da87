"""The camera actor: publishes JPEG frames and its CameraInfo from an OpenCV device or a video."""

from __future__ import annotations

import argparse
import time

import cv2

from llmdrone.actors.runtime import Actor
from llmdrone.schemas import keys
from llmdrone.schemas.messages import CameraInfo, Frame


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--source", default="0", help="an OpenCV device index or a video file path (default 0)"
    )
    parser.add_argument("--fps", type=float, default=10.0, help="frames per second to publish")
    parser.add_argument("--name", default="camera", help="camera name put in every frame")
    parser.add_argument("--loop", action="store_true", help="restart a video file at its end")
    parser.add_argument(
        "--focal-px",
        type=float,
        default=0.0,
        help="focal length in pixels for CameraInfo (default: the image width, a 53 degree lens)",
    )
    parser.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality, 1 to 100")


REOPEN_EVERY_S = 2.0


def open_source(source: str) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not capture.isOpened() and not source.isdigit():
        raise SystemExit(f"camera: cannot open {source!r} (no such file, or not a video OpenCV can read)")
    return capture


def open_device(actor: Actor, source: str) -> cv2.VideoCapture | None:
    """A device that is not there (yet, or any more) is retried until it is, or the actor stops."""
    warned = False
    while not actor.stopping:
        capture = open_source(source)
        if capture.isOpened():
            if warned:
                actor.log("info", f"camera {source} is back")
            return capture
        if not warned:
            actor.log(
                "error", f"cannot open camera {source}: no such device; retrying every {REOPEN_EVERY_S:g} s"
            )
            warned = True
        actor.sleep(REOPEN_EVERY_S)
    return None


def run(actor: Actor, args: argparse.Namespace) -> None:
    actor.stop_on_signals()
    is_file = not args.source.isdigit()
    capture = open_source(args.source) if is_file else open_device(actor, args.source)
    seq = 0
    actor.log("info", f"camera streaming {args.source} at {args.fps:g} fps")
    while capture is not None and not actor.stopping:
        ok, image = capture.read()
        if not ok:
            if is_file and args.loop:
                capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
                continue
            if is_file:
                actor.log("warning", f"{args.source} gave no more frames")
                break
            actor.log("error", f"camera {args.source} stopped giving frames; reopening it")
            capture.release()
            capture = open_device(actor, args.source)
            continue
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, args.jpeg_quality])
        if not ok:
            continue
        seq += 1
        height, width = image.shape[:2]
        stamp = time.time_ns()
        actor.publish(
            keys.CAMERA_FRAME,
            Frame(
                stamp_ns=stamp,
                camera=args.name,
                seq=seq,
                format="jpeg",
                width_px=width,
                height_px=height,
                data=memoryview(jpeg.tobytes()),
            ),
        )
        if (seq - 1) % max(1, round(args.fps)) == 0:
            focal = args.focal_px or float(width)
            actor.publish(
                keys.CAMERA_INFO,
                CameraInfo(
                    stamp_ns=stamp,
                    camera=args.name,
                    width_px=width,
                    height_px=height,
                    fx_px=focal,
                    fy_px=focal,
                    cx_px=width / 2,
                    cy_px=height / 2,
                ),
            )
        actor.sleep(1 / args.fps)
    actor.close()
