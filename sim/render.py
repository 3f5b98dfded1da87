"""A fast renderer of the sim's known scene, for a fixed camera: the printed pad and the ground,
then boxes (blocks, the drone, a tether) drawn as shaded polygons.

The camera never moves, so the pad and the ground are warped through the camera once into a cached
background. Each frame copies it and paints the boxes far to near (painter's algorithm), each box's
camera-facing faces filled flat with one shade. That is exact for the sim's scenes of small,
separate boxes; boxes that interpenetrate, or a small box beside a much larger one, may be drawn
in the wrong order.

Shading follows pybullet's ER_TINY_RENDERER (ambient, Lambert diffuse, a little Blinn-Phong
specular), with its defaults, so frames look alike. Pixels follow its convention too (see
sim/camera.py), so a point lands on the same pixel in either renderer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p

from llmdrone.schemas.messages import Vec3
from llmdrone.schemas.pad import PadLayout, PadPlacement
from llmdrone.sim.camera import NEAR_M, SimCamera
from llmdrone.sim.world import (
    ORIGIN_TAG_BORDER,
    origin_tag_plane,
    origin_tag_texture,
    pad_texture,
)

Quaternion = tuple[float, float, float, float]
Rgb = tuple[int, int, int]
Image = npt.NDArray[np.uint8]
Floats = npt.NDArray[np.float64]

GROUND_RGB: Rgb = (115, 120, 128)
"""World's ground, rgba (0.45, 0.47, 0.5), as bytes."""
SKY_RGB: Rgb = (255, 255, 255)
SUPERSAMPLE = 2
"""The background is drawn at this many samples per pixel side, then averaged: sharp, unaliased tags."""
_FINE = np.array(
    [[SUPERSAMPLE, 0, (SUPERSAMPLE - 1) / 2], [0, SUPERSAMPLE, (SUPERSAMPLE - 1) / 2], [0, 0, 1]]
)
"""From a pixel's coordinates to those of the supersampled image."""
MAX_TEXTURE_PX = 4096
SHIFT_BITS = 4
"""Sub-pixel bits of polygon vertices given to OpenCV."""

# A box's corner k sits at sign (k & 1, k & 2, k & 4) along its (x, y, z) half-sizes. Its faces, as
# corner loops, in the order -x, +x, -y, +y, -z, +z.
_CORNER_SIGNS = np.array([[(k >> a & 1) * 2 - 1 for a in range(3)] for k in range(8)], np.float64)
_FACES = np.array([[0, 2, 6, 4], [1, 3, 7, 5], [0, 1, 5, 4], [2, 3, 7, 6], [0, 1, 3, 2], [4, 5, 7, 6]])
_FACE_AXIS = np.array([0, 0, 1, 1, 2, 2])
_FACE_SIGN = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])


def _faces_across() -> npt.NDArray[np.intp]:
    """For edge j of each face (corner j to corner j + 1 of its loop), the other face on that edge."""
    table = np.empty((6, 4), np.intp)
    for f, loop in enumerate(_FACES):
        for j in range(4):
            ends = {loop[j], loop[(j + 1) % 4]}
            table[f, j] = next(g for g in range(6) if g != f and ends <= set(_FACES[g]))
    return table


_ACROSS = _faces_across()


@dataclass(frozen=True)
class Box:
    centre_m: Vec3
    orientation_xyzw: Quaternion
    size_m: Vec3
    """Full edge lengths along the box's own x, y and z."""
    rgb: Rgb

    @classmethod
    def between(cls, start_m: Vec3, end_m: Vec3, thickness_m: float, rgb: Rgb) -> Box:
        """A thin box from one point to another: a tether, a magnet's rod."""
        start, end = np.asarray(start_m, np.float64), np.asarray(end_m, np.float64)
        length = float(np.linalg.norm(end - start))
        axis = (end - start) / length if length > 0 else np.array([0.0, 0.0, 1.0])
        # The rotation taking +z onto the axis: half-way quaternion (z x axis, 1 + z . axis).
        q = np.array([-axis[1], axis[0], 0.0, 1.0 + axis[2]])
        q = q / np.linalg.norm(q) if q[3] > 1e-9 else np.array([1.0, 0.0, 0.0, 0.0])
        centre = (start + end) / 2
        x, y, z, w = (float(c) for c in q)
        return cls(_vec3(centre), (x, y, z, w), (thickness_m, thickness_m, length), rgb)


def pybullet_boxes(client: int, largest_m: float = 1.0) -> list[Box]:
    """The boxes of a pybullet scene as it stands: every box-shaped visual of a body's base.

    Boxes with a side over largest_m (the ground, which the background already shows) and other
    shapes (the pad's mesh) are left out.
    """
    boxes = []
    for i in range(p.getNumBodies(physicsClientId=client)):
        body = p.getBodyUniqueId(i, physicsClientId=client)
        position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=client)
        for shape in p.getVisualShapeData(body, physicsClientId=client):
            _, link, kind, size, _, offset, turn, rgba = shape[:8]
            if kind != p.GEOM_BOX or link != -1 or max(size) > largest_m:
                continue
            centre, orientation_xyzw = p.multiplyTransforms(position, orientation, offset, turn)
            rgb = (round(rgba[0] * 255), round(rgba[1] * 255), round(rgba[2] * 255))
            boxes.append(Box(centre, orientation_xyzw, size, rgb))
    return boxes


@dataclass(frozen=True)
class RenderOptions:
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05
    shininess: float = 10.0
    light_direction: Vec3 = (0.3, -0.4, 1.0)
    """Towards the light, in the world frame; World.render uses the same."""
    noise_sigma: float = 0.0
    """Gaussian sensor noise, in grey levels."""
    blur_sigma_px: float = 0.0
    motion_blur_px: int = 0
    """Length of a straight motion-blur streak; 0 or 1 is none."""
    motion_blur_deg: float = 0.0
    """Direction of the streak, from the image's x axis towards its y axis."""
    seed: int = 0


class Renderer:
    """Frames of one camera over one pad. Not thread-safe: frames share one drawing buffer."""

    def __init__(
        self,
        layout: PadLayout,
        camera: SimCamera,
        options: RenderOptions = RenderOptions(),
        pad_pose: PadPlacement | None = None,
    ) -> None:
        self.layout = layout
        self.camera = camera
        self.pad_pose = pad_pose or PadPlacement()
        self.options = options
        self._k = camera.intrinsics()
        self._rotation, self._translation = camera.extrinsics()
        self._eye = np.asarray(camera.eye_m, np.float64)
        light = np.asarray(options.light_direction, np.float64)
        self._light = light / np.linalg.norm(light)
        self._background = self._draw_background()
        self._canvas = self._background.copy()
        self._noise = _Noise(camera.height_px, camera.width_px, options) if options.noise_sigma > 0 else None
        self._motion = _motion_kernel(options.motion_blur_px, options.motion_blur_deg)

    def render(self, boxes: Sequence[Box]) -> Image:
        """An RGB frame, as World.render gives."""
        bgr = self._draw(boxes)
        rgb = np.empty_like(bgr)
        cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB, dst=rgb)
        return rgb

    def render_jpeg(self, boxes: Sequence[Box], quality: int = 90) -> bytes:
        ok, jpeg = cv2.imencode(".jpg", self._draw(boxes), [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError("OpenCV failed to encode a frame")
        return jpeg.tobytes()

    # --- a frame ---------------------------------------------------------------------------------

    def _draw(self, boxes: Sequence[Box]) -> Image:
        """The frame in BGR, in the shared buffer."""
        canvas = self._canvas
        np.copyto(canvas, self._background)
        if boxes:
            self._paint(canvas, boxes)
        if self.options.blur_sigma_px > 0:
            cv2.GaussianBlur(canvas, (0, 0), self.options.blur_sigma_px, dst=canvas)
        if self._motion is not None:
            cv2.filter2D(canvas, -1, self._motion, dst=canvas)
        if self._noise is not None:
            self._noise.add_to(canvas)
        return canvas

    def _paint(self, canvas: Image, boxes: Sequence[Box]) -> None:
        centres = np.array([b.centre_m for b in boxes], np.float64)
        rotations = _rotations(np.array([b.orientation_xyzw for b in boxes], np.float64))
        halves = np.array([b.size_m for b in boxes], np.float64) / 2
        corners = centres[:, None, :] + np.einsum("nij,nkj->nki", rotations, _CORNER_SIGNS * halves[:, None])
        normals = np.moveaxis(rotations[:, :, _FACE_AXIS], 1, 2) * _FACE_SIGN[:, None]  # (box, face, xyz)
        face_centres = centres[:, None, :] + normals * np.take(halves, _FACE_AXIS, axis=1)[:, :, None]
        facing = np.einsum("nfi,nfi->nf", normals, self._eye - face_centres) > 0
        colours = self._shades(normals, face_centres, np.array([b.rgb for b in boxes], np.float64))
        in_camera = corners @ self._rotation.T + self._translation
        outline = ~facing[:, _ACROSS]  # (box, face, edge): edges that bound what the box covers
        polygons = _fixed_point(_inset(self._pixels(in_camera)[:, _FACES], outline))
        depth = in_camera[:, :, 2]
        for n in np.argsort(-np.linalg.norm(centres - self._eye, axis=1)):
            for f in np.flatnonzero(facing[n]):
                loop = _FACES[f]
                if depth[n, loop].min() > NEAR_M:
                    cv2.fillConvexPoly(canvas, polygons[n, f], colours[n][f], cv2.LINE_8, SHIFT_BITS)
                else:
                    self._fill_clipped(canvas, in_camera[n, loop], colours[n][f])

    def _shades(self, normals: Floats, points: Floats, rgb: Floats) -> list[list[list[float]]]:
        """BGR of each face (box, face), lit as pybullet lights a surface."""
        lit = self._lighting(normals, points)
        bgr = rgb[:, None, ::-1] * lit[:, :, None]
        return np.minimum(bgr, 255).round().tolist()

    def _lighting(self, normals: Floats, points: Floats) -> Floats:
        """The brightness factor of surfaces with these unit normals at these points."""
        o = self.options
        view = self._eye - points
        view /= np.linalg.norm(view, axis=-1, keepdims=True)
        halfway = view + self._light
        halfway /= np.linalg.norm(halfway, axis=-1, keepdims=True)
        diffuse = np.maximum(normals @ self._light, 0)
        specular = np.maximum(np.einsum("...i,...i->...", normals, halfway), 0) ** o.shininess
        return o.ambient + o.diffuse * diffuse + o.specular * specular

    def _pixels(self, in_camera: Floats) -> Floats:
        """Pixels of points in the camera frame; those nearer than the near plane are not used."""
        projected = in_camera @ self._k.T
        return projected[..., :2] / np.maximum(projected[..., 2:], NEAR_M)

    def _fill_clipped(self, canvas: Image, loop: Floats, colour: list[float]) -> None:
        """Fill a face that crosses the near plane: only its part in front of the camera."""
        kept = _clip_near(loop)
        if len(kept) >= 3:
            cv2.fillConvexPoly(canvas, _fixed_point(self._pixels(kept)), colour, cv2.LINE_8, SHIFT_BITS)

    # --- the background --------------------------------------------------------------------------

    def _draw_background(self) -> Image:
        """Ground, pad, origin tag and sky in BGR, drawn SUPERSAMPLE times finer then averaged down.

        The ground is taken as unbounded: World's is a 10 m square, which this camera never sees
        past. The pad and the origin tag are drawn at z=0, half a millimetre under World's quads.
        """
        w, h = self.camera.width_px, self.camera.height_px
        size = (w * SUPERSAMPLE, h * SUPERSAMPLE)
        fine = np.empty((size[1], size[0], 3), np.uint8)
        fine[:] = GROUND_RGB[::-1]
        px_per_m = self._texture_scale()
        texture = pad_texture(self.layout, px_per_m)
        to_fine = (
            _FINE @ self._plane_to_image() @ np.array(self.pad_pose.plane()) @ self._texel_to_plane(px_per_m)
        )
        cv2.warpPerspective(texture, to_fine, size, dst=fine, borderMode=cv2.BORDER_TRANSPARENT)
        tag = origin_tag_texture(self.layout, px_per_m)
        half = self.layout.origin_tag_size_m * ORIGIN_TAG_BORDER / 2
        s = (2 * half) / tag.shape[0]
        tag_texel_to_plane = np.array([[s, 0, s / 2 - half], [0, -s, half - s / 2], [0, 0, 1]])
        to_fine = _FINE @ self._plane_to_image() @ origin_tag_plane(self.layout) @ tag_texel_to_plane
        cv2.warpPerspective(tag, to_fine, size, dst=fine, borderMode=cv2.BORDER_TRANSPARENT)
        plane = self._lighting(np.array([0.0, 0.0, 1.0]), np.asarray(self.camera.target_m, np.float64))
        cv2.convertScaleAbs(fine, dst=fine, alpha=float(plane))
        fine[~self._sees_ground(size)] = SKY_RGB[::-1]
        background = np.empty((h, w, 3), np.uint8)
        cv2.resize(fine, (w, h), dst=background, interpolation=cv2.INTER_AREA)
        return background

    def _plane_to_image(self) -> Floats:
        """The homography from (x, y) on the ground to pixels."""
        r, t = self._rotation, self._translation
        return self._k @ np.column_stack([r[:, 0], r[:, 1], t])

    def _texel_to_plane(self, px_per_m: float) -> Floats:
        """From pad_texture's pixel (col, row) to the point of the pad under that texel's centre."""
        margin = self.layout.margin_m
        top = self.layout.size_m + margin
        s = 1 / px_per_m
        return np.array([[s, 0, s / 2 - margin], [0, -s, top - s / 2], [0, 0, 1]])

    def _sees_ground(self, size: tuple[int, int]) -> npt.NDArray[np.bool_]:
        """Which fine samples look down onto the ground (the rest is sky): a half-plane."""
        ray_z = (self._rotation.T @ np.linalg.inv(self._k) @ np.linalg.inv(_FINE))[2]
        u, v = np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64)
        return (ray_z[0] * u[None, :] + ray_z[1] * v[:, None] + ray_z[2]) < 0

    def _texture_scale(self) -> float:
        """Texture pixels per metre: about one texel per fine sample where the pad looks largest."""
        lo, hi = -self.layout.margin_m, self.layout.size_m + self.layout.margin_m
        on_floor = [self.pad_pose.to_world(x, y) for x, y in ((lo, lo), (hi, lo), (hi, hi), (lo, hi))]
        corners = self.camera.project([(x, y, 0.0) for x, y in on_floor])
        edges_px = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)
        widest = np.nanmax(edges_px) if np.isfinite(edges_px).any() else 1.0
        return float(np.clip(widest / (hi - lo) * SUPERSAMPLE, 200.0, MAX_TEXTURE_PX / (hi - lo)))


class _Noise:
    """Gaussian noise drawn once into tiles larger than a frame; each frame adds them at a random
    offset, as two saturating adds of unsigned bytes, which costs far less than fresh noise."""

    MARGIN_PX = 64

    def __init__(self, height_px: int, width_px: int, options: RenderOptions) -> None:
        self._rng = np.random.default_rng(options.seed)
        shape = (height_px + self.MARGIN_PX, width_px + self.MARGIN_PX, 3)
        noise = np.rint(self._rng.normal(0.0, options.noise_sigma, shape))
        self._up = np.clip(noise, 0, 255).astype(np.uint8)
        self._down = np.clip(-noise, 0, 255).astype(np.uint8)
        self._size = (height_px, width_px)

    def add_to(self, canvas: Image) -> None:
        dy, dx = self._rng.integers(0, self.MARGIN_PX, 2)
        h, w = self._size
        cv2.add(canvas, self._up[dy : dy + h, dx : dx + w], dst=canvas)
        cv2.subtract(canvas, self._down[dy : dy + h, dx : dx + w], dst=canvas)


def _motion_kernel(length_px: int, angle_deg: float) -> npt.NDArray[np.float32] | None:
    if length_px <= 1:
        return None
    kernel = np.zeros((length_px, length_px), np.float32)
    c = (length_px - 1) / 2
    dx, dy = np.cos(np.radians(angle_deg)) * c, np.sin(np.radians(angle_deg)) * c
    cv2.line(kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0)
    return kernel / kernel.sum()


def _rotations(xyzw: Floats) -> Floats:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4)."""
    q = xyzw / np.linalg.norm(xyzw, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )


def _clip_near(loop: Floats) -> Floats:
    """The part of a convex polygon (camera frame) at or beyond the near plane (Sutherland-Hodgman)."""
    kept = []
    for a, b in zip(loop, np.roll(loop, -1, axis=0), strict=True):
        a_in, b_in = a[2] >= NEAR_M, b[2] >= NEAR_M
        if a_in:
            kept.append(a)
        if a_in != b_in:
            kept.append(a + (b - a) * (NEAR_M - a[2]) / (b[2] - a[2]))
    return np.array(kept).reshape(-1, 3)


def _inset(polygons: Floats, outline: npt.NDArray[np.bool_]) -> Floats:
    """Convex polygons (..., 4, 2) in pixels, with their outline edges moved inwards.

    OpenCV fills every pixel within half a pixel of a polygon, where pybullet fills only the pixels
    whose centres it covers: left alone, boxes come out about a pixel too wide. Moving each outline
    edge in by half a pixel, along x or y whichever is nearer its normal, makes up for that. Edges
    between two faces of a box stay, so no seam opens between them. A polygon too thin to move in
    is kept as it is.
    """
    edges = np.roll(polygons, -1, axis=-2) - polygons
    x, y = polygons[..., 0], polygons[..., 1]
    turn = np.sign((x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y).sum(axis=-1))
    normals = np.stack([edges[..., 1], -edges[..., 0]], axis=-1) * turn[..., None, None]  # outwards
    normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    # Edge j lies on the line normals_j . p = offsets_j; corner j is where lines j - 1 and j meet.
    offsets = np.einsum("...i,...i->...", normals, polygons) - 0.5 * np.abs(normals).max(axis=-1) * outline
    a, c = np.roll(normals, 1, axis=-2), np.roll(offsets, 1, axis=-1)
    det = a[..., 0] * normals[..., 1] - a[..., 1] * normals[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        moved = np.stack(
            [
                (c * normals[..., 1] - a[..., 1] * offsets) / det,
                (a[..., 0] * offsets - normals[..., 0] * c) / det,
            ],
            axis=-1,
        )
        same_way = np.einsum("...i,...i->...", np.roll(moved, -1, axis=-2) - moved, edges) > 0
    # Near-parallel neighbours (a face seen edge-on) can send a corner far off: keep those as they are.
    kept = same_way.all(axis=-1) & (np.abs(moved - polygons) < 8).all(axis=(-2, -1))
    return np.where(kept[..., None, None], moved, polygons)


def _fixed_point(pixels: Floats) -> npt.NDArray[np.int32]:
    return np.rint(pixels * (1 << SHIFT_BITS)).astype(np.int32, order="C")  # OpenCV takes rows of (x, y)


def _vec3(v: Floats) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))
