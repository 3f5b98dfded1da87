"""The block detector: YOLOv8n run through onnxruntime, or a classical fallback by colour.

Neither needs torch nor ultralytics. Both take a BGR frame and, optionally, a region of interest
(workarea.work_area_roi: the printed pad and the supply), and give boxes in the frame's
pixels. The shipped model (models/blocks.onnx, see models/README.md) was trained on work-area
crops: give it the work area for blocks at the size it learnt them, from the pad's homography as
`work_area_roi(layout, homography_projector(pose.image_to_pad), (width, height))`. A tighter
region, such as the box between the tag centres, shows it blocks larger than it learnt: on sim
frames its precision fell from 0.99 to 0.61 there.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from llmdrone.actors.vision.workarea import Roi
from llmdrone.base.errors import LlmDroneError

MODEL_PATH = Path(__file__).resolve().parent / "models" / "blocks.onnx"
SCORE_THRESHOLD = 0.25
IOU_THRESHOLD = 0.5
LETTERBOX_GREY = 114
BLOB_FILL = 0.85
"""A block's blob covers about this share of block_px squared."""
MAX_BLOCKS_A_BLOB = 6
"""Ultralytics pads letterboxed images with this grey."""
Image = npt.NDArray[np.uint8]


class DetectorError(LlmDroneError):
    """A detector that cannot be made: a missing or broken model file."""


@dataclass(frozen=True)
class Detection:
    x0: float
    y0: float
    x1: float
    y1: float
    """The box in image pixels, x1 and y1 past its right and bottom edges."""
    score: float

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    @property
    def box(self) -> tuple[float, float, float, float]:
        return (self.x0, self.y0, self.x1, self.y1)


class BlockDetector(Protocol):
    name: str

    def detect(self, bgr: Image, roi: Roi | None = None) -> list[Detection]:
        """The blocks in a BGR frame, in the frame's pixels; only those within roi when given."""
        ...


def _crop(bgr: Image, roi: Roi | None) -> tuple[Image, int, int]:
    if roi is None:
        return bgr, 0, 0
    h, w = bgr.shape[:2]
    x0, y0 = max(0, int(roi[0])), max(0, int(roi[1]))
    x1, y1 = min(w, int(roi[2])), min(h, int(roi[3]))
    if x1 <= x0 or y1 <= y0:
        return bgr[0:0, 0:0], x0, y0
    return bgr[y0:y1, x0:x1], x0, y0


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the model's square input: scaled by `scale`, then padded."""

    scale: float
    left: int
    top: int


def letterbox(bgr: Image, size: int) -> tuple[Image, Letterbox]:
    """Fit an image into size x size as ultralytics' LetterBox does (centred, grey padding)."""
    h, w = bgr.shape[:2]
    r = min(size / h, size / w)
    new_w, new_h = round(w * r), round(h * r)
    resized = (
        bgr if (new_w, new_h) == (w, h) else cv2.resize(bgr, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    )
    dw, dh = (size - new_w) / 2, (size - new_h) / 2
    top, bottom = round(dh - 0.1), round(dh + 0.1)
    left, right = round(dw - 0.1), round(dw + 0.1)
    grey = (LETTERBOX_GREY,) * 3
    out = np.asarray(
        cv2.copyMakeBorder(resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=grey), np.uint8
    )
    return out, Letterbox(r, left, top)


def nms(boxes: npt.NDArray[np.float32], scores: npt.NDArray[np.float32], iou: float) -> list[int]:
    """Indices of the boxes (x0, y0, x1, y1) that non-maximum suppression keeps, best first."""
    if not len(boxes):
        return []
    xywh = np.column_stack([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]]).astype(np.float32)
    kept = cv2.dnn.NMSBoxes(xywh.tolist(), scores.astype(np.float32).tolist(), 0.0, iou)
    return [int(i) for i in np.asarray(kept).reshape(-1)]


class OnnxDetector:
    """A YOLOv8 detector exported to ONNX (output (1, 4 + classes, anchors)), run by onnxruntime."""

    name = "yolo"

    def __init__(
        self,
        path: Path = MODEL_PATH,
        score_threshold: float = SCORE_THRESHOLD,
        iou_threshold: float = IOU_THRESHOLD,
        threads: int = 1,
    ) -> None:
        import onnxruntime as ort

        ort.disable_telemetry_events()  # on by default since 1.2x; a lab's vision sends nothing out
        self.path = Path(path)
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        if not self.path.is_file():
            raise DetectorError(
                f"no block detector model at {self.path}: train one with `llmdrone vision train`, "
                "or use --detector classical"
            )
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                str(self.path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own types, not exported for catching
            reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            raise DetectorError(
                f"the block detector model {self.path} is not a valid ONNX model ({reason}): "
                "train it again with `llmdrone vision train`, or use --detector classical"
            ) from exc
        inputs = self._session.get_inputs()
        shape = inputs[0].shape
        if len(inputs) != 1 or len(shape) != 4 or not all(isinstance(s, int) for s in shape[2:]):
            raise DetectorError(
                f"the block detector model {self.path} does not take one fixed-size image (input {shape}): "
                "export it with a fixed --imgsz"
            )
        self._input = inputs[0].name
        self.size = int(shape[2])
        out = self._session.get_outputs()[0].shape
        if len(out) != 3 or (isinstance(out[1], int) and out[1] < 5):
            raise DetectorError(f"the model {self.path} does not give YOLOv8 detections (output {out})")

    def detect(self, bgr: Image, roi: Roi | None = None) -> list[Detection]:
        image, ox, oy = _crop(bgr, roi)
        if image.size == 0:
            return []
        fitted, lb = letterbox(image, self.size)
        blob = cv2.dnn.blobFromImage(fitted, 1 / 255.0, swapRB=True)
        (raw,) = self._session.run(None, {self._input: blob})
        return self._decode(np.asarray(raw)[0], lb, ox, oy, image.shape[1], image.shape[0])

    def _decode(
        self, raw: npt.NDArray[Any], lb: Letterbox, ox: int, oy: int, w: int, h: int
    ) -> list[Detection]:
        scores = raw[4:].max(axis=0)
        keep = scores >= self.score_threshold
        if not keep.any():
            return []
        cx, cy, bw, bh = raw[:4, keep]
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
        boxes = (boxes - [lb.left, lb.top, lb.left, lb.top]) / lb.scale
        boxes = np.clip(boxes, 0, [w, h, w, h]) + np.array([ox, oy, ox, oy])
        chosen = scores[keep]
        return [
            Detection(float(b[0]), float(b[1]), float(b[2]), float(b[3]), float(chosen[i]))
            for i in nms(boxes.astype(np.float32), chosen.astype(np.float32), self.iou_threshold)
            for b in (boxes[i],)
        ]


class ColourDetector:
    """Blocks as coloured blobs: saturated pixels against the white pad, grey grid lines, black tags
    and a grey drone, grouped into connected regions of about a block's size.

    It misses unsaturated (white, grey, black) blocks, merges blocks that touch in the image (a
    stack, close neighbours) into one box, and takes coloured ground for blocks: give it the work
    area as roi. block_px is a block's side in the image, which sets the sizes it accepts.
    """

    name = "classical"

    def __init__(
        self,
        block_px: float = 28.0,
        min_saturation: int = 70,
        min_value: int = 40,
        iou_threshold: float = 0.3,
    ) -> None:
        self.block_px = block_px
        self.min_saturation = min_saturation
        self.min_value = min_value
        self.iou_threshold = iou_threshold
        self._kernel = np.ones((3, 3), np.uint8)

    def detect(self, bgr: Image, roi: Roi | None = None) -> list[Detection]:
        image, ox, oy = _crop(bgr, roi)
        if image.size == 0:
            return []
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        s, v = hsv[:, :, 1], hsv[:, :, 2]
        coloured = ((s >= self.min_saturation) & (v >= self.min_value)).astype(np.uint8)
        mask = cv2.morphologyEx(coloured, cv2.MORPH_OPEN, self._kernel)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
        one = self.block_px**2 * BLOB_FILL
        """A lone block's blob: its top and the sides the camera sees, in pixels."""
        found = []
        for i in range(1, count):
            x, y, w, h, area = (int(a) for a in stats[i])
            if not 0.2 * one <= area <= MAX_BLOCKS_A_BLOB * one or area / (w * h) < 0.3:
                continue
            k = max(1, round(area / one))
            if k == 1:
                found += self._blob(x, y, w, h, area, ox, oy)
                continue
            # Blocks that touch in the image (neighbours, a stack): split the blob into k parts.
            ys, xs = np.nonzero(labels[y : y + h, x : x + w] == i)
            points = np.column_stack([xs, ys]).astype(np.float32)
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
            _, part, _ = cv2.kmeans(points, k, np.empty(0), criteria, 2, cv2.KMEANS_PP_CENTERS)
            for j in range(k):
                p = points[part.ravel() == j]
                if len(p):
                    px0, py0 = p.min(axis=0)
                    px1, py1 = p.max(axis=0) + 1
                    found += self._blob(
                        x + int(px0), y + int(py0), int(px1 - px0), int(py1 - py0), len(p), ox, oy
                    )
        if not found:
            return []
        boxes = np.array([d.box for d in found], np.float32)
        scores = np.array([d.score for d in found], np.float32)
        return [found[i] for i in nms(boxes, scores, self.iou_threshold)]

    def _blob(self, x: int, y: int, w: int, h: int, area: int, ox: int, oy: int) -> list[Detection]:
        """A detection for a region that looks like one block, or none."""
        if not 0.4 <= w / h <= 2.5 or max(w, h) > 1.8 * self.block_px or min(w, h) < 0.35 * self.block_px:
            return []
        fill = area / (w * h)
        if fill < 0.45:
            return []
        size = min(1.0, area / (0.6 * self.block_px**2 * BLOB_FILL))
        return [Detection(x + ox, y + oy, x + w + ox, y + h + oy, round(fill * size, 4))]


DETECTORS = ("yolo", "classical")


def add_detector_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("block detector")
    group.add_argument(
        "--detector",
        choices=DETECTORS,
        default="yolo",
        help="yolo: the trained model through onnxruntime; classical: coloured blobs (default yolo)",
    )
    group.add_argument(
        "--model",
        type=Path,
        default=MODEL_PATH,
        help=f"the ONNX model for --detector yolo (default {MODEL_PATH.name}, shipped)",
    )
    group.add_argument(
        "--detector-threads", type=int, default=1, help="onnxruntime's intra-op threads (default 1)"
    )
    group.add_argument(
        "--detector-score",
        type=float,
        default=SCORE_THRESHOLD,
        help=f"lowest score a detection keeps (default {SCORE_THRESHOLD})",
    )


def load_detector(args: argparse.Namespace) -> BlockDetector:
    """The detector the arguments name; DetectorError (its text says what to do) if it cannot be made."""
    kind = getattr(args, "detector", "yolo")
    if kind == "classical":
        return ColourDetector()
    if kind != "yolo":
        raise DetectorError(f"no block detector named {kind!r}: choose one of {', '.join(DETECTORS)}")
    return OnnxDetector(
        getattr(args, "model", MODEL_PATH),
        score_threshold=getattr(args, "detector_score", SCORE_THRESHOLD),
        threads=getattr(args, "detector_threads", 1),
    )
