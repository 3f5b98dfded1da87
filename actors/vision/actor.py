"""The vision actor: the pad's pose, every pickup, every drop-off, and the pad's whole state.

- Every SYNC_PERIOD_S it decodes the latest frame and updates the pad's pose in the world
  (sync.py), which it publishes for coordsync; a camera that moved is re-synced.
- While the drone is away from the supply, the pickup watch follows the supply's blocks
  (pickup.py) on every frame. When the drone has picked and flown on, it says whether the block
  left its slot.
- For every drop-off it compares a frame from when the drone has picked its block (the pad as
  it was) with one from when the drone is clear again (the pad as it is): the block detector's
  count on the pad, and the changed region, which the current-state detector (state.py) turns
  into a cell and a level.
- Asked for the whole pad, it answers with every occupied cell and its height. Asked whether
  the pad holds a belief, it judges the belief in a fresh frame (verify.py); what that view cannot
  tell (a stack's top over a neighbour along its line of sight) every other camera on the bus may
  settle, each in a fresh frame of its own, posed on the pad by the pad's tags; their doubts of a
  stack's height stand beside its own.

Bad frames (not an image, another size than the camera's, no tags) are logged and skipped; the
actor keeps running.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from llmdrone.actors.registry import add_grid_argument, pad_layout
from llmdrone.actors.runtime import Actor, Bus
from llmdrone.actors.vision.detector import (
    BlockDetector,
    DetectorError,
    add_detector_arguments,
    load_detector,
)
from llmdrone.actors.vision.pad import (
    PadFinder,
    PadPose,
    blocks_on_pad,
    decode_jpeg,
    occupied_cells,
    rectify,
    work_area,
)
from llmdrone.actors.vision.pickup import PickupWatch, slot_box, supply_view
from llmdrone.actors.vision.state import (
    MAX_BLOCK_FRACTION,
    MIN_BLOCK_FRACTION,
    Block,
    OtherView,
    PadCamera,
    Region,
    believed_blocks,
    block_area_px,
    by_homography,
    changed_regions,
    classify,
    pad_roi,
)
from llmdrone.actors.vision.sync import PadSync, add_sync_arguments, pad_object_points
from llmdrone.actors.vision.tags import compose, from_pose, inverse, to_pose
from llmdrone.actors.vision.verify import settle, verify
from llmdrone.schemas import keys
from llmdrone.schemas.messages import (
    CameraInfo,
    Cell,
    CellDoubt,
    CellState,
    DroneEvent,
    Frame,
    Observation,
    Outline,
    PickupObservation,
    SceneRequest,
    SceneState,
    Vec3,
    VisionOverlay,
)
from llmdrone.schemas.pad import PadLayout

FRAME_WAIT_S = 5.0
RECENT_FRAMES = 32
"""Frames kept, so that an event handled late is judged on the first frame after it, not on the
newest: a vision actor that falls behind (a busy machine, a replay at 4x) saw the block already
down in its "before" frame, and so no change."""
OTHER_FRAMES = 4
"""Frames kept of each other camera: the whole-pad check looks at one taken after it was asked,
and a drop-off at one from before it and one from after."""
SYNC_PERIOD_S = 1.0
FEATURES_EVERY = 3
"""While it watches the supply, vision draws the tracked features over every third frame."""
CANDIDATE_REGIONS = 3
"""Changed regions tried, largest first, for the one on the grid."""
WARN_EVERY_S = 10.0
"""A bad frame is logged at most this often, with how many came since."""
DISTURBED_FROM = 1.25
"""A drop-off whose change is this many times its block's image moved more than its block. In
bench/builds.py's windy builds a block alone changed 0.90 to 1.02 times its image (84 drop-offs);
the two that left a pair of blocks leaning on each other, reported done as seated, 1.36 and 1.47."""


@dataclass(frozen=True)
class Snapshot:
    """A decoded frame, with the pad found in it."""

    image: np.ndarray
    view: PadPose
    frame: Frame
    blocks_on_pad: int
    boxes: list[tuple[float, float, float, float]]
    """The detector's blocks on the pad."""
    blocks: list[Block]
    """What vision believed was on the pad when the frame came: a drop-off's block can only have
    come to rest on what was there before it, whatever a look at the whole pad since has seen."""

    @property
    def stamp_ns(self) -> int:
        return self.frame.stamp_ns


class Vision:
    def __init__(
        self, actor: Bus, layout: PadLayout, sync: PadSync, detector: BlockDetector, camera: str = ""
    ) -> None:
        self.actor = actor
        self.camera = camera
        """The camera vision judges, by its frames' name; "" until one of keys.DEFAULT_CAMERAS is
        heard."""
        self.layout = layout
        self.sync = sync
        self.detector = detector
        self.finder = PadFinder(layout)
        self.pickups = PickupWatch(detector)
        self.heights: dict[Cell, int] = {}
        """What vision believes is on the pad: blocks per cell."""
        self.measured: dict[tuple[Cell, int], Block] = {}
        """Each block of a cell and level as vision measured it when it landed."""
        self._info: CameraInfo | None = None
        self._latest: Frame | None = None
        self._recent: deque[Frame] = deque(maxlen=RECENT_FRAMES)
        self._others: dict[str, deque[Frame]] = {}
        """Other cameras' latest frames, by camera name."""
        self._others_info: dict[str, CameraInfo] = {}
        self._new_frame = threading.Condition()
        self._before: dict[tuple[str, int], Snapshot] = {}
        self._others_before: dict[tuple[str, int], dict[str, Frame]] = {}
        """Each other camera's frame from before a drop-off: the latest when its block was picked."""
        self._picked_at: dict[tuple[str, int], Vec3] = {}
        self._pose: PadPose | None = None
        self._bad_frames = 0
        self._warned_at: dict[str, float] = {}

    def start(self) -> None:
        self.actor.subscribe(keys.CAMERA_INFO, self.on_camera_info)
        self.actor.subscribe(keys.CAMERA_FRAME, self.on_frame, queue_size=2)
        self.actor.subscribe(keys.DRONE_EVENT, self.on_drone_event)
        self.actor.serve(keys.VISION_SCENE, self.scene)

    # --- frames ------------------------------------------------------------------------------------

    def on_camera_info(self, info: CameraInfo) -> None:
        if self._follows(info.camera):
            self._info = info
        else:
            self._others_info[info.camera] = info

    def _follows(self, camera: str) -> bool:
        """Whether frames of this camera are the ones vision judges: those of --camera, or else of
        the first of keys.DEFAULT_CAMERAS heard. Another camera's frames would mix two views."""
        if not self.camera and camera in keys.DEFAULT_CAMERAS:
            self.camera = camera
            self.actor.log("info", f"vision follows camera {camera!r}")
        if camera != self.camera and camera not in self._others:
            followed = repr(self.camera) if self.camera else " or ".join(map(repr, keys.DEFAULT_CAMERAS))
            self.actor.log(
                "info",
                f"vision follows {followed} (--camera); camera {camera!r} judges only the whole-pad check",
            )
            with self._new_frame:
                self._others[camera] = deque(maxlen=OTHER_FRAMES)
        return camera == self.camera

    def on_frame(self, frame: Frame) -> None:
        if not self._follows(frame.camera):
            with self._new_frame:
                self._others[frame.camera].append(frame)
                self._new_frame.notify_all()
            return
        info = self._info
        if info is not None and (frame.width_px, frame.height_px) != (info.width_px, info.height_px):
            self._warn(
                "size",
                f"frame {frame.seq} from {frame.camera} is {frame.width_px}x{frame.height_px}, but the "
                f"camera's calibration is for {info.width_px}x{info.height_px}: skipped",
            )
            return
        with self._new_frame:
            self._latest = frame
            self._recent.append(frame)
            self._new_frame.notify_all()
        if self.pickups.armed:
            gray = self._decode(frame, cv2.IMREAD_GRAYSCALE)
            if gray is not None:
                self.pickups.step(gray)
                if frame.seq % FEATURES_EVERY == 0:
                    self._overlay(frame, "features", points=self.pickups.features())

    def sync_once(self) -> None:
        """Update the pad's pose from the latest frame, and publish it."""
        with self._new_frame:
            frame = self._latest
        if frame is None:
            return
        gray = self._decode(frame, cv2.IMREAD_GRAYSCALE)
        if gray is None:
            return
        pose = self.sync.update(gray, self._info, frame.stamp_ns, frame.camera)
        if pose is not None:
            self.actor.publish(keys.VISION_PAD, pose)
            camera = self._pad_camera()
            if camera is not None:
                self._overlay(frame, "pad", _pad_outlines(camera, self.layout))

    # --- the whole pad -----------------------------------------------------------------------------

    def scene(self, request: SceneRequest) -> SceneState:
        """The whole pad as it is, from a frame taken after the request: every cell a block
        covers, with its height as vision's record has it; and, when the request says what it
        expects, every cell where the frame disagrees with that (verify.py)."""
        shot = self._snapshot_after(request.stamp_ns, count=False)
        if shot is None:
            return SceneState(stamp_ns=time.time_ns(), pad_found=False, reason="no frame with the pad's tags")
        view = shot.view
        camera = self._pad_camera()
        doubts = None
        views: list[str] = []
        settled: list[CellDoubt] = []
        if request.expect is not None:
            if camera is None:
                return SceneState(
                    stamp_ns=time.time_ns(),
                    pad_found=False,
                    reason="the camera's pose on the pad is not known yet, so a belief cannot be checked",
                )
            believed = {c.cell: c.height for c in request.expect}
            doubts = verify(shot.image, camera, self.layout, believed)
            views, settled = self._settle(doubts, believed, request.stamp_ns)
        eye_m = None
        if camera is not None:
            # Blocks are looked for at the height of their tops: a block's top seen through the
            # pad plane's homography lies beyond its cell, away from the camera.
            view = PadPose(camera.plane_to_pad(self.layout.block_m), view.tags_seen, view.tag_px)
            eye_m = (float(camera.centre_m[0]), float(camera.centre_m[1]), float(camera.centre_m[2]))
        seen = occupied_cells(rectify(shot.image, view, self.layout), self.layout, eye_m)
        if request.expect is not None and doubts == []:
            # A belief the frame bears out, cell by cell and level by level, becomes vision's
            # record. The cells seen above never do: a stacked block may show as one in the next
            # cell, and every later drop-off would be judged against that phantom.
            self.heights = {c.cell: c.height for c in request.expect}
            self.measured = {k: b for k, b in self.measured.items() if k[1] < self.heights.get(k[0], 0)}
        occupancy = [
            CellState(cell=c, height=self.heights.get(c, 1), confidence=1.0 if c in self.heights else 0.8)
            for c in seen
        ]
        return SceneState(
            stamp_ns=time.time_ns(),
            pad_found=True,
            cells=seen,
            occupancy=occupancy,
            doubts=doubts,
            views=views,
            settled=settled,
        )

    def _settle(
        self, doubts: list[CellDoubt], believed: dict[Cell, int], stamp_ns: int
    ) -> tuple[list[str], list[CellDoubt]]:
        """Every other camera judges the belief too (verify.settle: what the followed view cannot
        tell it settles, and its doubts of a stack's height stand). Changes doubts in place;
        returns the cameras that judged, the followed one first, and the doubts they settled."""
        views, settled = [self.camera], []
        with self._new_frame:
            others = sorted(self._others)
        for name in others:
            other = self._other_doubts(name, believed, stamp_ns)
            if isinstance(other, str):
                self._warn(f"other-{name}", f"camera {name!r} could not judge the whole pad: {other}")
                continue
            views.append(name)
            doubts[:], now = settle(doubts, other, name)
            settled += now
        return views, settled

    def _other_doubts(self, name: str, believed: dict[Cell, int], stamp_ns: int) -> list[CellDoubt] | str:
        """Another camera's judgement of a belief, in its first frame after stamp_ns, or why there
        is none."""
        seen = self._other_image_after(name, stamp_ns)
        if isinstance(seen, str):
            return seen
        image, camera = seen
        return verify(image, camera, self.layout, believed)

    def _other_image_after(self, name: str, stamp_ns: int) -> tuple[np.ndarray, PadCamera] | str:
        """Another camera's first frame after stamp_ns, decoded, with the camera's pose on the pad
        found in it; or why there is none."""
        info = self._others_info.get(name)
        if info is None:
            return "no CameraInfo from it yet"
        frame = self._other_frame_after(name, stamp_ns)
        if isinstance(frame, str):
            return frame
        image = self._decode(frame, cv2.IMREAD_COLOR)
        if image is None:
            return f"its frame {frame.seq} is not a valid image"
        if (image.shape[1], image.shape[0]) != (info.width_px, info.height_px):
            size = f"{image.shape[1]}x{image.shape[0]}"
            return f"its frame is {size}, its calibration for {info.width_px}x{info.height_px}"
        pose = self.sync.pad_in_camera(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), info)
        if isinstance(pose, str):
            return pose
        return image, PadCamera.from_pose(info, to_pose(pose))

    # --- pickups and drop-offs ---------------------------------------------------------------------

    def on_drone_event(self, event: DroneEvent) -> None:
        action = (event.build_id, event.action_id)
        if event.phase == "picked":
            self._picked_at[action] = event.position_m
            shot = self._snapshot_after(event.stamp_ns)
            if shot is not None:
                self._before[action] = shot
            with self._new_frame:
                self._others_before[action] = {
                    name: frames[-1] for name, frames in self._others.items() if frames
                }
        elif event.phase == "released":
            self._judge_pickup(event, self._picked_at.pop(action, None))
        else:
            self._judge_drop_off(event, self._before.pop(action, None), self._others_before.pop(action, {}))
            self._arm_pickups(event.stamp_ns)

    def _arm_pickups(self, stamp_ns: int) -> None:
        """Start following the supply's blocks, from a frame with the drone clear of it."""
        with self._new_frame:
            frame = self._latest
        image = self._decode(frame, cv2.IMREAD_COLOR) if frame is not None else None
        camera = self._world_camera()
        if image is None or camera is None:
            return
        supply, up = supply_view(camera.project, self.layout, image.shape)
        view = self._pose
        if view is None:
            return
        self.pickups.arm(image, work_area(view, self.layout, image.shape), supply, up)
        if frame is not None:
            boxes = [_box_outline(b.box, f"block {b.track_id}") for b in self.pickups.blocks]
            self._overlay(frame, "supply", boxes, self.pickups.features())

    def _judge_pickup(self, event: DroneEvent, picked_at: Vec3 | None) -> None:
        """Once the drone has flown on from the supply to the pad: did the block leave its slot?"""
        camera = self._world_camera()
        with self._new_frame:
            frame = self._latest
        gray = self._decode(frame, cv2.IMREAD_GRAYSCALE) if frame is not None else None
        picked, lift, reason = None, 0.0, "vision was not following the supply"
        if self.pickups.armed and camera is not None and gray is not None and picked_at is not None:
            slot = self._slot_under(picked_at)
            near = [s for s in (slot - 1, slot, slot + 1) if 0 <= s < self.layout.supply_slots]
            verdict = self.pickups.verdict(gray, [slot_box(camera.project, self.layout, s) for s in near])
            picked, lift, reason = verdict.picked, verdict.lift_px, verdict.reason
        self.pickups.disarm()
        self.actor.publish(
            keys.VISION_PICKUP,
            PickupObservation(
                build_id=event.build_id,
                action_id=event.action_id,
                stamp_ns=time.time_ns(),
                picked=picked,
                lift_px=lift,
                reason=reason,
            ),
        )
        if picked is False:
            self.actor.log("warning", f"action {event.action_id}: no block left the supply: {reason}")

    def _slot_under(self, position_m: Vec3) -> int:
        """The supply slot nearest where the drone picked (an event's position is in the world)."""
        slots = range(self.layout.supply_slots)
        return min(
            slots,
            key=lambda i: float(np.hypot(*np.subtract(self.layout.supply_slot_m(i)[:2], position_m[:2]))),
        )

    def _judge_drop_off(self, event: DroneEvent, before: Snapshot | None, others: dict[str, Frame]) -> None:
        after = self._snapshot_after(event.stamp_ns)
        reason, cell, level, area, region, lone_px = "", None, 0, 0, None, 0
        if before is None or after is None:
            reason = "no frame with the pad's tags from before and after the drop-off"
        elif self.sync.moved_since(before.stamp_ns):
            reason = "the camera moved during the drop-off: re-synced; the block is found from the whole pad"
        else:
            views = self._other_views(others, event.stamp_ns)
            cell, level, area, reason, region, block = self._locate(before, after, views)
            lone_px = self._block_px(cell, level, after.image.shape) if cell is not None else 0
            if cell is not None and block is not None:
                self.measured[(cell, level)] = block
        if cell is not None:
            self.heights[cell] = level + 1
        observation = Observation(
            build_id=event.build_id,
            action_id=event.action_id,
            stamp_ns=time.time_ns(),
            pad_found=before is not None and after is not None,
            cell=cell,
            changed_px=area,
            tags_seen=after.view.tags_seen if after else [],
            level=level,
            blocks_before=before.blocks_on_pad if before else -1,
            blocks_after=after.blocks_on_pad if after else -1,
            reason=reason,
            block_px=lone_px,
            disturbed=bool(lone_px) and area > DISTURBED_FROM * lone_px,
        )
        self.actor.publish(keys.VISION_OBSERVATION, observation)
        if after is not None:
            outlines = [_box_outline(box, "block") for box in after.boxes]
            if region is not None:
                outlines += _region_outlines(region, f"cell {cell}, level {level}" if cell else reason)
            self._overlay(after.frame, "drop-off", outlines)
        where = (
            f"cell {cell}" + (f", stacked {level} high" if level else "") if cell else f"nowhere: {reason}"
        )
        self.actor.log(
            "info", f"action {event.action_id}: block seen in {where}", changed_px=area, block_px=lone_px
        )
        if observation.disturbed:
            self.actor.log(
                "warning",
                f"action {event.action_id}: the drop-off changed {area / lone_px:.2f} times its block's "
                "image: it moved more than its own block",
            )

    def _other_views(self, befores: dict[str, Frame], stamp_ns: int) -> list[OtherView]:
        """Every other camera's view of a drop-off, for the classifier to score its fits in: its
        frame from before, what changed since in its first frame after stamp_ns, and its pose on
        the pad from that frame. A camera that cannot give one is left out, with a warning."""
        views = []
        for name, before in befores.items():
            view = self._other_view(name, before, stamp_ns)
            if isinstance(view, str):
                self._warn(f"drop-off-{name}", f"camera {name!r} could not judge a drop-off: {view}")
            else:
                views.append(view)
        return views

    def _other_view(self, name: str, before: Frame, stamp_ns: int) -> OtherView | str:
        seen = self._other_image_after(name, stamp_ns)
        if isinstance(seen, str):
            return seen
        new, camera = seen
        old = self._decode(before, cv2.IMREAD_COLOR)
        if old is None or old.shape != new.shape:
            return f"its frame {before.seq} from before is not a valid image of the same size"
        changed = np.zeros(new.shape[:2], bool)
        for region in changed_regions(old, new, pad_roi(camera, self.layout, new.shape)):
            changed |= region.mask
        return OtherView(camera, old, changed)

    def _other_frame_after(self, name: str, stamp_ns: int) -> Frame | str:
        """Another camera's first frame after stamp_ns, or why there is none in FRAME_WAIT_S."""
        deadline = time.monotonic() + FRAME_WAIT_S
        with self._new_frame:
            frames = self._others[name]
            while not frames or frames[-1].stamp_ns <= stamp_ns:
                left = deadline - time.monotonic()
                if left <= 0 or not self._new_frame.wait(left):
                    return f"no frame of it in {FRAME_WAIT_S:g} s"
            return next(f for f in frames if f.stamp_ns > stamp_ns)

    def _locate(
        self, before: Snapshot, after: Snapshot, others: list[OtherView]
    ) -> tuple[Cell | None, int, int, str, Region | None, Block | None]:
        """The new block's cell, level, changed area and the block as measured, or why none was
        found."""
        camera = self._pad_camera()
        shape = after.image.shape
        roi = pad_roi(camera, self.layout, shape) if camera is not None else None
        mid = (self.layout.cells // 2, self.layout.cells // 2)
        if camera is not None:
            lone_px = block_area_px(camera, self.layout, mid, shape)
        else:
            lone_px = int(
                (self.layout.block_m / self.layout.cell_m) ** 2 * _cell_px(after.view, self.layout) ** 2
            )
        regions = changed_regions(before.image, after.image, roi, int(MAX_BLOCK_FRACTION * lone_px))
        more = after.blocks_on_pad > before.blocks_on_pad
        if not regions:
            why = "the detector counts one more block, but nothing changed" if more else "nothing changed"
            return None, 0, 0, why, None, None
        if regions[0].area_px < MIN_BLOCK_FRACTION * lone_px and not more:
            return None, 0, regions[0].area_px, "the change is too small for a block", regions[0], None
        # The largest change on the grid is the block; one off it (the drone's edge, a hand) is not.
        for region in regions[:CANDIDATE_REGIONS]:
            point = by_homography(after.view.image_to_pad, region.centroid_px)
            if camera is None:
                cell = self.layout.cell_at(*point)
                if cell is not None:
                    return cell, 0, region.area_px, "", region, None
                continue
            placement = classify(
                region, before.image, camera, self.layout, before.blocks, point, lone_px, others=others
            )
            if placement.cell is not None:
                return placement.cell, placement.level, region.area_px, "", region, placement.block
        return None, 0, regions[0].area_px, "the change is off the grid", regions[0], None

    # --- helpers -----------------------------------------------------------------------------------

    def _block_px(self, cell: Cell, level: int, shape: tuple[int, ...]) -> int:
        """The image area of one block resting in a cell at a level; 0 when the camera's pose on
        the pad is not known."""
        camera = self._pad_camera()
        return block_area_px(camera, self.layout, cell, shape, level) if camera is not None else 0

    def _pad_camera(self) -> PadCamera | None:
        """The camera in the pad frame, from the last AprilTag sync and the calibration."""
        pose, info = self.sync.pose, self._info
        if pose is None or pose.pad_to_camera is None or info is None:
            return None
        return PadCamera.from_pose(info, pose.pad_to_camera)

    def _world_camera(self) -> PadCamera | None:
        """The camera in the world frame, where the supply is."""
        pose, info = self.sync.pose, self._info
        if pose is None or pose.pad_to_camera is None or info is None:
            return None
        camera_world = compose(from_pose(pose.pad_to_camera), inverse(from_pose(pose.pad_to_world)))
        return PadCamera(
            PadCamera.from_pose(info, pose.pad_to_camera).k,
            np.asarray(info.distortion, np.float64),
            camera_world[:3, :3],
            camera_world[:3, 3],
        )

    def _snapshot_after(self, stamp_ns: int, count: bool = True) -> Snapshot | None:
        """The first decodable frame taken after a moment, with the pad found in it."""
        deadline = time.monotonic() + FRAME_WAIT_S
        with self._new_frame:
            while self._latest is None or self._latest.stamp_ns <= stamp_ns:
                left = deadline - time.monotonic()
                if left <= 0 or not self._new_frame.wait(left):
                    self._warn("no-frame", "no camera frame arrived after a drone event")
                    return None
            frame = next(f for f in self._recent if f.stamp_ns > stamp_ns)
        image = self._decode(frame, cv2.IMREAD_COLOR)
        if image is None:
            return None
        view = self.finder.find(image)
        if view is None:
            self._warn(
                "tags", "cannot see all four pad tags: the drone may hide one; using the last pad seen"
            )
            view = self._pose
        if view is None:
            return None
        self._pose = view
        found = blocks_on_pad(self.detector, image, view, self.layout) if count else []
        return Snapshot(
            image,
            view,
            frame,
            len(found) if count else -1,
            [d.box for d in found],
            believed_blocks(self.heights, self.measured, self.layout),
        )

    def _overlay(
        self,
        frame: Frame,
        kind: Literal["pad", "supply", "features", "drop-off"],
        outlines: list[Outline] | None = None,
        points: list[tuple[float, float]] | None = None,
    ) -> None:
        self.actor.publish(
            keys.VISION_OVERLAY,
            VisionOverlay(
                stamp_ns=frame.stamp_ns,
                camera=frame.camera,
                kind=kind,
                outlines=outlines or [],
                points_px=points or [],
            ),
        )

    def _decode(self, frame: Frame, flags: int) -> np.ndarray | None:
        image = decode_jpeg(frame.data, flags)
        if image is None:
            self._bad_frames += 1
            self._warn("bad", f"frame {frame.seq} from {frame.camera} is not a valid image: skipped")
        return image

    def _warn(self, kind: str, text: str) -> None:
        now = time.monotonic()
        if now - self._warned_at.get(kind, -WARN_EVERY_S) >= WARN_EVERY_S:
            self._warned_at[kind] = now
            self.actor.log("warning", text, bad_frames=self._bad_frames)


def _box_outline(box: tuple[float, float, float, float], label: str) -> Outline:
    x0, y0, x1, y1 = (float(v) for v in box)
    return Outline(points_px=[(x0, y0), (x1, y0), (x1, y1), (x0, y1)], label=label)


def _region_outlines(region: Region, label: str) -> list[Outline]:
    contours, _ = cv2.findContours(region.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [
        Outline(points_px=[(float(x), float(y)) for x, y in c.reshape(-1, 2)], label=label if i == 0 else "")
        for i, c in enumerate(contours)
    ]


def _pad_outlines(camera: PadCamera, layout: PadLayout) -> list[Outline]:
    """The grid's edge and the four corner tags, where the pad's pose puts them in the image."""
    s = layout.size_m
    shapes = {"": np.array([(0, 0, 0), (s, 0, 0), (s, s, 0), (0, s, 0)], np.float64)}
    shapes |= {f"tag {i}": corners for i, corners in pad_object_points(layout).items()}
    return [
        Outline(points_px=[(float(x), float(y)) for x, y in camera.project(points)], label=label)
        for label, points in shapes.items()
    ]


def _cell_px(view: PadPose, layout: PadLayout) -> float:
    """About how many pixels a cell spans, from the tags' spread."""
    points = np.array(list(view.tag_px.values()))
    span = np.linalg.norm(points.max(axis=0) - points.min(axis=0)) / np.sqrt(2)
    centres = layout.tag_centres_m()
    return float(span / ((centres[2][0] - centres[0][0]) / layout.cell_m))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    parser.add_argument(
        "--camera",
        default="",
        metavar="NAME",
        help="the camera to judge, by its frames' name (the sim's overhead one is sim, the camera "
        "actor's its --name); frames of other cameras are left alone (default: the first of "
        f"{' and '.join(keys.DEFAULT_CAMERAS)} heard)",
    )
    add_sync_arguments(parser)
    add_detector_arguments(parser)


def run(actor: Actor, args: argparse.Namespace) -> None:
    layout = pad_layout(args)
    try:
        detector = load_detector(args)
    except DetectorError as exc:
        raise SystemExit(f"vision: {exc}") from None
    vision = Vision(actor, layout, PadSync(layout, args, actor.log), detector, args.camera)
    vision.start()
    actor.stop_on_signals()
    actor.log("info", f"vision ready: {detector.name} block detector, {args.sync} coordinate sync")
    while actor.sleep(SYNC_PERIOD_S):
        vision.sync_once()
    actor.log("info", "stopping")
    actor.close()
