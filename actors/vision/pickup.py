"""The pickup detector: did the block leave its supply slot?

The paper's method: the block detector finds every block in the supply and the tracker gives each
an ID; Lucas-Kanade follows corner features inside each block's box from frame to frame; a block
counts as picked up when the summed upward displacement of its features between frame t and
frame t + 3 passes a threshold (LIFT_THRESHOLD_PX). "Upward" is the direction in which a point
rising from the floor at that slot moves in this camera's image.

A camera above the pad sees the drone's body, not the block under it, while the block rises: the
features slide onto the drone, which climbs whether it caught the block or not, so the lift fires
for misses too (bench/vision_pickup.py measures it). So the watch's verdict compares each block's
box with how it looked when the watch was armed, once the drone has flown on: a slot whose block
is gone was picked. The lift is kept and reported beside it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from llmdrone.actors.vision.detector import BlockDetector
from llmdrone.actors.vision.tracker import Tracker
from llmdrone.schemas.pad import PadLayout

Gray = npt.NDArray[np.uint8]
Point = tuple[float, float]
Roi = tuple[int, int, int, int]
"""x0, y0, x1, y1 in image pixels."""

LIFT_THRESHOLD_PX = 183.0
"""T: summed upward feature displacement over three frames that counts as a lift. Chosen on
bench/vision_pickup.py's pickups; there a drone that climbed away without its block moved the
features as far (up to 1900 px), so the lift is reported and the slot decides."""
LIFT_FRAMES = 3
RISE_M = 0.05
"""How high above the supply the watch looks for a rising block."""
GONE_DIFFERENCE = 16.8
"""Mean grey-level change of the middle of a slot block's top face, against the frame the watch
was armed on, that means its block is gone. Chosen on bench/vision_pickup.py's pickups, where a
block that stayed changed it by 1.2 at most and one that left by 32 at least."""
FEATURES_PER_BLOCK = 12
_LK_STOP = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)


@dataclass
class Watched:
    """One block in the supply, as the watch saw it when armed, and its features since."""

    track_id: int
    box: tuple[int, int, int, int]
    up: Point
    """Unit image direction of a point rising from the floor here."""
    patch: Gray
    points: npt.NDArray[np.float32]
    history: list[npt.NDArray[np.float32]] = field(default_factory=list)
    alive: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    best_lift_px: float = 0.0


@dataclass(frozen=True)
class Verdict:
    picked: bool | None
    lift_px: float
    change: float
    """Mean grey-level change of the block's box since the watch was armed."""
    reason: str


class PickupWatch:
    """Arm it while the drone is away from the supply; feed it every frame; ask for a verdict
    on a slot once the drone has picked there and flown on. Thread-safe: frames and drone events
    arrive on threads of their own."""

    def __init__(
        self,
        detector: BlockDetector,
        lift_threshold_px: float = LIFT_THRESHOLD_PX,
        gone_difference: float = GONE_DIFFERENCE,
    ) -> None:
        self.detector = detector
        self.lift_threshold_px = lift_threshold_px
        self.gone_difference = gone_difference
        self.blocks: list[Watched] = []
        self._previous: Gray | None = None
        self._armed: Gray | None = None
        """The frame the watch was armed on."""
        self._roi = (0, 0, 0, 0)
        """The supply's part of the frame, which the features are followed in."""
        self.detector_calls = 0
        self._lock = threading.Lock()

    @property
    def armed(self) -> bool:
        return self._previous is not None

    def arm(self, bgr: np.ndarray, work_area: Roi, supply: Roi, up: Point) -> int:
        """Find the blocks in the supply's part of the frame and start following them; returns
        how many. The detector looks at the whole work area, the view it was trained on."""
        with self._lock:
            return self._arm(bgr, work_area, supply, up)

    def _arm(self, bgr: np.ndarray, work_area: Roi, roi: Roi, up: Point) -> int:
        self.detector_calls += 1
        found = [d for d in self.detector.detect(bgr, work_area) if inside(d.centre, roi)]
        tracks = Tracker().update(found)
        gray: Gray = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), np.uint8)
        self.blocks = []
        for track in tracks:
            x0, y0, x1, y1 = (round(v) for v in track.box)
            x0, y0 = max(x0, 0), max(y0, 0)
            x1, y1 = min(x1, gray.shape[1]), min(y1, gray.shape[0])
            if x1 - x0 < 4 or y1 - y0 < 4:
                continue
            mask = np.zeros_like(gray)
            mask[y0:y1, x0:x1] = 255
            corners = cv2.goodFeaturesToTrack(gray, FEATURES_PER_BLOCK, 0.01, 2, mask=mask)
            points = np.asarray(corners if corners is not None else np.zeros((0, 2)), np.float32).reshape(
                -1, 2
            )
            block = Watched(track.id, (x0, y0, x1, y1), up, gray[y0:y1, x0:x1].copy(), points)
            block.history = [points.copy()]
            block.alive = np.ones(len(points), bool)
            self.blocks.append(block)
        h, w = gray.shape
        self._roi = (max(roi[0], 0), max(roi[1], 0), min(roi[2], w), min(roi[3], h))
        x0, y0, x1, y1 = self._roi
        self._previous = gray[y0:y1, x0:x1].copy()
        self._armed = gray
        return len(self.blocks)

    def features(self) -> list[tuple[float, float]]:
        """Where every block's live features are now."""
        with self._lock:
            return self._features()

    def _features(self) -> list[tuple[float, float]]:
        return [
            (float(x), float(y))
            for b in self.blocks
            for (x, y), live in zip(b.history[-1], b.alive, strict=True)
            if live
        ]

    def disarm(self) -> None:
        with self._lock:
            self._previous = self._armed = None

    def step(self, gray: Gray) -> None:
        """Follow every block's features into a new frame."""
        with self._lock:
            self._step(gray)

    def _step(self, gray: Gray) -> None:
        if self._previous is None:
            return
        x0, y0, x1, y1 = self._roi
        crop = gray[y0:y1, x0:x1]
        live = [b for b in self.blocks if b.alive.any()]
        if live:
            # One optical flow over the supply's crop for every block's features: the image
            # pyramids are built once, and only of the part of the frame the supply is in.
            offset = np.array([x0, y0], np.float32)
            points = np.concatenate([b.history[-1] for b in live]) - offset
            moved, status, _ = cv2.calcOpticalFlowPyrLK(
                self._previous,
                crop,
                points.reshape(-1, 1, 2),
                None,
                winSize=(15, 15),
                maxLevel=2,
                criteria=_LK_STOP,
            )
            found = np.asarray(moved, np.float32).reshape(-1, 2) + offset
            ok = status.reshape(-1).astype(bool)
            start = 0
            for block in live:
                n = len(block.history[-1])
                block.alive &= ok[start : start + n]
                block.history = [*block.history, found[start : start + n]][-(LIFT_FRAMES + 1) :]
                start += n
                if len(block.history) > LIFT_FRAMES:
                    rise = (block.history[-1] - block.history[0]) @ np.asarray(block.up, np.float32)
                    block.best_lift_px = max(block.best_lift_px, float(rise[block.alive].sum()))
        self._previous = crop.copy()

    def verdict(self, gray: Gray, slot_boxes: list[Roi]) -> Verdict:
        """Whether the block of one of the slots in slot_boxes was picked (the drone's position
        says which slot it came down on only to within its positioning error)."""
        with self._lock:
            verdicts = [self._verdict(gray, box) for box in slot_boxes]
        return max(verdicts, key=lambda v: v.change)

    def _verdict(self, gray: Gray, slot_box: Roi) -> Verdict:
        """Whether the block of the slot in slot_box (its top face in the image) was picked: the
        slot no longer shows it. The lift of the features of the block nearest the slot, the
        paper's rule, is reported beside it; seen from above it also fires for a drone that
        climbs away without its block, whose body the features slide onto."""
        if self._armed is None:
            return Verdict(None, 0.0, 0.0, "the watch was not armed while the drone was away from the supply")
        x0, y0, x1, y1 = slot_box
        change = float(np.abs(gray[y0:y1, x0:x1].astype(np.int16) - self._armed[y0:y1, x0:x1]).mean())
        lift = 0.0
        if self.blocks:
            near = ((x0 + x1) / 2, (y0 + y1) / 2)
            lift = min(self.blocks, key=lambda b: np.hypot(*np.subtract(_centre(b.box), near))).best_lift_px
        # The reason names only the slot's verdict: the lift and the change, which depend on
        # which frames came, are in their own fields.
        if change >= self.gone_difference:
            return Verdict(True, lift, change, "the block left its slot")
        return Verdict(False, lift, change, "the block is still in its slot")


def supply_view(
    project: Callable[[npt.ArrayLike], npt.NDArray[np.float64]], layout: PadLayout, shape: tuple[int, ...]
) -> tuple[tuple[int, int, int, int], Point]:
    """Where the supply is in the image (a box with room for a block rising from it), and the
    image direction in which a point rising from it moves. project maps world points to pixels."""
    slots = [layout.supply_slot_m(i) for i in range(layout.supply_slots)]
    floor = project(slots)
    raised = project([(x, y, z + RISE_M) for x, y, z in slots])
    reach = float(np.linalg.norm(raised - floor, axis=1).max()) + 20
    h, w = shape[:2]
    roi = (
        max(int(floor[:, 0].min() - reach), 0),
        max(int(floor[:, 1].min() - reach), 0),
        min(int(floor[:, 0].max() + reach), w),
        min(int(floor[:, 1].max() + reach), h),
    )
    up = (raised - floor).mean(axis=0)
    up /= np.linalg.norm(up)
    return roi, (float(up[0]), float(up[1]))


def slot_box(
    project: Callable[[npt.ArrayLike], npt.NDArray[np.float64]], layout: PadLayout, slot: int
) -> tuple[int, int, int, int]:
    """The middle of a supply block's top face in the image: what the verdict compares."""
    x, y, z = layout.supply_slot_m(slot)
    half, top = layout.block_m / 4, z + layout.block_m
    corners = project([(x + dx, y + dy, top) for dx in (-half, half) for dy in (-half, half)])
    (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
    return (int(x0), int(y0), int(np.ceil(x1)) + 1, int(np.ceil(y1)) + 1)


def inside(point: Point, box: Roi) -> bool:
    """Whether a pixel lies in a box."""
    return box[0] <= point[0] < box[2] and box[1] <= point[1] < box[3]


def _centre(box: tuple[int, int, int, int]) -> Point:
    return ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
