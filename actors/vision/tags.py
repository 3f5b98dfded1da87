"""AprilTags and rigid transforms: detect tag36h11 tags (ids and corners), solve a camera's pose
of known planar points, and the SE(3) algebra that chains those poses.

Transforms are 4x4 homogeneous matrices. ``T_a_b`` maps a point of frame b into frame a:
``p_a = T_a_b @ p_b``, so ``T_a_c = T_a_b @ T_b_c`` and ``inv(T_a_b) = T_b_a``. Quaternions are
(x, y, z, w), as in messages.Pose, pybullet and Foxglove.

The SE(3) part is numpy only; OpenCV and pupil_apriltags load when a detector or a solver is used.
"""

from __future__ import annotations

import atexit
import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from llmdrone.schemas.messages import CameraInfo, Pose

Matrix = npt.NDArray[np.float64]

TAG_FAMILY = "tag36h11"
TAG_CORNERS_UNIT = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
"""Where the detector's four corners of a tag lie, in halves of its side, in the tag's own frame:
x to the right of the printed tag and y to its top (the top row of cv2.aruco's image of it), z out
of the print. pupil_apriltags gives them in this order whatever the tag's turn in the image."""
APRILTAG_PIXEL_OFFSET = 0.5
"""The AprilTag library puts a pixel's centre at (col + 0.5, row + 0.5), OpenCV (and CameraInfo's
cx, cy) at (col, row): corners are moved by this to OpenCV's convention. Left in, it is a bias of
half a pixel, which shifts a small tag's pose by millimetres at 1 m."""


# --- SE(3) -----------------------------------------------------------------------------------------


def se3(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> Matrix:
    """The 4x4 transform of a 3x3 rotation and a translation."""
    out = np.eye(4)
    out[:3, :3] = np.asarray(rotation, np.float64)
    out[:3, 3] = np.asarray(translation, np.float64).reshape(3)
    return out


def inverse(transform: Matrix) -> Matrix:
    """The inverse of a rigid transform: (R, t) becomes (R^T, -R^T t)."""
    r, t = transform[:3, :3], transform[:3, 3]
    return se3(r.T, -r.T @ t)


def compose(*transforms: Matrix) -> Matrix:
    """T_1 @ T_2 @ ... : the first is the outermost."""
    out = np.eye(4)
    for t in transforms:
        out = out @ t
    return out


def apply(transform: Matrix, points: npt.ArrayLike) -> Matrix:
    """Points (N, 3), or one point (3,), mapped through a transform."""
    p = np.asarray(points, np.float64)
    return p @ transform[:3, :3].T + transform[:3, 3]


def quat_to_matrix(xyzw: npt.ArrayLike) -> Matrix:
    """The rotation of a quaternion (x, y, z, w); it need not be of unit length."""
    x, y, z, w = np.asarray(xyzw, np.float64) / np.linalg.norm(xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rotation: npt.ArrayLike) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2 * math.sqrt(1 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2 * math.sqrt(1 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] >= m[2, 2]:
        s = 2 * math.sqrt(1 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2 * math.sqrt(1 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    v = np.array(q) / np.linalg.norm(q)
    if v[3] < 0:
        v = -v
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


def rot_z(deg: float) -> Matrix:
    """The rotation by an angle about z, anticlockwise seen from above."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def angle_deg(rotation: npt.ArrayLike) -> float:
    """How far a rotation turns, in degrees (0 to 180): the angle of its axis-angle form."""
    m = np.asarray(rotation, np.float64)
    # 2 sin(angle) is the length of the axis vector of m - m^T, 2 cos(angle) is trace(m) - 1:
    # well conditioned at small angles, where acos of the trace alone is not.
    axis = (m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1])
    return math.degrees(math.atan2(math.hypot(*axis), float(np.trace(m)) - 1))


def yaw_deg(rotation: npt.ArrayLike) -> float:
    """The heading of a rotation's x axis in the x-y plane, degrees anticlockwise from x."""
    m = np.asarray(rotation, np.float64)
    return math.degrees(math.atan2(m[1, 0], m[0, 0]))


def to_pose(transform: Matrix) -> Pose:
    t = transform[:3, 3]
    return Pose(
        translation_m=(float(t[0]), float(t[1]), float(t[2])),
        rotation_xyzw=matrix_to_quat(transform[:3, :3]),
    )


def from_pose(pose: Pose) -> Matrix:
    return se3(quat_to_matrix(pose.rotation_xyzw), pose.translation_m)


def difference(a: Matrix, b: Matrix) -> tuple[float, float]:
    """How far apart two poses are: (metres between their origins, degrees between their turns)."""
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), angle_deg(a[:3, :3].T @ b[:3, :3])


def mean_pose(transforms: list[Matrix]) -> Matrix:
    """The mean of poses that lie close together: the mean translation, and the normalised mean of
    their quaternions (each turned to the first's hemisphere), which is exact for small spreads."""
    quats = np.array([matrix_to_quat(t[:3, :3]) for t in transforms])
    quats[quats @ quats[0] < 0] *= -1
    q = quats.mean(axis=0)
    return se3(quat_to_matrix(q), np.mean([t[:3, 3] for t in transforms], axis=0))


# --- detection and pose ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Tag:
    tag_id: int
    corners_px: Matrix
    """(4, 2) image pixels, in the order of TAG_CORNERS_UNIT."""
    centre_px: Matrix


QUAD_SIGMA = 0.8
"""Blur of the image the detector finds quads in (pixels of sigma); the corners are refined on the
image itself. Measured by bench/vision_sync.py on frames with sensor noise: five times faster than
no blur, and more accurate, since noise no longer breaks the tags' edges into short segments."""

_SHARED: dict[tuple[int, float], tuple[Any, threading.Lock]] = {}
"""pupil_apriltags' Detector can corrupt the heap when one is freed (it frees its tag family
before the detector that uses it), so each configuration is made once and kept for the process."""


_SHARING = threading.Lock()


def _new_detector(threads: int, quad_sigma: float) -> tuple[Any, threading.Lock]:
    import pupil_apriltags

    detector = pupil_apriltags.Detector(
        families=TAG_FAMILY, nthreads=threads, quad_decimate=1.0, quad_sigma=quad_sigma, refine_edges=True
    )
    # Freed at exit, it would corrupt the heap as the process ends (and abort it): forget it then.
    atexit.register(setattr, detector, "tag_detector_ptr", None)
    return detector, threading.Lock()


class TagDetector:
    """tag36h11 tags in a grey image, at full resolution with edges refined. Detectors of one
    configuration share one native detector, one thread at a time."""

    def __init__(self, threads: int = 1, quad_sigma: float = QUAD_SIGMA) -> None:
        key = (threads, quad_sigma)
        with _SHARING:
            if key not in _SHARED:
                _SHARED[key] = _new_detector(threads, quad_sigma)
            if quad_sigma > 0 and (threads, 0.0) not in _SHARED:
                _SHARED[(threads, 0.0)] = _new_detector(threads, 0.0)
        self._detector, self._lock = _SHARED[key]
        self._sharp = _SHARED[(threads, 0.0)]

    def detect(self, gray: npt.NDArray[Any], want: set[int] | None = None) -> dict[int, Tag]:
        """Every tag seen, by id; of a duplicated id, the one the detector is surest of. When tags
        in want are missing (small, far tags the blur can lose), a second pass without the blur
        looks for them."""
        found = self._detect(self._detector, self._lock, gray)
        if want and not want <= found.keys() and self._sharp[0] is not self._detector:
            found = {**self._detect(*self._sharp, gray), **found}
        return found

    @staticmethod
    def _detect(detector: Any, lock: threading.Lock, gray: npt.NDArray[Any]) -> dict[int, Tag]:
        found: dict[int, tuple[float, Tag]] = {}
        with lock:
            detections = detector.detect(np.ascontiguousarray(gray))
        for d in detections:
            corners = np.asarray(d.corners, np.float64) - APRILTAG_PIXEL_OFFSET
            tag = Tag(int(d.tag_id), corners, np.asarray(d.center, np.float64) - APRILTAG_PIXEL_OFFSET)
            margin = float(d.decision_margin)
            if tag.tag_id not in found or margin > found[tag.tag_id][0]:
                found[tag.tag_id] = (margin, tag)
        return {i: tag for i, (_, tag) in found.items()}


def tag_corners(centre_xy: tuple[float, float], size_m: float) -> Matrix:
    """The (4, 3) corners of a tag lying in its frame's z = 0 plane, in the detector's order."""
    xy = np.asarray(centre_xy, np.float64) + TAG_CORNERS_UNIT * size_m / 2
    return np.column_stack([xy, np.zeros(4)])


def camera_matrix(info: CameraInfo) -> tuple[Matrix, Matrix]:
    """K and the distortion coefficients (OpenCV's order) of a CameraInfo."""
    k = np.array([[info.fx_px, 0.0, info.cx_px], [0.0, info.fy_px, info.cy_px], [0.0, 0.0, 1.0]])
    return k, np.asarray(info.distortion or [0.0] * 5, np.float64)


def solve_planar(
    object_m: Matrix, image_px: Matrix, k: Matrix, distortion: Matrix, prefer_normal: Matrix | None = None
) -> tuple[Matrix, float]:
    """T_camera_object from points on the object's z = 0 plane and their (distorted) pixels,
    with the RMS reprojection error in pixels.

    A plane seen from afar has two poses that project almost alike (its tilt one way or the other);
    IPPE gives both. The one that reprojects better wins, unless the two are within a factor of 1.5
    and prefer_normal (the expected direction of the plane's z axis in the camera frame) says which
    is right. The winner is refined by Levenberg-Marquardt."""
    import cv2

    obj = np.ascontiguousarray(object_m, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(image_px, np.float64).reshape(-1, 1, 2)
    count, rvecs, tvecs, errors = cv2.solvePnPGeneric(obj, img, k, distortion, flags=cv2.SOLVEPNP_IPPE)
    if count == 0:
        raise ValueError("no pose fits these points")
    candidates = sorted(
        ((float(np.ravel(errors)[i]), rvecs[i], tvecs[i]) for i in range(count)), key=lambda c: c[0]
    )
    best = candidates[0]
    if prefer_normal is not None and len(candidates) > 1 and candidates[1][0] < 1.5 * max(best[0], 1e-9):

        def agreement(c: tuple[float, Any, Any]) -> float:
            return float(cv2.Rodrigues(c[1])[0][:, 2] @ prefer_normal)

        best = max(candidates[:2], key=agreement)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, distortion, best[1].copy(), best[2].copy())
    projected, _ = cv2.projectPoints(obj, rvec, tvec, k, distortion)
    rms = float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=2))))
    return se3(cv2.Rodrigues(rvec)[0], tvec), rms


def solve_in_plane(
    camera_from_plane: Matrix, object_xy: Matrix, image_px: Matrix, k: Matrix, distortion: Matrix
) -> tuple[Matrix, float]:
    """T_camera_object for an object known to lie in a plane whose pose in the camera is known:
    only its place and turn within the plane are found (3 degrees of freedom, not 6). Each pixel's
    ray meets the plane; the object's points (x, y in its own frame) are fitted to those points by
    the least-squares rigid motion in 2D (Kabsch). Returns the pose and its RMS reprojection error.

    A small tag alone gives its tilt poorly (a degree at 1 m for a 4 cm tag); a plane found from
    many points spread wide gives it far better, and shares its depth error with the object, so
    that the error cancels in their relative pose."""
    import cv2

    img = np.ascontiguousarray(image_px, np.float64).reshape(-1, 1, 2)
    rays = np.column_stack([cv2.undistortPoints(img, k, distortion).reshape(-1, 2), np.ones(len(img))])
    r, t = camera_from_plane[:3, :3], camera_from_plane[:3, 3]
    normal = r[:, 2]
    hits = rays * ((normal @ t) / (rays @ normal))[:, None]
    on_plane = (hits - t) @ r  # R^T (P - t), row by row
    src, dst = np.asarray(object_xy, np.float64)[:, :2], on_plane[:, :2]
    src_mean, dst_mean = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - src_mean).T @ (dst - dst_mean))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    turn = vt.T @ np.diag([1.0, d]) @ u.T
    shift = dst_mean - turn @ src_mean
    rotation = np.eye(3)
    rotation[:2, :2] = turn
    camera_from_object = camera_from_plane @ se3(rotation, [shift[0], shift[1], 0.0])
    obj3 = np.column_stack([src, np.zeros(len(src))])
    rvec = cv2.Rodrigues(camera_from_object[:3, :3])[0]
    projected, _ = cv2.projectPoints(obj3, rvec, camera_from_object[:3, 3], k, distortion)
    rms = float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=2))))
    return camera_from_object, rms
