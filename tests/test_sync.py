"""Coordinate sync: the SE(3) algebra on synthetic poses with known answers, the pose solvers on
tags projected through a synthetic distorted camera, and PadSync's warnings and camera moves.
No images: a stand-in detector returns the projected corners, so these run in milliseconds."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest

from llmdrone.actors.vision import tags as T
from llmdrone.actors.vision.sync import (
    MOVED_DEG,
    OriginTag,
    PadSync,
    TagSync,
    add_sync_arguments,
    pad_object_points,
)
from llmdrone.schemas.messages import CameraInfo, PadPose
from llmdrone.schemas.pad import PadFileError, PadLayout

RNG = np.random.default_rng(11)
LAYOUT = PadLayout()


def random_rotation(rng: np.random.Generator = RNG) -> np.ndarray:
    return T.quat_to_matrix(rng.normal(size=4))


def random_pose(rng: np.random.Generator = RNG, spread_m: float = 1.0) -> np.ndarray:
    return T.se3(random_rotation(rng), rng.uniform(-spread_m, spread_m, 3))


# --- SE(3) -----------------------------------------------------------------------------------------


def test_quaternions_and_matrices_round_trip():
    for _ in range(200):
        r = random_rotation()
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
        q = T.matrix_to_quat(r)
        assert q[3] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
        assert np.allclose(T.quat_to_matrix(q), r, atol=1e-12)
    # The four branches of Shepperd's method: turns of 180 degrees about each axis, and none.
    for axis in np.eye(3):
        r = T.quat_to_matrix([*axis, 0.0])
        assert np.allclose(T.quat_to_matrix(T.matrix_to_quat(r)), r)
    assert T.matrix_to_quat(np.eye(3)) == (0.0, 0.0, 0.0, 1.0)


def test_a_known_rotation():
    # 90 degrees about z takes x to y: quaternion (0, 0, sin 45, cos 45).
    r = T.rot_z(90)
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(T.matrix_to_quat(r), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    assert T.angle_deg(r) == pytest.approx(90) and T.yaw_deg(r) == pytest.approx(90)


def test_inverse_compose_and_apply():
    for _ in range(100):
        a, b, c = random_pose(), random_pose(), random_pose()
        assert np.allclose(T.compose(a, T.inverse(a)), np.eye(4))
        assert np.allclose(T.inverse(a), np.linalg.inv(a))
        assert np.allclose(T.compose(a, b, c), a @ b @ c)
        assert np.allclose(T.inverse(T.compose(a, b)), T.compose(T.inverse(b), T.inverse(a)))
        p = RNG.normal(size=3)
        assert np.allclose(T.apply(T.compose(a, b), p), T.apply(a, T.apply(b, p)))
        assert np.allclose(T.from_pose(T.to_pose(a)), a)
        assert T.difference(a, a) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_the_pad_pose_is_recovered_exactly_from_synthetic_camera_poses():
    """T_world_pad = T_world_origin . inv(T_cam_origin) . T_cam_pad, for any camera and poses."""
    for _ in range(100):
        world_origin, world_pad, world_cam = random_pose(), random_pose(), random_pose()
        cam_origin = T.compose(T.inverse(world_cam), world_origin)
        cam_pad = T.compose(T.inverse(world_cam), world_pad)
        found = T.compose(world_origin, T.inverse(cam_origin), cam_pad)
        assert np.allclose(found, world_pad, atol=1e-12)


def test_subtracting_camera_frame_positions_is_wrong_once_the_camera_turns():
    """The paper's printed method, origin + (t_cam_pad - t_cam_origin), is right only for a camera
    whose axes are the world's."""
    world_origin = T.se3(np.eye(3), (0.3, 0.1, 0.0))
    world_pad = T.se3(T.rot_z(20), (0.03, 0.02, 0.0))
    world_cam = T.se3(T.rot_z(30) @ T.quat_to_matrix([1.0, 0.0, 0.0, 0.0]), (0.1, -0.2, 0.5))
    cam_origin = T.compose(T.inverse(world_cam), world_origin)
    cam_pad = T.compose(T.inverse(world_cam), world_pad)
    naive = world_origin[:3, 3] + cam_pad[:3, 3] - cam_origin[:3, 3]
    assert np.linalg.norm(naive - world_pad[:3, 3]) > 0.01, "off by more than half a cell"
    assert np.allclose(T.compose(world_origin, T.inverse(cam_origin), cam_pad), world_pad)


def test_the_mean_of_poses():
    base = random_pose()
    turns = [
        T.se3(T.quat_to_matrix([*(RNG.normal(size=3) * 1e-3), 1.0]), RNG.normal(size=3) * 1e-3)
        for _ in range(50)
    ]
    poses = [T.compose(base, t) for t in turns]
    mean = T.mean_pose(poses)
    assert T.difference(mean, base)[0] < 1e-3 and T.difference(mean, base)[1] < 0.05
    assert np.allclose(T.mean_pose([base, base]), base)


# --- the solvers, on projected corners ---------------------------------------------------------------

INFO = CameraInfo(
    stamp_ns=1,
    camera="synthetic",
    width_px=1280,
    height_px=720,
    fx_px=900.0,
    fy_px=905.0,
    cx_px=650.0,
    cy_px=350.0,
    distortion=[-0.12, 0.05, 0.001, -0.0005, 0.0],
)


def looking_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> np.ndarray:
    """T_world_cam of an OpenCV camera (z forward, y down) at eye looking at target."""
    z = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return T.se3(np.column_stack([x, y, z]), eye)


def project(points_world: np.ndarray, world_cam: np.ndarray) -> np.ndarray:
    k, distortion = T.camera_matrix(INFO)
    cam = T.inverse(world_cam)
    rvec = cv2.Rodrigues(cam[:3, :3])[0]
    pixels, _ = cv2.projectPoints(np.asarray(points_world, np.float64), rvec, cam[:3, 3], k, distortion)
    return pixels.reshape(-1, 2)


class ProjectingDetector:
    """Stands in for TagDetector: the exact pixels of the pad's and the origin tag's corners."""

    def __init__(self, world_pad: np.ndarray, world_cam: np.ndarray, origin: OriginTag, hide=()) -> None:
        self.world_pad, self.world_cam, self.origin, self.hide = world_pad, world_cam, origin, set(hide)

    def detect(self, gray: np.ndarray, want: set[int] | None = None) -> dict[int, T.Tag]:
        out = {}
        for tag_id, corners in pad_object_points(LAYOUT).items():
            out[tag_id] = T.apply(self.world_pad, corners)
        out[self.origin.tag_id] = T.apply(
            self.origin.world_from_tag, T.tag_corners((0, 0), self.origin.size_m)
        )
        tags = {}
        for tag_id, world in out.items():
            if tag_id in self.hide:
                continue
            px = project(world, self.world_cam)
            tags[tag_id] = T.Tag(tag_id, px, px.mean(axis=0))
        return tags


ORIGIN = OriginTag.of(LAYOUT)
GRAY = np.zeros((2, 2), np.uint8)


@pytest.mark.parametrize("plane", ["pad", "own"])
@pytest.mark.parametrize("seed", range(5))
def test_tag_sync_recovers_a_moved_and_turned_pad_through_a_distorted_camera(plane, seed):
    rng = np.random.default_rng(seed)
    world_pad = T.se3(T.rot_z(rng.uniform(-30, 30)), (*rng.uniform(-0.05, 0.05, 2), 0.0))
    centre = (LAYOUT.size_m / 2, LAYOUT.size_m / 2, 0.0)
    eye = (centre[0] + rng.uniform(-0.1, 0.1), centre[1] - rng.uniform(0.1, 0.4), rng.uniform(0.4, 1.0))
    world_cam = looking_at(eye, centre)
    sync = TagSync(LAYOUT, ORIGIN, ProjectingDetector(world_pad, world_cam, ORIGIN), origin_plane=plane)
    found = sync.estimate(GRAY, INFO)
    assert not isinstance(found, str), found
    moved_m, turned_deg = T.difference(found.world_pad, world_pad)
    assert moved_m < 1e-6 and turned_deg < 1e-4
    assert T.difference(found.cam_pad, T.compose(T.inverse(world_cam), world_pad))[0] < 1e-6
    assert found.tags_seen == [0, 1, 2, 3, ORIGIN.tag_id] and found.reprojection_px < 1e-3


def test_tag_sync_says_which_tags_it_cannot_see():
    world_cam = looking_at((0.1, -0.2, 0.5), (0.1, 0.1, 0.0))
    hidden = TagSync(LAYOUT, ORIGIN, ProjectingDetector(np.eye(4), world_cam, ORIGIN, hide=(2,)))
    assert hidden.estimate(GRAY, INFO) == "cannot see the pad's tag(s) [2]"
    no_origin = TagSync(LAYOUT, ORIGIN, ProjectingDetector(np.eye(4), world_cam, ORIGIN, hide=(4,)))
    assert no_origin.estimate(GRAY, INFO) == "cannot see the origin tag 4"


# --- PadSync -------------------------------------------------------------------------------------


def vision_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_sync_arguments(parser)
    return parser.parse_args(list(argv))


class Logs(list):
    def __call__(self, level: str, text: str, **fields: object) -> None:
        self.append((level, text))


def test_pad_sync_warns_once_a_while_without_camera_info_or_tags_and_publishes_when_it_can():
    logs = Logs()
    world_cam = looking_at((0.1, -0.2, 0.5), (0.1, 0.1, 0.0))
    detector = ProjectingDetector(np.eye(4), world_cam, ORIGIN, hide=(0,))
    sync = PadSync(LAYOUT, vision_args(), logs, detector)
    for stamp in range(3):
        assert sync.update(GRAY, None, stamp, "cam") is None
    assert logs == [
        ("warning", "no CameraInfo from the camera yet: cannot sync the pad's pose by its AprilTags")
    ]
    for stamp in range(3, 6):
        assert sync.update(GRAY, INFO, stamp, "cam") is None
    assert len(logs) == 2 and "cannot see the pad's tag(s) [0]" in logs[1][1]
    detector.hide = set()
    pose = sync.update(GRAY, INFO, 6, "cam")
    assert pose is not None and pose.method == "apriltag" and pose.tags_seen == [0, 1, 2, 3, 4]
    assert T.difference(T.from_pose(pose.pad_to_world), np.eye(4))[0] < 1e-6
    assert pose.pad_to_camera is not None and len(logs) == 2
    assert not sync.moved_since(0)


def test_pad_sync_finds_a_camera_that_moved():
    logs = Logs()
    world_pad = T.se3(T.rot_z(20), (0.03, 0.0, 0.0))
    world_cam = looking_at((0.1, -0.2, 0.5), (0.1, 0.1, 0.0))
    detector = ProjectingDetector(world_pad, world_cam, ORIGIN)
    sync = PadSync(LAYOUT, vision_args(), logs, detector)
    for stamp in (10, 20, 30):
        assert sync.update(GRAY, INFO, stamp, "cam") is not None
    assert not sync.moved_since(0) and logs == []
    # The camera is knocked: turned by 2 degrees, past MOVED_DEG.
    detector.world_cam = T.compose(
        world_cam, T.se3(T.quat_to_matrix([0.0, np.radians(2 * MOVED_DEG) / 2, 0.0, 1.0]), (0, 0, 0))
    )
    pose = sync.update(GRAY, INFO, 40, "cam")
    assert pose is not None
    assert logs == [("warning", "the camera moved: re-synced the pad's pose")]
    assert sync.moved_since(30) and sync.moved_since(35) and not sync.moved_since(40)
    # The pad has not moved in the world, so its pose there is the same.
    assert T.difference(T.from_pose(pose.pad_to_world), world_pad)[0] < 1e-6
    sync.update(GRAY, INFO, 50, "cam")
    assert len(logs) == 1, "a still camera is no move"


def test_hardcoded_sync_gives_the_pose_it_was_told():
    sync = PadSync(LAYOUT, vision_args("--sync", "hardcoded", "--pad-pose", "0.1,0.2,0.01,90"))
    pose = sync.update(GRAY, None, 5, "cam")
    assert pose is not None and pose.method == "hardcoded"
    assert np.allclose(T.from_pose(pose.pad_to_world), T.se3(T.rot_z(90), (0.1, 0.2, 0.01)))


def test_the_origin_tag_comes_from_the_pad_file_or_the_command_line():
    default = OriginTag.of(LAYOUT, vision_args())
    assert default.tag_id == 4 and default.size_m == LAYOUT.origin_tag_size_m
    assert np.allclose(default.world_from_tag[:3, 3], LAYOUT.origin_tag_centre_m())
    assert LAYOUT.origin_tag_centre_m()[0] > LAYOUT.size_m + LAYOUT.margin_m, "beside the pad"
    told = OriginTag.of(
        LAYOUT, vision_args("--origin-tag-id", "7", "--origin-tag-at", "1,2,0", "--origin-tag-yaw", "90")
    )
    assert told.tag_id == 7 and np.allclose(told.world_from_tag, T.se3(T.rot_z(90), (1, 2, 0)))
    with pytest.raises(PadFileError, match="one of the pad's tags"):
        PadLayout(origin_tag_id=2).check()


def test_foxglove_shows_the_pad_and_the_camera_where_vision_found_them():
    from llmdrone.recorder.foxglove import FoxgloveViews
    from tests.foxglove_client import decode_view

    world_pad = T.se3(T.rot_z(20), (0.03, 0.01, 0.0))
    world_cam = looking_at((0.1, -0.2, 0.5), (0.1, 0.1, 0.0))
    cam_pad = T.compose(T.inverse(world_cam), world_pad)
    pose = PadPose(
        stamp_ns=7,
        camera="sim",
        method="apriltag",
        pad_to_world=T.to_pose(world_pad),
        pad_to_camera=T.to_pose(cam_pad),
    )
    views = FoxgloveViews(LAYOUT)
    views.views("lab", pose, 7)  # the first message brings the pad's default frames
    pad, camera = views.views("lab", pose, 8)

    def matrix(message: dict) -> np.ndarray:
        r, t = message["rotation"], message["translation"]
        return T.se3(T.quat_to_matrix([r["x"], r["y"], r["z"], r["w"]]), [t["x"], t["y"], t["z"]])

    assert pad.topic == "/lab/tf" and pad.schema.name == "foxglove.FrameTransform"
    pad_to_world, camera_to_pad = decode_view(pad), decode_view(camera)
    assert (pad_to_world["parent_frame_id"], pad_to_world["child_frame_id"]) == ("world", "pad")
    assert np.allclose(matrix(pad_to_world), world_pad)
    assert (camera_to_pad["parent_frame_id"], camera_to_pad["child_frame_id"]) == ("pad", "camera_sim")
    assert np.allclose(T.compose(matrix(pad_to_world), matrix(camera_to_pad)), world_cam)
