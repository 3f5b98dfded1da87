"""Foxglove views of bus messages: logs as foxglove.Log, the pad, its tags, the drone and the
camera as foxglove.FrameTransform (the pad at the world origin until vision publishes its pose,
then where vision found it), and the planned and observed blocks as foxglove.SceneUpdate cubes. Field
names follow Foxglove's published message schemas.

These views are derived channels beside the raw ones; replay uses only the raw channels. Camera
frames need no view: their one channel is a foxglove.CompressedImage already (images.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
    "required": ["sec", "nsec"],
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}, "required": list("rgba")}
_POSE = {
    "type": "object",
    "properties": {"position": _VEC3, "orientation": _QUAT},
    "required": ["position", "orientation"],
}
_CUBE = {
    "type": "object",
    "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
    "required": ["pose", "size", "color"],
}
_POINT2 = {"type": "object", "properties": {k: {"type": "number"} for k in "xy"}, "required": list("xy")}
_ENTITY_ARRAYS = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def _object(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties, "required": list(properties)}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.ImageAnnotations": _object(
        "foxglove.ImageAnnotations",
        {
            "circles": {"type": "array", "items": {"type": "object"}},
            "points": {
                "type": "array",
                "items": _object(
                    "foxglove.PointsAnnotation",
                    {
                        "timestamp": _TIME,
                        "type": {"type": "integer", "enum": [0, 1, 2, 3, 4]},
                        "points": {"type": "array", "items": _POINT2},
                        "outline_color": _COLOR,
                        "outline_colors": {"type": "array", "items": _COLOR},
                        "fill_color": _COLOR,
                        "thickness": {"type": "number"},
                    },
                ),
            },
            "texts": {
                "type": "array",
                "items": _object(
                    "foxglove.TextAnnotation",
                    {
                        "timestamp": _TIME,
                        "position": _POINT2,
                        "text": {"type": "string"},
                        "font_size": {"type": "number"},
                        "text_color": _COLOR,
                        "background_color": _COLOR,
                    },
                ),
            },
        },
    ),
    "foxglove.Log": _object(
        "foxglove.Log",
        {
            "timestamp": _TIME,
            "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
    ),
    "foxglove.FrameTransform": _object(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VEC3,
            "rotation": _QUAT,
        },
    ),
    "foxglove.SceneUpdate": _object(
        "foxglove.SceneUpdate",
        {
            "deletions": {
                "type": "array",
                "items": _object(
                    "foxglove.SceneEntityDeletion",
                    {
                        "timestamp": _TIME,
                        "type": {"type": "integer", "enum": [0, 1]},
                        "id": {"type": "string"},
                    },
                ),
            },
            "entities": {
                "type": "array",
                "items": _object(
                    "foxglove.SceneEntity",
                    {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": _TIME,
                        "frame_locked": {"type": "boolean"},
                        "metadata": {
                            "type": "array",
                            "items": _object(
                                "foxglove.KeyValuePair",
                                {"key": {"type": "string"}, "value": {"type": "string"}},
                            ),
                        },
                        **{
                            name: {"type": "array", "items": _CUBE if name == "cubes" else {"type": "object"}}
                            for name in _ENTITY_ARRAYS
                        },
                    },
                ),
            },
        },
    ),
}

_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4}
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
PLANNED_RGBA = {"r": 0.4, "g": 0.6, "b": 0.9, "a": 0.35}
OBSERVED_RGBA = {"r": 0.85, "g": 0.15, "b": 0.1, "a": 1.0}


def _topic(site: str, name: str) -> str:
    return f"/{site}/{name}"


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def _transform(stamp_ns: int, parent: str, child: str, xyz: tuple[float, float, float]) -> dict[str, Any]:
    return {
        "timestamp": _time(stamp_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": dict(zip("xyz", xyz, strict=True)),
        "rotation": dict(_IDENTITY),
    }


def _rotate(xyzw: tuple[float, float, float, float], v: tuple[float, float, float]) -> list[float]:
    """A vector turned by a unit quaternion: v + 2w (q x v) + 2 q x (q x v)."""
    x, y, z, w = xyzw
    cx, cy, cz = y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return [v[0] + 2 * (w * cx + dx), v[1] + 2 * (w * cy + dy), v[2] + 2 * (w * cz + dz)]


def _pose_transform(
    stamp_ns: int, parent: str, child: str, pose: m.Pose, invert: bool = False
) -> dict[str, Any]:
    """The child frame's pose in the parent's; invert when the pose is the parent's in the child's."""
    x, y, z, w = pose.rotation_xyzw
    norm = (x * x + y * y + z * z + w * w) ** 0.5
    q = (x / norm, y / norm, z / norm, w / norm)
    t = list(pose.translation_m)
    if invert:
        q = (-q[0], -q[1], -q[2], q[3])
        t = [-c for c in _rotate(q, pose.translation_m)]
    return {
        "timestamp": _time(stamp_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": dict(zip("xyz", t, strict=True)),
        "rotation": dict(zip("xyzw", q, strict=True)),
    }


OVERLAY_RGBA = {
    "pad": {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0},
    "supply": {"r": 1.0, "g": 0.8, "b": 0.0, "a": 1.0},
    "features": {"r": 0.0, "g": 0.9, "b": 1.0, "a": 1.0},
    "drop-off": {"r": 1.0, "g": 0.2, "b": 0.8, "a": 1.0},
}
_CLEAR = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}
_LINE_LOOP, _POINTS = 2, 1


def _annotations(msg: m.VisionOverlay) -> dict[str, Any]:
    """Vision's findings over the frame they came from: outlines as line loops with their
    labels, features as points."""
    stamp, rgba = _time(msg.stamp_ns), OVERLAY_RGBA[msg.kind]

    def points(kind: int, pixels: list[tuple[float, float]], thickness: float) -> dict[str, Any]:
        return {
            "timestamp": stamp,
            "type": kind,
            "points": [{"x": x, "y": y} for x, y in pixels],
            "outline_color": dict(rgba),
            "outline_colors": [],
            "fill_color": dict(_CLEAR),
            "thickness": thickness,
        }

    shapes = [points(_LINE_LOOP, o.points_px, 2.0) for o in msg.outlines]
    if msg.points_px:
        shapes.append(points(_POINTS, msg.points_px, 4.0))
    texts = [
        {
            "timestamp": stamp,
            "position": {"x": o.points_px[0][0], "y": o.points_px[0][1] - 4},
            "text": o.label,
            "font_size": 14.0,
            "text_color": dict(rgba),
            "background_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.5},
        }
        for o in msg.outlines
        if o.label and o.points_px
    ]
    return {"circles": [], "points": shapes, "texts": texts}


@dataclass
class View:
    """One derived message: its channel's topic, its schema's name, and the message."""

    topic: str
    schema: str
    message: dict[str, Any]


@dataclass
class FoxgloveViews:
    """Turns bus messages into Foxglove views. Keeps the blocks vision has seen so far."""

    layout: PadLayout
    observed: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    _pads_sent: set[str] = field(default_factory=set)

    def views(self, site: str, msg: m.Message, log_time_ns: int) -> list[View]:
        """The views of a message published on a site; the pad's transforms come with the first."""
        out: list[View] = []
        if site not in self._pads_sent:
            self._pads_sent.add(site)
            out.extend(self._pad(site, log_time_ns))
        if isinstance(msg, m.LogMessage):
            out.append(
                View(
                    _topic(site, "log"),
                    "foxglove.Log",
                    {
                        "timestamp": _time(msg.stamp_ns),
                        "level": _LOG_LEVELS[msg.level],
                        "message": msg.text,
                        "name": msg.actor,
                        "file": "",
                        "line": 0,
                    },
                )
            )
        elif isinstance(msg, m.DroneState) and msg.connected:
            # Where the drone believes it is (its Lighthouse estimate); the sim's truth is beside it.
            out.append(
                View(
                    _topic(site, "tf"),
                    "foxglove.FrameTransform",
                    _transform(msg.stamp_ns, "world", "drone", msg.position_m),
                )
            )
        elif isinstance(msg, m.SimTruth):
            out.append(
                View(
                    _topic(site, "tf"),
                    "foxglove.FrameTransform",
                    _transform(msg.stamp_ns, "world", "drone_truth", msg.drone_m),
                )
            )
        elif isinstance(msg, m.PadPose):
            # Where vision found the pad: its frame, and the tags' and the blocks' with it, moves there.
            out.append(
                View(
                    _topic(site, "tf"),
                    "foxglove.FrameTransform",
                    _pose_transform(msg.stamp_ns, "world", "pad", msg.pad_to_world),
                )
            )
            if msg.pad_to_camera is not None:
                out.append(
                    View(
                        _topic(site, "tf"),
                        "foxglove.FrameTransform",
                        _pose_transform(
                            msg.stamp_ns, "pad", f"camera_{msg.camera}", msg.pad_to_camera, invert=True
                        ),
                    )
                )
        elif isinstance(msg, m.VisionOverlay):
            out.append(
                View(
                    f"/{site}/camera/{msg.camera}/{msg.kind}", "foxglove.ImageAnnotations", _annotations(msg)
                )
            )
        elif isinstance(msg, m.Plan):
            out.append(
                self._cubes(site, "scene/plan", f"plan-{msg.build_id}", msg.target, PLANNED_RGBA, log_time_ns)
            )
        elif isinstance(msg, m.Observation) and msg.cell is not None:
            cells = self.observed.setdefault(msg.build_id, [])
            cells.append(msg.cell)
            out.append(
                self._cubes(
                    site, "scene/observed", f"observed-{msg.build_id}", cells, OBSERVED_RGBA, msg.stamp_ns
                )
            )
        return out

    def _pad(self, site: str, stamp_ns: int) -> list[View]:
        views = [
            View(
                _topic(site, "tf"), "foxglove.FrameTransform", _transform(stamp_ns, "world", "pad", (0, 0, 0))
            )
        ]
        for tag_id, (x, y) in self.layout.tag_centres_m().items():
            views.append(
                View(
                    _topic(site, "tf"),
                    "foxglove.FrameTransform",
                    _transform(stamp_ns, "pad", f"tag{tag_id}", (x, y, 0.0)),
                )
            )
        return views

    def _cubes(
        self,
        site: str,
        name: str,
        entity: str,
        cells: list[tuple[int, int]],
        rgba: dict[str, float],
        stamp_ns: int,
    ) -> View:
        size = self.layout.block_m
        cubes = []
        for cell in cells:
            x, y = self.layout.cell_centre_m(cell)
            cubes.append(
                {
                    "pose": {"position": {"x": x, "y": y, "z": size / 2}, "orientation": dict(_IDENTITY)},
                    "size": {"x": size, "y": size, "z": size},
                    "color": dict(rgba),
                }
            )
        entity_message = {
            "timestamp": _time(stamp_ns),
            "frame_id": "pad",
            "id": entity,
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True,
            "metadata": [],
            **{a: [] for a in _ENTITY_ARRAYS},
            "cubes": cubes,
        }
        return View(
            _topic(site, name), "foxglove.SceneUpdate", {"deletions": [], "entities": [entity_message]}
        )
