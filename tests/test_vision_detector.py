"""The block detector (actors/vision/detector.py) on frames the sim renders, against the labels the
dataset would give them, and the IoU tracker (actors/vision/tracker.py)."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest

from llmdrone.actors.vision.detector import (
    MODEL_PATH,
    ColourDetector,
    Detection,
    DetectorError,
    OnnxDetector,
    add_detector_arguments,
    letterbox,
    load_detector,
)
from llmdrone.actors.vision.tracker import Tracker, iou_matrix
from llmdrone.actors.vision.workarea import homography_projector, work_area_roi
from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.render import Box, Renderer, RenderOptions
from llmdrone.training.dataset import block_labels

SIM_RED = (217, 31, 26)
"""sim/engine.py's BLOCK_RGB."""
DRONE_GREY = (38, 38, 46)
MIN_RECALL_YOLO = 0.88
MIN_PRECISION_YOLO = 0.93
"""The shipped model measured 0.939 and 0.987 on these frames (the misses: blocks the drone hides
in part, and stacks)."""
MIN_RECALL_CLASSICAL = 0.85
MIN_PRECISION_CLASSICAL = 0.8
"""Measured 0.939 and 0.896: it splits blobs of touching blocks by their area, not always right."""
MATCH_IOU = 0.5


@pytest.fixture(scope="module")
def layout() -> PadLayout:
    return PadLayout()


@pytest.fixture(scope="module")
def camera(layout: PadLayout) -> SimCamera:
    return SimCamera.over(layout)


@pytest.fixture(scope="module")
def renderer(layout: PadLayout, camera: SimCamera) -> Renderer:
    return Renderer(layout, camera, RenderOptions(noise_sigma=2.0, seed=1))


def scene(layout: PadLayout, seed: int, drone: bool = False) -> tuple[list[Box], list[Box], int | None]:
    """Blocks on random cells (a few stacked, a few off-centre), in some supply slots, and maybe the
    drone over the pad with one block hanging under it."""
    rng = np.random.default_rng(seed)
    b = layout.block_m
    blocks = []
    for c in rng.choice(layout.cells**2, size=12, replace=False):
        x, y = layout.cell_centre_m((int(c) % layout.cells, int(c) // layout.cells))
        x, y = x + rng.uniform(-1.5e-3, 1.5e-3), y + rng.uniform(-1.5e-3, 1.5e-3)
        blocks.append(Box((x, y, b / 2), (0.0, 0.0, 0.0, 1.0), (b, b, b), SIM_RED))
        if rng.random() < 0.15:
            blocks.append(Box((x, y, 1.5 * b), (0.0, 0.0, 0.0, 1.0), (b, b, b), SIM_RED))
    for slot in range(0, layout.supply_slots, 2):
        blocks.append(Box((*layout.supply_slot_m(slot)[:2], b / 2), (0.0, 0.0, 0.0, 1.0), (b, b, b), SIM_RED))
    occluders: list[Box] = []
    hanging = None
    if drone:
        x, y = rng.uniform(0.03, layout.size_m - 0.03, 2)
        z = 0.12
        occluders.append(Box((x, y, z), (0.0, 0.0, 0.0, 1.0), DRONE_BODY_M, DRONE_GREY))
        hanging = len(blocks)
        bottom = z - layout.tether_m
        blocks.append(Box((x, y, bottom - b / 2), (0.0, 0.0, 0.0, 1.0), (b, b, b), SIM_RED))
        occluders.append(Box.between((x, y, z), (x, y, bottom), 0.002, (90, 90, 90)))
    return blocks, occluders, hanging


def frames(layout, camera, renderer, count: int, drone_every: int = 2):
    for seed in range(count):
        blocks, occluders, hanging = scene(layout, seed, drone=seed % drone_every == 1)
        rgb = renderer.render(blocks + occluders)
        yield rgb[:, :, ::-1].copy(), block_labels(camera, blocks, occluders, hanging)


def scores(found: list[Detection], labels) -> tuple[int, int, int]:
    """True positives, detections and labels, matched one to one at MATCH_IOU."""
    if not found or not labels:
        return 0, len(found), len(labels)
    overlap = iou_matrix(np.array([d.box for d in found]), np.array(labels, np.float64))
    hits = 0
    for _ in range(min(overlap.shape)):
        i, j = np.unravel_index(np.argmax(overlap), overlap.shape)
        if overlap[i, j] < MATCH_IOU:
            break
        hits += 1
        overlap[i, :] = 0
        overlap[:, j] = 0
    return hits, len(found), len(labels)


def recall_precision(detector, layout, camera, renderer, count: int) -> tuple[float, float]:
    roi = work_area_roi(layout, camera.project, (camera.width_px, camera.height_px))
    totals = np.zeros(3)
    for bgr, labels in frames(layout, camera, renderer, count):
        totals += scores(detector.detect(bgr, roi), labels)
    hits, found, labelled = totals
    return hits / labelled, hits / max(found, 1)


@pytest.fixture(scope="module")
def yolo() -> OnnxDetector:
    return OnnxDetector(MODEL_PATH)


def test_the_onnx_detector_finds_the_blocks_of_sim_frames(yolo, layout, camera, renderer):
    recall, precision = recall_precision(yolo, layout, camera, renderer, 8)
    print(f"yolo: recall {recall:.3f}, precision {precision:.3f}")
    assert recall >= MIN_RECALL_YOLO
    assert precision >= MIN_PRECISION_YOLO


def test_the_classical_detector_finds_the_blocks_of_sim_frames(layout, camera, renderer):
    recall, precision = recall_precision(ColourDetector(), layout, camera, renderer, 8)
    print(f"classical: recall {recall:.3f}, precision {precision:.3f}")
    assert recall >= MIN_RECALL_CLASSICAL
    assert precision >= MIN_PRECISION_CLASSICAL


@pytest.mark.parametrize("kind", ["yolo", "classical"])
def test_a_frame_with_no_blocks_gives_no_detections(kind, yolo, layout, camera, renderer):
    detector = yolo if kind == "yolo" else ColourDetector()
    empty = renderer.render([])[:, :, ::-1].copy()
    assert detector.detect(empty) == []
    roi = work_area_roi(layout, camera.project, (camera.width_px, camera.height_px))
    assert detector.detect(empty, roi) == []
    drone_only = renderer.render(scene(layout, 3, drone=True)[1])[:, :, ::-1].copy()
    assert detector.detect(drone_only, roi) == []


def test_detections_are_in_frame_pixels_whatever_the_roi(yolo, layout, camera, renderer):
    bgr, labels = next(frames(layout, camera, renderer, 1))
    roi = work_area_roi(layout, camera.project, (camera.width_px, camera.height_px))
    wide = (max(0, roi[0] - 40), max(0, roi[1] - 30), roi[2] + 20, roi[3] + 10)
    for r in (roi, wide):
        hits, _, labelled = scores(yolo.detect(bgr, r), labels)
        assert hits >= 0.9 * labelled
    assert yolo.detect(bgr, (10, 10, 10, 50)) == []


def test_the_work_area_from_the_pads_homography_serves_as_well(yolo, layout, camera, renderer):
    """At run time vision knows the pad by its tags' homography, not by a camera model."""
    grid = np.array([(0, 0), (layout.size_m, 0), (layout.size_m, layout.size_m), (0, layout.size_m)], float)
    image_to_pad, _ = cv2.findHomography(camera.project(np.column_stack([grid, np.zeros(4)])), grid)
    roi = work_area_roi(layout, homography_projector(image_to_pad), (camera.width_px, camera.height_px))
    totals = np.zeros(3)
    for bgr, labels in frames(layout, camera, renderer, 8):
        totals += scores(yolo.detect(bgr, roi), labels)
    hits, found, labelled = totals
    assert hits / labelled >= MIN_RECALL_YOLO  # measured 0.945
    assert hits / found >= MIN_PRECISION_YOLO  # measured 0.975


def test_letterbox_fits_and_centres_like_ultralytics():
    image = np.zeros((480, 560, 3), np.uint8)
    fitted, lb = letterbox(image, 384)
    assert fitted.shape == (384, 384, 3)
    assert lb.left == 0 and lb.top == round((384 - round(480 * 384 / 560)) / 2 - 0.1)
    assert fitted[0, 0].tolist() == [114, 114, 114]


def test_a_missing_or_broken_model_file_is_a_clear_error(tmp_path):
    with pytest.raises(
        DetectorError, match=r"no block detector model at .*vision train.*--detector classical"
    ):
        OnnxDetector(tmp_path / "nothing.onnx")
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"this is not a model" * 100)
    with pytest.raises(DetectorError, match="is not a valid ONNX model"):
        OnnxDetector(broken)


def test_load_detector_follows_the_flags(tmp_path):
    parser = argparse.ArgumentParser()
    add_detector_arguments(parser)
    assert isinstance(load_detector(parser.parse_args([])), OnnxDetector)
    assert load_detector(parser.parse_args([])).name == "yolo"
    assert isinstance(load_detector(parser.parse_args(["--detector", "classical"])), ColourDetector)
    with pytest.raises(DetectorError, match="no block detector model"):
        load_detector(parser.parse_args(["--model", str(tmp_path / "missing.onnx")]))


def box_at(x: float, y: float, side: float = 26.0) -> Detection:
    return Detection(x, y, x + side, y + side, 0.9)


def test_the_tracker_keeps_ids_of_moving_boxes_and_gives_new_boxes_new_ids():
    tracker = Tracker()
    first = tracker.update([box_at(100, 100), box_at(300, 120), box_at(500, 400)])
    ids = [t.id for t in first]
    assert len(set(ids)) == 3
    for step in range(1, 25):  # one moves right 6 px a frame, one down 4 px, one stays
        tracks = tracker.update([box_at(500, 400), box_at(300, 120 + 4 * step), box_at(100 + 6 * step, 100)])
        assert [t.id for t in tracks] == [ids[2], ids[1], ids[0]]
    newcomer = tracker.update([box_at(100 + 6 * 25, 100), box_at(700, 200)])
    assert newcomer[0].id == ids[0]
    assert newcomer[1].id not in ids


def test_a_track_survives_a_few_missed_frames_then_ends():
    tracker = Tracker(max_missed=3)
    (track,) = tracker.update([box_at(100, 100)])
    for step in range(1, 6):
        tracker.update([box_at(100 + 8 * step, 100)])
    for _ in range(2):  # hidden (the drone passes over it) while it moves on
        assert tracker.update([]) == []
    (again,) = tracker.update([box_at(100 + 8 * 8, 100)])
    assert again.id == track.id
    for _ in range(4):
        tracker.update([])
    (late,) = tracker.update([box_at(100 + 8 * 8, 100)])
    assert late.id != track.id
