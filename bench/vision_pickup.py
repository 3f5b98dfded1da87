"""The pickup detector against the truth, and what vision costs on every frame.

Pickups: the drone flies from home to a supply slot, comes down on its block, climbs back and
flies on over the pad, rendered at 30 frames a second of sim time at 1280x720 with sensor noise,
through JPEG. In half of the trials the magnet catches the block, which then hangs under the
drone; in the others it stays in its slot. The watch (actors/vision/pickup.py) is armed on a frame
with the drone at home and fed every frame; its verdict is asked for once the drone is over the
pad. Scored: the paper's rule alone (features' lift past T, with T chosen here as the value that
separates the trials best), and the watch's verdict (lift, or the slot's box no longer showing
its block).

Every frame: what vision does on each frame while it watches the supply (decoding the JPEG to
grey and following the features), against the raw AprilTag detection of the same frame, timed
in the same run on one thread.

Run: `python bench/vision_pickup.py [--pickups 200] [--detector classical|yolo]`.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time

import cv2
import numpy as np

from llmdrone.actors.vision.detector import MODEL_PATH, ColourDetector, OnnxDetector
from llmdrone.actors.vision.pad import decode_jpeg
from llmdrone.actors.vision.pickup import PickupWatch, slot_box, supply_view
from llmdrone.actors.vision.tags import TagDetector
from llmdrone.actors.vision.workarea import work_area_roi
from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import BLOCK_RGB, DRONE_RGB, TETHER_RGB
from llmdrone.sim.render import Box, Renderer, RenderOptions

FPS = 30.0
CRUISE_M = 0.12
SPEED_M_S, CLIMB_M_S = 0.4, 0.25
UPRIGHT = (0.0, 0.0, 0.0, 1.0)


def path(points: list[tuple[float, float, float]], speed: float) -> list[np.ndarray]:
    """The drone's positions, one per frame, along straight legs between points."""
    out = []
    for a, b in itertools.pairwise(points):
        a_, b_ = np.asarray(a), np.asarray(b)
        steps = max(1, round(np.linalg.norm(b_ - a_) / speed * FPS))
        out += [a_ + (b_ - a_) * k / steps for k in range(steps)]
    return out


def flight(layout: PadLayout, slot: int, rng: np.random.Generator) -> tuple[list[np.ndarray], int]:
    """Positions from home to the slot, down, up, and over the pad; and the frame at the bottom."""
    sx, sy, sz = layout.supply_slot_m(slot)
    sx, sy = sx + rng.normal(0, 0.002), sy + rng.normal(0, 0.002)
    hx, hy, _ = layout.home_m
    bottom = sz + layout.block_m + layout.tether_m + 0.002
    there = path([(hx, hy, 0.0), (hx, hy, CRUISE_M), (sx, sy, CRUISE_M)], SPEED_M_S)
    down = path([(sx, sy, CRUISE_M), (sx, sy, bottom)], CLIMB_M_S)
    mid = layout.size_m / 2
    away = path([(sx, sy, bottom), (sx, sy, CRUISE_M), (mid, mid, CRUISE_M), (mid, mid, CRUISE_M)], CLIMB_M_S)
    return there + down + away, len(there) + len(down)


def boxes(layout: PadLayout, slots: list[int], drone: np.ndarray, held: int | None) -> list[Box]:
    b = layout.block_m
    out = []
    for slot in slots:
        x, y, z = layout.supply_slot_m(slot)
        centre = (x, y, z + b / 2)
        if slot == held:
            centre = (float(drone[0]), float(drone[1]), float(drone[2] - layout.tether_m - b / 2))
        out.append(Box(centre, UPRIGHT, (b, b, b), BLOCK_RGB))
    at = (float(drone[0]), float(drone[1]), float(drone[2]))
    end = (at[0], at[1], at[2] - layout.tether_m)
    out.append(Box(at, UPRIGHT, DRONE_BODY_M, DRONE_RGB))
    out.append(Box.between(at, end, 0.002, TETHER_RGB))
    return out


def run(count: int, seed: int, detector_name: str) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    layout = PadLayout(cells=10)
    camera = SimCamera.over(layout, 1280, 720)
    renderer = Renderer(layout, camera, RenderOptions(noise_sigma=2.0, seed=seed))
    detector = OnnxDetector(MODEL_PATH) if detector_name == "yolo" else ColourDetector()
    tags = TagDetector()
    supply, up = supply_view(camera.project, layout, (camera.height_px, camera.width_px))
    work_area = work_area_roi(layout, camera.project, (camera.width_px, camera.height_px))
    results: list[tuple[bool, float, bool]] = []
    changes: list[tuple[bool, float]] = []
    frame_s: list[float] = []
    tag_s: list[float] = []
    for trial in range(count):
        slots = list(range(layout.supply_slots))
        slot = int(rng.integers(layout.supply_slots))
        caught = bool(trial % 2)
        positions, bottom = flight(layout, slot, rng)
        watch = PickupWatch(detector)
        home = decode_jpeg(renderer.render_jpeg(boxes(layout, slots, positions[0], None)))
        assert home is not None
        watch.arm(home, work_area, supply, up)
        gray = None
        for k, at in enumerate(positions[1:], start=1):
            jpeg = renderer.render_jpeg(boxes(layout, slots, at, slot if caught and k >= bottom else None))
            started = time.perf_counter()
            gray = decode_jpeg(jpeg, cv2.IMREAD_GRAYSCALE)
            assert gray is not None
            watch.step(gray)
            frame_s.append(time.perf_counter() - started)
            if k % 15 == 0:
                started = time.perf_counter()
                tags.detect(gray)
                tag_s.append(time.perf_counter() - started)
        assert gray is not None
        verdict = watch.verdict(gray, [slot_box(camera.project, layout, slot)])
        results.append((caught, verdict.lift_px, bool(verdict.picked)))
        changes.append((caught, verdict.change))
        if (trial + 1) % 20 == 0:
            print(f"  {trial + 1}/{count} pickups", flush=True)
    # Both thresholds are chosen on the first half of the trials and scored on the second.
    half = len(results) // 2
    lift_t = best_threshold([(caught, lift) for caught, lift, _ in results[:half]])
    gone_t = best_threshold(changes[:half])
    truth = [caught for caught, _, _ in results[half:]]

    def precision_recall(said: list[bool]) -> dict[str, float]:
        hits = sum(s and t for s, t in zip(said, truth, strict=True))
        return {
            "precision": round(hits / max(sum(said), 1), 4),
            "recall": round(hits / max(sum(truth), 1), 4),
        }

    frame_ms = statistics.median(frame_s) * 1000
    tag_ms = statistics.median(tag_s) * 1000
    return {
        "pickups": count,
        "detector": detector.name,
        "lift_threshold_px": round(lift_t, 1),
        "gone_threshold": round(gone_t, 1),
        "lift_px_caught_median": round(statistics.median(lift for c, lift, _ in results if c), 1),
        "lift_px_missed_max": round(max(lift for c, lift, _ in results if not c), 1),
        "box_change_caught_min": round(min(c for caught, c in changes if caught), 1),
        "box_change_missed_max": round(max(c for caught, c in changes if not caught), 1),
        "paper_rule": precision_recall([lift >= lift_t for _, lift, _ in results[half:]]),
        "watch": precision_recall([change >= gone_t for _, change in changes[half:]]),
        "every_frame_ms": round(frame_ms, 2),
        "apriltag_ms": round(tag_ms, 2),
        "every_frame_over_apriltag": round(frame_ms / tag_ms, 3),
        "detector_calls_per_pickup": 1,
    }


def best_threshold(samples: list[tuple[bool, float]]) -> float:
    """The value that best separates the true samples (above) from the false (below)."""
    values = sorted({v for _, v in samples})
    candidates = [values[0] - 1, *[(a + b) / 2 for a, b in itertools.pairwise(values)], values[-1] + 1]
    return max(candidates, key=lambda t: sum((v >= t) == truth for truth, v in samples))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--pickups", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--detector", choices=["classical", "yolo"], default="yolo" if MODEL_PATH.exists() else "classical"
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)
    result = run(args.pickups, args.seed, args.detector)
    for key, value in result.items():
        print(f"{key:<28} {value}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
