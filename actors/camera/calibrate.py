"""Find a camera's intrinsics and distortion from views of a checkerboard or a ChArUco board, and
write them to a calibration file for the camera actor's --calibration.

The views come from a folder of images (--images DIR), a video file (--video FILE, sampled over its
length), or a live source (--source 0 for a device, or a stream URL), from which it takes --views
views, one every --every-s seconds while you move the board around: near and far, in every part
of the image, tilted up to about 45 degrees. Name the board: --checkerboard COLSxROWS counts its
inner corners (a board of 10x7 squares is 9x6), --charuco COLSxROWS its squares; --square-mm is
the printed square's side (it sets the scale of the board's poses, not the intrinsics). It prints
the RMS reprojection error (under 0.5 px is good) and the views it used, and refuses with exit
code 1 when fewer than --min-views views show the board.

`--print-board FILE.png` writes the board to print at 100% scale (--dpi), to make one; measure a
printed square and give that as --square-mm.
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from llmdrone.actors.camera.source import size_type
from llmdrone.base.errors import LlmDroneError

if TYPE_CHECKING:
    from llmdrone.actors.camera.board import Board, View

DEFAULT_VIEWS = {"live": 20, "video": 40}


class CalibrateError(LlmDroneError):
    def __init__(self, text: str, code: int) -> None:
        super().__init__(text)
        self.code = code


def _grid(text: str) -> tuple[int, int]:
    from llmdrone.actors.camera.board import grid_size

    try:
        return grid_size(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not COLSxROWS, e.g. 9x6 (each at least 2)") from None


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number above 0")
    return value


def _count(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number above 0")
    return int(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    views = parser.add_argument_group("views (one of)")
    given = views.add_mutually_exclusive_group()
    given.add_argument("--images", type=Path, metavar="DIR", help="a folder of images of the board")
    given.add_argument("--video", type=Path, metavar="FILE", help="a video file of the board moving")
    given.add_argument(
        "--source", metavar="SRC", help="a live source: an OpenCV device index (0) or a stream URL"
    )
    views.add_argument(
        "--views",
        type=_count,
        default=None,
        help=f"views to take from a live source (default {DEFAULT_VIEWS['live']}), or at most to "
        f"use from a video (default {DEFAULT_VIEWS['video']})",
    )
    views.add_argument(
        "--size",
        type=size_type,
        default=None,
        metavar="WxH",
        help="image size to ask a live device for: the size the camera will run at",
    )
    views.add_argument(
        "--every-s", type=_positive, default=1.0, help="seconds between views of a live source (default 1)"
    )
    views.add_argument(
        "--min-views",
        type=_count,
        default=8,
        help="fewest views with the board to calibrate from (default 8)",
    )
    board = parser.add_argument_group("board (one of)")
    kind = board.add_mutually_exclusive_group(required=True)
    kind.add_argument("--checkerboard", type=_grid, metavar="COLSxROWS", help="inner corners, e.g. 9x6")
    kind.add_argument("--charuco", type=_grid, metavar="COLSxROWS", help="squares, e.g. 7x5")
    board.add_argument("--square-mm", type=_positive, default=25.0, help="a square's side (default 25)")
    board.add_argument(
        "--marker-mm", type=_positive, default=None, help="a ChArUco marker's side (default 0.75 of a square)"
    )
    board.add_argument(
        "--dictionary", default=None, help="a ChArUco board's ArUco dictionary (default 5X5_100)"
    )
    out = parser.add_argument_group("output")
    out.add_argument("--name", default="camera", help="the camera's name in the file (default camera)")
    out.add_argument(
        "-o", "--output", type=Path, default=None, help="the calibration file (default NAME-calibration.toml)"
    )
    out.add_argument("--fix-k3", action="store_true", help="keep k3 at 0 (for a lens with little distortion)")
    out.add_argument("--draw", type=Path, metavar="DIR", help="write each view used, its corners drawn")
    out.add_argument(
        "--print-board", type=Path, metavar="FILE.png", help="write the board as an image to print, and stop"
    )
    out.add_argument("--dpi", type=_positive, default=300.0, help="the printer's dots per inch (default 300)")


def main(args: argparse.Namespace) -> int:
    from llmdrone.actors.camera.views import ViewsError

    try:
        return _main(args)
    except CalibrateError as exc:
        print(f"calibrate: {exc}", file=sys.stderr)
        return exc.code
    except ViewsError as exc:
        print(f"calibrate: {exc}", file=sys.stderr)
        return 2


def _main(args: argparse.Namespace) -> int:
    from llmdrone.actors.camera.board import DEFAULT_DICTIONARY, DICTIONARIES, Board

    cols, rows = args.checkerboard or args.charuco
    dictionary = (args.dictionary or DEFAULT_DICTIONARY).upper().removeprefix("DICT_")
    if args.charuco and dictionary not in DICTIONARIES:
        raise CalibrateError(f"no ArUco dictionary {args.dictionary!r}: one of {', '.join(DICTIONARIES)}", 2)
    marker_mm = args.marker_mm or 0.75 * args.square_mm
    if args.charuco and marker_mm >= args.square_mm:
        raise CalibrateError(f"--marker-mm {marker_mm:g} must be less than --square-mm {args.square_mm:g}", 2)
    board = Board(
        "checkerboard" if args.checkerboard else "charuco",
        cols,
        rows,
        args.square_mm,
        marker_mm if args.charuco else 0.0,
        dictionary if args.charuco else DEFAULT_DICTIONARY,
    )
    if args.print_board:
        width, height, square = board.write_png(args.print_board, args.dpi)
        print(
            f"wrote {args.print_board}: the {board.describe()}, {width:.0f} x {height:.0f} mm with "
            f"{square:.2f} mm squares at {args.dpi:g} dpi. Print it at 100% scale (no fit to page), "
            "glue it flat, and measure a square: give that as --square-mm"
        )
        if not (args.images or args.video or args.source):
            return 0
    if not (args.images or args.video or args.source):
        raise CalibrateError("give the views: --images DIR, --video FILE or --source SRC", 2)
    if args.source:
        from llmdrone.actors.camera.source import kind_of

        if kind_of(args.source) == "file":
            raise CalibrateError(
                f"--source takes a device or a stream URL; for a video file, give --video {args.source}", 2
            )
    return calibrate(args, board)


def calibrate(args: argparse.Namespace, board: Board) -> int:
    import cv2

    from llmdrone.actors.camera.views import gray, views

    detector = board.detector()
    found: list[tuple[str, View, np.ndarray | None]] = []  # images kept only to draw them
    size: tuple[int, int] | None = None
    seen = 0
    for label, image in views(
        args, detector, args.views or DEFAULT_VIEWS["live" if args.source else "video"]
    ):
        seen += 1
        if size is None:
            size = (image.shape[1], image.shape[0])
        elif (image.shape[1], image.shape[0]) != size:
            print(
                f"  {label}: {image.shape[1]}x{image.shape[0]}, not {size[0]}x{size[1]} as the first; skipped"
            )
            continue
        view = detector.find(gray(image))
        if view is not None:
            found.append((label, view, image if args.draw else None))
        if not args.source:
            state = f"board found, {len(view.image_points)} corners" if view else "no board"
            print(f"  {label}: {state}", flush=True)
    if size is None:
        raise CalibrateError(f"no images in {args.images or args.video or args.source}", 2)
    if args.video and len(found) > (args.views or DEFAULT_VIEWS["video"]):
        keep = np.linspace(0, len(found) - 1, args.views or DEFAULT_VIEWS["video"]).round().astype(int)
        found = [found[i] for i in sorted(set(keep))]
    if len(found) < args.min_views and len(found) == seen:
        raise CalibrateError(
            f"{seen} views, all with the board, and calibrating needs at least {args.min_views} "
            "(--min-views): give more views, of the board in other places and at other angles",
            1,
        )
    if len(found) < args.min_views:
        raise CalibrateError(
            f"only {len(found)} of {seen} views show the {board.describe()}; calibrating needs at least "
            f"{args.min_views} (--min-views). Check that the board's size is given right (--checkerboard "
            "counts inner corners: a board of 10x7 squares is 9x6), and that the whole board is in view, "
            "sharp and evenly lit",
            1,
        )
    object_points = [v.object_points for _, v, _ in found]
    image_points = [v.image_points for _, v, _ in found]
    flags = cv2.CALIB_FIX_K3 if args.fix_k3 else 0
    print(f"calibrating from {len(found)} views of {size[0]}x{size[1]} ...", flush=True)
    rms, matrix, coefficients, _, _, deviations, _, per_view = cv2.calibrateCameraExtended(
        object_points, image_points, size, np.eye(3), np.zeros(5), flags=flags
    )
    distortion = [float(k) for k in np.asarray(coefficients).ravel()[:5]]
    fx, fy, cx, cy = float(matrix[0, 0]), float(matrix[1, 1]), float(matrix[0, 2]), float(matrix[1, 2])
    sd = deviations.ravel()
    print(
        f"RMS reprojection error {rms:.3f} px over {len(found)} views "
        f"({sum(len(p) for p in image_points)} corners)"
    )
    print(
        f"  fx {fx:.2f} ± {sd[0]:.2f}  fy {fy:.2f} ± {sd[1]:.2f}  "
        f"cx {cx:.2f} ± {sd[2]:.2f}  cy {cy:.2f} ± {sd[3]:.2f} px"
    )
    print("  distortion k1, k2, p1, p2, k3: " + ", ".join(f"{k:.5f}" for k in distortion))
    worst = sorted(zip(per_view.ravel(), (label for label, _, _ in found), strict=True), reverse=True)[:3]
    print("  worst views: " + ", ".join(f"{label} {error:.3f} px" for error, label in worst))
    if rms > 1.0:
        print("  an RMS above 1 px says some views are blurred or the board is not flat: drop the worst")
    from llmdrone.actors.camera.calibration import Calibration

    output = args.output or Path(f"{args.name}-calibration.toml")
    Calibration(
        camera=args.name,
        width_px=size[0],
        height_px=size[1],
        fx_px=fx,
        fy_px=fy,
        cx_px=cx,
        cy_px=cy,
        distortion=distortion,
        rms_px=float(rms),
        views=len(found),
        date=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        board=board.fields(),
    ).save(output)
    if args.draw:
        _draw(args.draw, board, found)
    print(f"wrote {output}; run the camera with --calibration {output}")
    return 0


def _draw(folder: Path, board: Board, found: list[tuple[str, View, np.ndarray | None]]) -> None:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    for n, (label, view, image) in enumerate(found):
        assert image is not None
        drawn = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        for x, y in view.image_points:
            cv2.circle(drawn, (round(float(x)), round(float(y))), 4, (0, 0, 255), 1, cv2.LINE_AA)
        cv2.putText(drawn, label, (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 255, 0), 2)
        cv2.imwrite(str(folder / f"view-{n:03d}.png"), drawn)
    print(f"wrote {len(found)} views with their corners drawn to {folder}")
