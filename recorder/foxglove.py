"""Foxglove views of bus messages, shared by the recording (mcapfile.py) and the live view (view.py),
so that what a build shows live and what its file shows afterwards are the same messages, byte for
byte.

Each view is a message of foxglove-sdk's well-known schemas (``foxglove.messages``), encoded as
protobuf with the SDK's FileDescriptorSet as its schema, like the camera images (images.py): logs
as foxglove.Log, the pad, its tags, the drone and the camera as foxglove.FrameTransform (the pad at
the world origin until vision publishes its pose, then where vision found it), the planned and
observed blocks as foxglove.SceneUpdate cubes, and vision's findings as foxglove.ImageAnnotations
over the camera's image. The drone's state (pose, battery) and the build's progress fit no
well-known schema: their views are the bus messages themselves, as JSON with their JSON schema, on
topics under ``/<site>/`` where Foxglove's message paths reach their fields.

A recording keeps these views on channels marked ``derived``, beside the raw channels; replay uses
only the raw ones.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from typing import Any

from foxglove import Schema
from foxglove.messages import (
    Color,
    CompressedImage,
    CubePrimitive,
    Duration,
    FrameTransform,
    ImageAnnotations,
    Log,
    LogLevel,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextAnnotation,
    Timestamp,
    Vector3,
)

from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout


def inline_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """A JSON schema with every ``$ref`` into ``$defs`` replaced by the definition itself."""
    defs = schema.get("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref", "")
            if ref.startswith("#/$defs/"):
                return resolve(defs[ref.removeprefix("#/$defs/")])
            return {k: resolve(v) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [resolve(v) for v in node]
        return node

    return resolve(schema)


SCHEMA_PREFIX = "llmdrone."


@functools.cache
def bus_schema(type_: type[m.Message]) -> Schema:
    """A bus message type's schema for its JSON: ``llmdrone.<Type>``, its JSON schema inlined."""
    data = json.dumps(inline_schema(codec.json_schema(type_))).encode()
    return Schema(name=SCHEMA_PREFIX + type_.__name__, encoding="jsonschema", data=data)


def message_encoding(schema: Schema) -> str:
    """How a channel with this schema encodes its messages."""
    return "protobuf" if schema.encoding == "protobuf" else "json"


@dataclass(frozen=True)
class ViewChannel:
    """A channel of views: its topic under ``/<site>/`` (a camera's has ``{camera}`` in it), its
    schema, and the bus topics whose messages it is made from."""

    name: str
    schema: Schema
    sources: tuple[keys.Topic, ...]

    def topic(self, site: str, camera: str = "") -> str:
        return f"/{site}/" + self.name.format(camera=camera)


LOG = ViewChannel("log", Log.get_schema(), (keys.EVERY_LOG,))
TF = ViewChannel("tf", FrameTransform.get_schema(), (keys.DRONE_STATE, keys.SIM_TRUTH, keys.VISION_PAD))
PLAN = ViewChannel("scene/plan", SceneUpdate.get_schema(), (keys.PLANNER_PLAN,))
OBSERVED = ViewChannel("scene/observed", SceneUpdate.get_schema(), (keys.VISION_OBSERVATION,))
DRONE = ViewChannel("drone", bus_schema(m.DroneState), (keys.DRONE_STATE,))
PROGRESS = ViewChannel("progress", bus_schema(m.BuildProgress), (keys.PLANNER_PROGRESS,))
IMAGE = ViewChannel("camera/{camera}/image", CompressedImage.get_schema(), (keys.CAMERA_FRAME,))
"""A camera's frames: recorded once, as the raw channel that replay reads back (images.py)."""
RGBA = tuple[float, float, float, float]
OVERLAY_RGBA: dict[str, RGBA] = {
    "pad": (0.1, 0.8, 0.2, 1.0),
    "supply": (1.0, 0.8, 0.0, 1.0),
    "features": (0.0, 0.9, 1.0, 1.0),
    "drop-off": (1.0, 0.2, 0.8, 1.0),
}
OVERLAYS = {
    kind: ViewChannel(f"camera/{{camera}}/{kind}", ImageAnnotations.get_schema(), (keys.VISION_OVERLAY,))
    for kind in OVERLAY_RGBA
}
SITE_CHANNELS = (LOG, TF, PLAN, OBSERVED, DRONE, PROGRESS)
CAMERA_CHANNELS = (IMAGE, *OVERLAYS.values())


@dataclass(frozen=True)
class View:
    """One derived message: its channel's topic and schema, and the message, encoded."""

    topic: str
    schema: Schema
    data: bytes


def _view(channel: ViewChannel, site: str, message: Any, camera: str = "") -> View:
    """A view of foxglove-sdk's message, or of a bus message (a JSON channel's)."""
    data = codec.to_json(message) if isinstance(message, m.Message) else message.encode()
    return View(channel.topic(site, camera), channel.schema, data)


_LOG_LEVELS = {
    "debug": LogLevel.Debug,
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "error": LogLevel.Error,
}
PLANNED_RGBA: RGBA = (0.4, 0.6, 0.9, 0.35)
OBSERVED_RGBA: RGBA = (0.85, 0.15, 0.1, 1.0)
_CLEAR: RGBA = (0.0, 0.0, 0.0, 0.0)
_LABEL_BACKGROUND: RGBA = (0.0, 0.0, 0.0, 0.5)


def _time(stamp_ns: int) -> Timestamp:
    return Timestamp(*divmod(stamp_ns, 1_000_000_000))


def _color(rgba: RGBA) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _vector(xyz: tuple[float, float, float] | list[float]) -> Vector3:
    return Vector3(x=xyz[0], y=xyz[1], z=xyz[2])


def _identity() -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _transform(stamp_ns: int, parent: str, child: str, xyz: tuple[float, float, float]) -> FrameTransform:
    return FrameTransform(
        timestamp=_time(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=_vector(xyz),
        rotation=_identity(),
    )


def _rotate(xyzw: tuple[float, float, float, float], v: tuple[float, float, float]) -> list[float]:
    """A vector turned by a unit quaternion: v + 2w (q x v) + 2 q x (q x v)."""
    x, y, z, w = xyzw
    cx, cy, cz = y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return [v[0] + 2 * (w * cx + dx), v[1] + 2 * (w * cy + dy), v[2] + 2 * (w * cz + dz)]


def _pose_transform(
    stamp_ns: int, parent: str, child: str, pose: m.Pose, invert: bool = False
) -> FrameTransform:
    """The child frame's pose in the parent's; invert when the pose is the parent's in the child's."""
    x, y, z, w = pose.rotation_xyzw
    norm = (x * x + y * y + z * z + w * w) ** 0.5
    q = (x / norm, y / norm, z / norm, w / norm)
    t = list(pose.translation_m)
    if invert:
        q = (-q[0], -q[1], -q[2], q[3])
        t = [-c for c in _rotate(q, pose.translation_m)]
    return FrameTransform(
        timestamp=_time(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=_vector(t),
        rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _annotations(msg: m.VisionOverlay) -> ImageAnnotations:
    """Vision's findings over the frame they came from: outlines as line loops with their
    labels, features as points."""
    stamp, rgba = _time(msg.stamp_ns), OVERLAY_RGBA[msg.kind]

    def points(
        kind: PointsAnnotationType, pixels: list[tuple[float, float]], thickness: float
    ) -> PointsAnnotation:
        return PointsAnnotation(
            timestamp=stamp,
            type=kind,
            points=[Point2(x=x, y=y) for x, y in pixels],
            outline_color=_color(rgba),
            fill_color=_color(_CLEAR),
            thickness=thickness,
        )

    shapes = [points(PointsAnnotationType.LineLoop, o.points_px, 2.0) for o in msg.outlines]
    if msg.points_px:
        shapes.append(points(PointsAnnotationType.Points, msg.points_px, 4.0))
    texts = [
        TextAnnotation(
            timestamp=stamp,
            position=Point2(x=o.points_px[0][0], y=o.points_px[0][1] - 4),
            text=o.label,
            font_size=14.0,
            text_color=_color(rgba),
            background_color=_color(_LABEL_BACKGROUND),
        )
        for o in msg.outlines
        if o.label and o.points_px
    ]
    return ImageAnnotations(timestamp=stamp, points=shapes, texts=texts)


@dataclass
class FoxgloveViews:
    """Turns bus messages into Foxglove views. Keeps the blocks vision has seen so far, each
    build's by the action that placed it, so that an observation heard twice counts once."""

    layout: PadLayout
    observed: dict[str, dict[int, tuple[int, int]]] = field(default_factory=dict)
    _pads_sent: set[str] = field(default_factory=set)

    def views(self, site: str, msg: m.Message, log_time_ns: int) -> list[View]:
        """The views of a message published on a site; the pad's transforms come with the first."""
        out: list[View] = []
        if site not in self._pads_sent:
            self._pads_sent.add(site)
            out.extend(self.pad(site, log_time_ns))
        if isinstance(msg, m.LogMessage):
            log = Log(
                timestamp=_time(msg.stamp_ns), level=_LOG_LEVELS[msg.level], message=msg.text, name=msg.actor
            )
            out.append(_view(LOG, site, log))
        elif isinstance(msg, m.DroneState):
            out.append(_view(DRONE, site, msg))
            if msg.connected:
                # Where the drone believes it is (its Lighthouse estimate); the sim's truth is beside it.
                out.append(_view(TF, site, _transform(msg.stamp_ns, "world", "drone", msg.position_m)))
        elif isinstance(msg, m.SimTruth):
            out.append(_view(TF, site, _transform(msg.stamp_ns, "world", "drone_truth", msg.drone_m)))
        elif isinstance(msg, m.PadPose):
            # Where vision found the pad: its frame, and the tags' and the blocks' with it, moves there.
            out.append(_view(TF, site, _pose_transform(msg.stamp_ns, "world", "pad", msg.pad_to_world)))
            if msg.pad_to_camera is not None:
                camera = _pose_transform(
                    msg.stamp_ns, "pad", f"camera_{msg.camera}", msg.pad_to_camera, invert=True
                )
                out.append(_view(TF, site, camera))
        elif isinstance(msg, m.VisionOverlay):
            out.append(_view(OVERLAYS[msg.kind], site, _annotations(msg), msg.camera))
        elif isinstance(msg, m.BuildProgress):
            out.append(_view(PROGRESS, site, msg))
        elif isinstance(msg, m.Plan):
            scene = self._cubes(f"plan-{msg.build_id}", msg.target, PLANNED_RGBA, log_time_ns)
            out.append(_view(PLAN, site, scene))
        elif isinstance(msg, m.Observation) and msg.cell is not None:
            cells = self.observed.setdefault(msg.build_id, {})
            cells[msg.action_id] = msg.cell
            scene = self._cubes(f"observed-{msg.build_id}", list(cells.values()), OBSERVED_RGBA, msg.stamp_ns)
            out.append(_view(OBSERVED, site, scene))
        return out

    def pad(self, site: str, stamp_ns: int) -> list[View]:
        """The pad's frame at the world origin, and its tags' frames on it."""
        frames = [_transform(stamp_ns, "world", "pad", (0, 0, 0))]
        for tag_id, (x, y) in self.layout.tag_centres_m().items():
            frames.append(_transform(stamp_ns, "pad", f"tag{tag_id}", (x, y, 0.0)))
        return [_view(TF, site, frame) for frame in frames]

    def _cubes(
        self,
        entity: str,
        cells: list[tuple[int, int]],
        rgba: tuple[float, float, float, float],
        stamp_ns: int,
    ) -> SceneUpdate:
        size = self.layout.block_m
        cubes = []
        for cell in cells:
            x, y = self.layout.cell_centre_m(cell)
            cubes.append(
                CubePrimitive(
                    pose=Pose(position=Vector3(x=x, y=y, z=size / 2), orientation=_identity()),
                    size=Vector3(x=size, y=size, z=size),
                    color=_color(rgba),
                )
            )
        scene = SceneEntity(
            timestamp=_time(stamp_ns),
            frame_id="pad",
            id=entity,
            lifetime=Duration(0, 0),
            frame_locked=True,
            cubes=cubes,
        )
        return SceneUpdate(entities=[scene])
