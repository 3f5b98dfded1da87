"""Coordinate sync: the pad's pose in the world frame of the drone's positioning, by either of the
paper's two methods.

- hardcoded: the pad lies at a pose measured by hand (``--pad-pose``).
- apriltag: an origin tag lies at a known pose in the world (the pad file's origin_tag_* fields, or
  ``--origin-tag-*``). The camera sees it and the pad's four corner tags; solving each for its
  pose in the camera frame gives the pad's pose in the world:

      T_world_pad = T_world_origin @ inv(T_cam_origin) @ T_cam_pad

  T_cam_pad comes from all 16 corners of the pad's tags at once (their pad-frame coordinates are
  known), which is far more accurate than any one tag; T_cam_origin from the origin tag's own 4
  corners. The camera's intrinsics and distortion come from its CameraInfo. The pose is the mean
  of the syncs since the camera last moved: when the pad's pose in the camera frame jumps by more
  than MOVED_M or MOVED_DEG between syncs, the camera (or the pad) moved, the mean starts again,
  and ``moved_since`` tells the rest of vision that frames before and after are not comparable.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from llmdrone.actors.coordsync import add_pad_pose_arguments, hardcoded_placement, parse_point
from llmdrone.actors.vision.tags import (
    Matrix,
    Tag,
    TagDetector,
    camera_matrix,
    compose,
    difference,
    inverse,
    mean_pose,
    rot_z,
    se3,
    solve_in_plane,
    solve_planar,
    tag_corners,
    to_pose,
)
from llmdrone.schemas.messages import CameraInfo, PadPose, Vec3
from llmdrone.schemas.pad import PadLayout

SyncMethod = Literal["apriltag", "hardcoded"]
OriginPlane = Literal["pad", "own"]
"""How the origin tag's pose in the camera is found: "pad", in the plane of the pad's tags (both
lie flat on the same floor), or "own", from its 4 corners alone."""
MOVED_M = 0.004
"""A jump of the pad's position in the camera frame beyond this between syncs is a camera move."""
MOVED_DEG = 1.0
MEAN_OF = 20
WARN_EVERY_S = 30.0
"""The published pose is the mean of up to this many syncs since the camera last moved."""
PAD_TAGS = (0, 1, 2, 3)

Log = Callable[..., None]


def pad_object_points(layout: PadLayout) -> dict[int, Matrix]:
    """The 4 corners of each of the pad's tags in the pad frame, in the detector's corner order."""
    return {i: tag_corners(centre, layout.tag_m) for i, centre in layout.tag_centres_m().items()}


class OriginTag:
    """The world's origin tag: its id, side, and pose in the world (flat on the floor, turned
    by yaw about z)."""

    def __init__(self, tag_id: int, size_m: float, centre_m: Vec3, yaw_deg: float = 0.0) -> None:
        self.tag_id = tag_id
        self.size_m = size_m
        self.world_from_tag = se3(rot_z(yaw_deg), centre_m)

    @classmethod
    def of(cls, layout: PadLayout, args: argparse.Namespace | None = None) -> OriginTag:
        """The layout's origin tag, with any --origin-tag-* option over it."""
        given = vars(args) if args is not None else {}
        tag_id, size = given.get("origin_tag_id"), given.get("origin_tag_size")
        at, yaw = given.get("origin_tag_at"), given.get("origin_tag_yaw")
        return cls(
            layout.origin_tag_id if tag_id is None else int(tag_id),
            layout.origin_tag_size_m if size is None else float(size),
            layout.origin_tag_centre_m() if at is None else at,
            layout.origin_tag_yaw_deg if yaw is None else float(yaw),
        )


class Estimate:
    """One frame's AprilTag sync: both tags' poses in the camera frame and the pad's in the world."""

    def __init__(self, cam_origin: Matrix, cam_pad: Matrix, world_pad: Matrix, tags: list[int], rms: float):
        self.cam_origin, self.cam_pad, self.world_pad = cam_origin, cam_pad, world_pad
        self.tags_seen, self.reprojection_px = tags, rms


class TagSync:
    """The AprilTag method on one frame, with no memory: the pure part of PadSync."""

    def __init__(
        self,
        layout: PadLayout,
        origin: OriginTag,
        detector: TagDetector | None = None,
        origin_plane: OriginPlane = "pad",
    ) -> None:
        self.layout = layout
        self.origin = origin
        self.origin_plane = origin_plane
        self.detector = detector or TagDetector()
        self._pad_points = pad_object_points(layout)

    def estimate(self, gray: npt.NDArray[Any], info: CameraInfo) -> Estimate | str:
        """The pad's pose from one grey frame, or why there is none."""
        tags = self.detector.detect(gray, want={*PAD_TAGS, self.origin.tag_id})
        missing = [i for i in PAD_TAGS if i not in tags]
        if missing:
            return f"cannot see the pad's tag(s) {missing}"
        if self.origin.tag_id not in tags:
            return f"cannot see the origin tag {self.origin.tag_id}"
        k, distortion = camera_matrix(info)
        cam_pad, pad_rms = self._solve_pad(tags, k, distortion)
        origin_obj = tag_corners((0.0, 0.0), self.origin.size_m)
        origin_img = tags[self.origin.tag_id].corners_px
        if self.origin_plane == "pad":
            cam_origin, origin_rms = solve_in_plane(cam_pad, origin_obj, origin_img, k, distortion)
        else:
            # The pad lies flat, so the origin tag's z axis, seen from the camera, is about the
            # pad's turned by the tag's own tilt in the world. That picks between a small tag's
            # two likely poses.
            expected_normal = cam_pad[:3, :3] @ self.origin.world_from_tag[:3, 2]
            cam_origin, origin_rms = solve_planar(
                origin_obj, origin_img, k, distortion, prefer_normal=expected_normal
            )
        world_pad = compose(self.origin.world_from_tag, inverse(cam_origin), cam_pad)
        rms = math.sqrt((16 * pad_rms**2 + 4 * origin_rms**2) / 20)
        return Estimate(cam_origin, cam_pad, world_pad, sorted([*PAD_TAGS, self.origin.tag_id]), rms)

    def pad_in_camera(self, gray: npt.NDArray[Any], info: CameraInfo) -> Matrix | str:
        """The pad's pose in the camera's frame from the pad's own tags, or why there is none:
        enough to judge the pad in a second camera's view, which need not see the origin tag."""
        tags = self.detector.detect(gray, want=set(PAD_TAGS))
        missing = [i for i in PAD_TAGS if i not in tags]
        if missing:
            return f"cannot see the pad's tag(s) {missing}"
        return self._solve_pad(tags, *camera_matrix(info))[0]

    def _solve_pad(self, tags: Mapping[int, Tag], k: Matrix, distortion: Matrix) -> tuple[Matrix, float]:
        pad_obj = np.concatenate([self._pad_points[i] for i in PAD_TAGS])
        pad_img = np.concatenate([tags[i].corners_px for i in PAD_TAGS])
        return solve_planar(pad_obj, pad_img, k, distortion)


class PadSync:
    """The pad's pose in the world, synced from frames (apriltag) or fixed (hardcoded)."""

    def __init__(
        self,
        layout: PadLayout,
        args: argparse.Namespace,
        log: Log | None = None,
        detector: TagDetector | None = None,
    ) -> None:
        self.layout = layout
        self._detector = detector
        self.method: SyncMethod = getattr(args, "sync", "apriltag")
        self.log = log if log is not None else (lambda level, text, **fields: None)
        placement, warning = hardcoded_placement(args)
        if warning and self.method == "hardcoded":
            self.log("warning", warning)
        self.hardcoded = se3(rot_z(placement.yaw_deg), (placement.x_m, placement.y_m, placement.z_m))
        self.origin_tag = OriginTag.of(layout, args)
        self.origin_plane: OriginPlane = getattr(args, "origin_tag_plane", None) or "pad"
        self._tags: TagSync | None = None
        self._history: list[Estimate] = []
        self._moves: list[int] = []
        self._warned_at: dict[str, float] = {}
        self.pose: PadPose | None = None
        """The latest pose published."""

    def update(
        self, gray: npt.NDArray[Any], info: CameraInfo | None, stamp_ns: int, camera: str
    ) -> PadPose | None:
        """The pad's pose from a grey frame taken at stamp_ns, or None (warned once) when it cannot
        be found."""
        if self.method == "hardcoded":
            self.pose = PadPose(
                stamp_ns=stamp_ns, camera=camera, method="hardcoded", pad_to_world=to_pose(self.hardcoded)
            )
            return self.pose
        if info is None:
            self._warn("no CameraInfo from the camera yet: cannot sync the pad's pose by its AprilTags")
            return None
        estimate = self._tag_sync().estimate(gray, info)
        if isinstance(estimate, str):
            self._warn(f"{estimate}: cannot sync the pad's pose by its AprilTags")
            return None
        self._track(estimate, stamp_ns)
        world_pad = mean_pose([e.world_pad for e in self._history])
        self.pose = PadPose(
            stamp_ns=stamp_ns,
            camera=camera,
            method="apriltag",
            pad_to_world=to_pose(world_pad),
            pad_to_camera=to_pose(estimate.cam_pad),
            tags_seen=estimate.tags_seen,
            reprojection_px=estimate.reprojection_px,
        )
        return self.pose

    def pad_in_camera(self, gray: npt.NDArray[Any], info: CameraInfo) -> Matrix | str:
        """The pad's pose in another camera's frame, from the pad's tags (TagSync.pad_in_camera)."""
        return self._tag_sync().pad_in_camera(gray, info)

    def _tag_sync(self) -> TagSync:
        if self._tags is None:
            self._tags = TagSync(self.layout, self.origin_tag, self._detector, self.origin_plane)
        return self._tags

    def moved_since(self, stamp_ns: int) -> bool:
        """Whether the camera (or the pad) moved after a frame taken at stamp_ns, as far as syncs
        have seen: a move found at a sync is dated to that sync's frame, though it happened some
        time since the sync before. So a drop-off whose before and after frames straddle a move
        is caught once the next sync has run."""
        return any(moved > stamp_ns for moved in self._moves)

    def _track(self, estimate: Estimate, stamp_ns: int) -> None:
        if self._history:
            was = mean_pose([e.cam_pad for e in self._history])
            moved_m, moved_deg = difference(was, estimate.cam_pad)
            if moved_m > MOVED_M or moved_deg > MOVED_DEG:
                self._moves.append(stamp_ns)
                self._history.clear()
                self.log(
                    "warning",
                    "the camera moved: re-synced the pad's pose",
                    moved_mm=f"{moved_m * 1000:.1f}",
                    turned_deg=f"{moved_deg:.2f}",
                )
        self._history = [*self._history, estimate][-MEAN_OF:]

    def _warn(self, text: str) -> None:
        """At most one warning of a kind (which tags are missing aside) every WARN_EVERY_S: the
        drone hides a tag on every pass over it."""
        kind, now = text.split("[")[0], time.monotonic()
        if now - self._warned_at.get(kind, -WARN_EVERY_S) >= WARN_EVERY_S:
            self._warned_at[kind] = now
            self.log("warning", text)


def add_sync_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("coordinate sync: the pad's pose in the world")
    group.add_argument(
        "--sync",
        choices=["apriltag", "hardcoded"],
        default="apriltag",
        help="apriltag: from the origin tag and the pad's tags, seen by the calibrated camera; "
        "hardcoded: --pad-pose (default apriltag)",
    )
    group.add_argument(
        "--origin-tag-id",
        type=int,
        default=None,
        help="id of the origin tag (tag36h11; default the pad file's, 4)",
    )
    group.add_argument(
        "--origin-tag-at",
        type=parse_point,
        default=None,
        metavar="X,Y,Z",
        help="world position of the origin tag's centre, metres, the tag lying flat (default the pad "
        "file's: beside the pad's right edge)",
    )
    group.add_argument(
        "--origin-tag-size",
        type=float,
        default=None,
        metavar="M",
        help="side of its black square (default 0.04)",
    )
    group.add_argument(
        "--origin-tag-yaw",
        type=float,
        default=None,
        metavar="DEG",
        help="its turn about z; 0 has its top towards the world's +y (default 0)",
    )
    group.add_argument(
        "--origin-tag-plane",
        choices=["pad", "own"],
        default="pad",
        help="pad: the origin tag lies in the plane of the pad's tags (both flat on one floor), which "
        "fixes its tilt far better than its own 4 corners; own: from its 4 corners alone (default pad)",
    )
    add_pad_pose_arguments(group)
