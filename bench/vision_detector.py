"""The block detectors (actors/vision/detector.py): accuracy on fresh renders and time per call.

Accuracy: mAP50 (all-point interpolated average precision, detections matched greedily by score
to labels at IoU >= 0.5), and precision and recall at a fixed score threshold (the yolo
detector's default, 0.25; every classical detection), for each detector on

- val: work-area crops from the training distribution (a seed the shipped model never saw),
- held-out: crops whose block colours and lighting training never saw (dataset.py's test split),
- whole frames: 1280 x 720 frames of the val distribution, detected in the work area (roi) and,
  for yolo, in the whole frame as well, which shows what the crop is worth.

Time: one call on a 1280 x 720 sim frame, one thread, median of --repeat calls, each against a
baseline measured in the same run: cv2.resize of the work area to the model's input and a
cvtColor to RGB (the least any detector must do to that frame). Run on one core, e.g.
`taskset -c 0 python bench/vision_detector.py`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

from llmdrone.actors.vision.detector import (
    MODEL_PATH,
    SCORE_THRESHOLD,
    BlockDetector,
    ColourDetector,
    Detection,
    OnnxDetector,
)
from llmdrone.actors.vision.tracker import iou_matrix
from llmdrone.actors.vision.workarea import work_area_roi
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.render import Box, Renderer, RenderOptions
from llmdrone.training.dataset import SPLITS, Generator, Sample

MATCH_IOU = 0.5
SIM_RED = (217, 31, 26)


def average_precision(scored: list[tuple[float, bool]], labelled: int) -> float:
    """All-point interpolated AP of detections (score, true positive) against `labelled` boxes."""
    if labelled == 0 or not scored:
        return 0.0
    order = sorted(scored, key=lambda s: -s[0])
    hits = np.cumsum([tp for _, tp in order])
    recall = hits / labelled
    precision = hits / np.arange(1, len(order) + 1)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    return float(np.sum((mrec[1:] - mrec[:-1]) * mpre[1:]))


def match(
    found: Sequence[tuple[float, float, float, float, float]], labels: Sequence[Sequence[float]]
) -> list[bool]:
    """Which detections (x0, y0, x1, y1, score), best first, hit a label not hit before."""
    order = sorted(range(len(found)), key=lambda i: -found[i][4])
    hit = [False] * len(found)
    if not labels or not found:
        return hit
    overlap = iou_matrix(np.array([found[i][:4] for i in order], np.float64), np.array(labels, np.float64))
    taken = np.zeros(len(labels), bool)
    for rank, i in enumerate(order):
        row = np.where(taken, -1.0, overlap[rank])
        j = int(np.argmax(row))
        if row[j] >= MATCH_IOU:
            taken[j] = True
            hit[i] = True
    return hit


Samples = list[tuple[np.ndarray, list[tuple[float, float, float, float]], tuple[int, int, int, int]]]
"""Images (BGR), their labels, and their work areas."""


def evaluate(
    detect: Callable[..., list[Detection]], samples: Samples, use_roi: bool, threshold: float
) -> dict:
    scored: list[tuple[float, bool]] = []
    labelled = 0
    for image, labels, roi in samples:
        found = [(d.x0, d.y0, d.x1, d.y1, d.score) for d in detect(image, roi if use_roi else None)]
        scored += [(f[4], h) for f, h in zip(found, match(found, labels), strict=True)]
        labelled += len(labels)
    kept = [h for s, h in scored if s >= threshold]
    tp = sum(kept)
    return {
        "map50": round(average_precision(scored, labelled), 4),
        "precision": round(tp / max(len(kept), 1), 4),
        "recall": round(tp / max(labelled, 1), 4),
        "labels": labelled,
    }


def render(split: str, count: int, seed: int, crop: bool) -> Samples:
    generator = Generator(
        PadLayout(), SPLITS[split], np.random.default_rng([seed, len(split), int(crop)]), crop=crop
    )
    out = []
    for _ in range(count):
        sample: Sample = generator.sample()
        out.append((sample.as_written(), sample.labels, sample.roi))
    return out


def median_ms(call: Callable[[], object], repeat: int) -> float:
    call()
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return statistics.median(times) * 1000


def sim_frame(layout: PadLayout) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    camera = SimCamera.over(layout)
    b = layout.block_m
    cells = [(i, j) for i in range(0, layout.cells, 2) for j in range(1, layout.cells, 3)]
    boxes = [Box((*layout.cell_centre_m(c), b / 2), (0.0, 0.0, 0.0, 1.0), (b, b, b), SIM_RED) for c in cells]
    boxes += [
        Box((*layout.supply_slot_m(s)[:2], b / 2), (0.0, 0.0, 0.0, 1.0), (b, b, b), SIM_RED) for s in range(8)
    ]
    rgb = Renderer(layout, camera, RenderOptions(noise_sigma=2.0)).render(boxes)
    roi = work_area_roi(layout, camera.project, (camera.width_px, camera.height_px))
    return np.ascontiguousarray(rgb[:, :, ::-1]), roi


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=MODEL_PATH)
    parser.add_argument("--images", type=int, default=200, help="images per accuracy set (default 200)")
    parser.add_argument("--frames", type=int, default=60, help="whole frames (default 60)")
    parser.add_argument(
        "--seed", type=int, default=1000, help="render seed (the shipped model's data used 11)"
    )
    parser.add_argument("--repeat", type=int, default=50, help="timed calls per row (default 50)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    layout = PadLayout()

    yolo_all = OnnxDetector(args.model, score_threshold=0.001, threads=1)
    yolo = OnnxDetector(args.model, threads=1)
    classical = ColourDetector()
    detectors: dict[str, BlockDetector] = {"yolo": yolo_all, "classical": classical}
    thresholds = {"yolo": SCORE_THRESHOLD, "classical": 0.0}

    started = time.perf_counter()
    sets = {
        "val": render("val", args.images, args.seed, crop=True),
        "held-out": render("test", args.images, args.seed, crop=True),
        "whole frames": render("val", args.frames, args.seed, crop=False),
    }
    render_s = time.perf_counter() - started
    rows: dict[str, dict[str, float]] = {}
    for set_name, samples in sets.items():
        for name, detector in detectors.items():
            rows[f"{name} / {set_name}"] = evaluate(detector.detect, samples, True, thresholds[name])
    rows["yolo / whole frames, no roi"] = evaluate(
        yolo_all.detect, sets["whole frames"], False, SCORE_THRESHOLD
    )

    print(f"{sum(len(s) for s in sets.values())} images rendered in {render_s:.1f} s; model {args.model}")
    print(f"{'detector / set':<30} {'mAP50':>7} {'P':>7} {'R':>7} {'labels':>7}")
    for name, r in rows.items():
        print(f"{name:<30} {r['map50']:7.3f} {r['precision']:7.3f} {r['recall']:7.3f} {r['labels']:7d}")

    frame, roi = sim_frame(layout)
    size = yolo.size
    x0, y0, x1, y1 = roi

    def baseline() -> None:
        small = cv2.resize(frame[y0:y1, x0:x1], (size, size), interpolation=cv2.INTER_LINEAR)
        cv2.cvtColor(small, cv2.COLOR_BGR2RGB)

    base_ms = median_ms(baseline, args.repeat)
    timings = {
        "yolo, work area": median_ms(lambda: yolo.detect(frame, roi), args.repeat),
        "yolo, whole frame": median_ms(lambda: yolo.detect(frame), args.repeat),
        "classical, work area": median_ms(lambda: classical.detect(frame, roi), args.repeat),
        "classical, whole frame": median_ms(lambda: classical.detect(frame), args.repeat),
    }
    print(f"\nper call on a 1280x720 frame, one thread; baseline resize+cvtColor {base_ms:.3f} ms")
    print(f"{'call':<24} {'ms':>8} {'x baseline':>11}")
    for name, ms in timings.items():
        print(f"{name:<24} {ms:8.2f} {ms / base_ms:11.1f}")
    print(
        json.dumps(
            {
                "bench": "vision_detector",
                "model": str(args.model),
                "imgsz": size,
                "seed": args.seed,
                "accuracy": rows,
                "baseline_ms": round(base_ms, 4),
                "ms": {k: round(v, 3) for k, v in timings.items()},
                "ratio": {k: round(v / base_ms, 1) for k, v in timings.items()},
            }
        )
    )


if __name__ == "__main__":
    main()
