"""A small IoU tracker: each block the detector sees keeps one integer id from frame to frame.

Each update matches the new detections to the live tracks greedily, best overlap first (IoU of
the detection with the track's last box, moved on by the track's velocity); a detection that
overlaps no track by min_iou starts a new track with a new id; a track unmatched for more than
max_missed updates ends. Ids are never reused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from llmdrone.actors.vision.detector import Detection


@dataclass
class Track:
    id: int
    detection: Detection
    """Its latest box."""
    hits: int = 1
    """Updates it was matched in, its first included."""
    missed: int = 0
    """Updates since it was last matched."""
    velocity: tuple[float, float] = (0.0, 0.0)
    """Pixels per update of its centre, smoothed."""
    history: list[tuple[float, float]] = field(default_factory=list)
    """Its centres, oldest first (the last HISTORY of them)."""

    @property
    def box(self) -> tuple[float, float, float, float]:
        return self.detection.box

    def predicted(self) -> tuple[float, float, float, float]:
        dx, dy = self.velocity[0] * (self.missed + 1), self.velocity[1] * (self.missed + 1)
        x0, y0, x1, y1 = self.detection.box
        return (x0 + dx, y0 + dy, x1 + dx, y1 + dy)


HISTORY = 32


def iou_matrix(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """IoU of every box of a (N, 4) with every box of b (M, 4), boxes as x0, y0, x1, y1."""
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


class Tracker:
    def __init__(self, min_iou: float = 0.2, max_missed: int = 5, smoothing: float = 0.5) -> None:
        self.min_iou = min_iou
        self.max_missed = max_missed
        self.smoothing = smoothing
        self._tracks: list[Track] = []
        self._next_id = 1

    @property
    def tracks(self) -> list[Track]:
        """Every live track, matched this update or not."""
        return list(self._tracks)

    def update(self, detections: Sequence[Detection]) -> list[Track]:
        """Match a frame's detections; the tracks seen in this frame, in the detections' order."""
        predicted = np.array([t.predicted() for t in self._tracks], np.float64).reshape(-1, 4)
        boxes = np.array([d.box for d in detections], np.float64).reshape(-1, 4)
        overlap = iou_matrix(predicted, boxes)
        matched: dict[int, Track] = {}
        used: set[int] = set()
        for flat in np.argsort(-overlap, axis=None):
            t, d = np.unravel_index(flat, overlap.shape)
            if overlap[t, d] < self.min_iou:
                break
            if int(t) in used or int(d) in matched:
                continue
            used.add(int(t))
            matched[int(d)] = self._follow(self._tracks[int(t)], detections[int(d)])
        for t, track in enumerate(self._tracks):
            if t not in used:
                track.missed += 1
        self._tracks = [t for t in self._tracks if t.missed <= self.max_missed]
        seen = []
        for d, detection in enumerate(detections):
            known = matched.get(d)
            if known is None:
                known = Track(self._next_id, detection, history=[detection.centre])
                self._next_id += 1
                self._tracks.append(known)
            seen.append(known)
        return seen

    def _follow(self, track: Track, detection: Detection) -> Track:
        (ox, oy), (nx, ny) = track.detection.centre, detection.centre
        steps = track.missed + 1
        vx, vy = (nx - ox) / steps, (ny - oy) / steps
        a = self.smoothing
        track.velocity = (a * vx + (1 - a) * track.velocity[0], a * vy + (1 - a) * track.velocity[1])
        track.detection = detection
        track.hits += 1
        track.missed = 0
        track.history = [*track.history[-(HISTORY - 1) :], detection.centre]
        return track
