"""The vision actor: finds the pad, syncs its pose to the world, and reports the cell each
dropped block landed in.

Every SYNC_PERIOD_S it decodes the latest frame and updates the pad's pose (sync.py). For every
drop-off it takes the first frame after the drone has picked a block (the pad as it
was) and the first frame after the drone is clear again (the pad as it is), rectifies both with
the pad's AprilTags, and maps the centroid of the changed region to a cell.
"""

from __future__ import annotations

import argparse
import threading
import time

import cv2
import numpy as np

from llmdrone.actors.registry import add_grid_argument, pad_layout
from llmdrone.actors.runtime import Actor, Bus
from llmdrone.actors.vision.pad import PadFinder, PadPose, changed_cell, decode_jpeg, occupied_cells, rectify
from llmdrone.actors.vision.sync import PadSync, add_sync_arguments
from llmdrone.schemas import keys
from llmdrone.schemas.messages import CameraInfo, DroneEvent, Frame, Observation, SceneRequest, SceneState
from llmdrone.schemas.pad import PadLayout

FRAME_WAIT_S = 5.0
SYNC_PERIOD_S = 1.0


class Vision:
    def __init__(self, actor: Bus, layout: PadLayout, sync: PadSync) -> None:
        self.actor = actor
        self.layout = layout
        self.sync = sync
        self.finder = PadFinder(layout)
        self._info: CameraInfo | None = None
        self._latest: Frame | None = None
        self._new_frame = threading.Condition()
        self._before: dict[tuple[str, int], tuple[np.ndarray, PadPose]] = {}
        self._pose: PadPose | None = None

    def start(self) -> None:
        self.actor.subscribe(keys.CAMERA_FRAME, self.on_frame, queue_size=2)
        self.actor.subscribe(keys.DRONE_EVENT, self.on_drone_event)
        self.actor.serve(keys.VISION_SCENE, self.scene)
        self.actor.subscribe(keys.CAMERA_INFO, self.on_camera_info)

    def on_camera_info(self, info: CameraInfo) -> None:
        self._info = info

    def sync_once(self) -> None:
        """Update the pad's pose from the latest frame, and publish it."""
        with self._new_frame:
            frame = self._latest
        if frame is None:
            return
        image = decode_jpeg(frame.data)
        if image is None:
            return
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        pose = self.sync.update(gray, self._info, frame.stamp_ns, frame.camera)
        if pose is not None:
            self.actor.publish(keys.VISION_PAD, pose)

    def scene(self, request: SceneRequest) -> SceneState:
        """The whole pad as it is: every cell a block covers, from a frame taken after the request."""
        view = self._view_after(request.stamp_ns)
        if view is None:
            return SceneState(stamp_ns=time.time_ns(), pad_found=False)
        return SceneState(stamp_ns=time.time_ns(), pad_found=True, cells=occupied_cells(view[0], self.layout))

    def on_frame(self, frame: Frame) -> None:
        with self._new_frame:
            self._latest = frame
            self._new_frame.notify_all()

    def on_drone_event(self, event: DroneEvent) -> None:
        if event.phase == "released":
            return
        view = self._view_after(event.stamp_ns)
        action = (event.build_id, event.action_id)
        if event.phase == "picked":
            if view is not None:
                self._before[action] = view
            return
        before = self._before.pop(action, None)
        cell, changed_px = None, 0
        if before is not None and view is not None:
            cell, changed_px = changed_cell(before[0], view[0], self.layout)
        observation = Observation(
            build_id=event.build_id,
            action_id=event.action_id,
            stamp_ns=time.time_ns(),
            pad_found=before is not None and view is not None,
            cell=cell,
            changed_px=changed_px,
            tags_seen=view[1].tags_seen if view else [],
        )
        self.actor.publish(keys.VISION_OBSERVATION, observation)
        self.actor.log("info", f"action {event.action_id}: block seen in cell {cell}", changed_px=changed_px)

    def _view_after(self, stamp_ns: int) -> tuple[np.ndarray, PadPose] | None:
        """The rectified pad from the first decodable frame taken after a moment."""
        deadline = time.monotonic() + FRAME_WAIT_S
        with self._new_frame:
            while self._latest is None or self._latest.stamp_ns <= stamp_ns:
                left = deadline - time.monotonic()
                if left <= 0 or not self._new_frame.wait(left):
                    self.actor.log("warning", "no camera frame arrived after a drone event")
                    return None
            frame = self._latest
        image = decode_jpeg(frame.data)
        if image is None:
            self.actor.log("warning", f"frame {frame.seq} from {frame.camera} is not a valid image")
            return None
        pose = self.finder.find(image) or self._pose
        if pose is None:
            self.actor.log("warning", "cannot see all four pad tags")
            return None
        self._pose = pose
        return rectify(image, pose, self.layout), pose


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_grid_argument(parser)
    add_sync_arguments(parser)


def run(actor: Actor, args: argparse.Namespace) -> None:
    layout = pad_layout(args)
    vision = Vision(actor, layout, PadSync(layout, args, actor.log))
    vision.start()
    actor.stop_on_signals()
    actor.log("info", "vision ready")
    while actor.sleep(SYNC_PERIOD_S):
        vision.sync_once()
    actor.log("info", "stopping")
    actor.close()
