"""Render a labelled block dataset from the sim, in YOLO format.

DIR/images/{train,val,test}/*.jpg, DIR/labels/{train,val,test}/*.txt (one line per block:
class 0, then the box's centre x, centre y, width and height, each a fraction of the image) and
DIR/data.yaml. Each image is the work area of one sim frame (the printed pad and the supply,
with a random margin), cropped from a 1280 x 720 frame as the detector sees it at run time.

Every few images the camera moves around SimCamera.over's pose (distance x0.85 to x1.2, tilt
-6 to +14 degrees, yaw +-12 degrees, target +-3 cm) and the light changes; every image has its
own blocks (random cells, some off-centre and turned, a few stacked two high; supply slots; one
hanging under the drone now and then), drone (occluding what it covers), ground around the pad
(flat colours, noise, stripes, tiles), blur, sensor noise and JPEG quality.

train and val share one distribution. test is held out: its block colours and its lighting are
never seen in training. Block hues (HSV): train and val 0-150 and 230-360 degrees, and the sim's
red; test 160-220 degrees. Ambient light: train and val 0.45-0.80, test 0.28-0.42 or 0.83-0.95.
Diffuse light: train and val 0.15-0.45, test 0.45-0.60.

A block's label is the tight box of its eight projected corners; where the drone, its tether or
the block it carries hides part of it, the box of the part still visible. Blocks hidden more than
60 % (or cut by the crop that much) are left unlabelled.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from llmdrone.schemas.pad import DRONE_BODY_M, PadLayout, yaw_quaternion

if TYPE_CHECKING:
    import numpy.typing as npt

    from llmdrone.sim.camera import SimCamera
    from llmdrone.sim.render import Box

CLASS_NAMES = ["block"]
MIN_VISIBLE = 0.4
IMAGES_PER_POSE = 3
SIM_RED = (217, 31, 26)
TRAIN_HUES = ((0.0, 150.0), (230.0, 360.0))
TEST_HUES = ((160.0, 220.0),)
TRAIN_AMBIENT = ((0.45, 0.80),)
TEST_AMBIENT = ((0.28, 0.42), (0.83, 0.95))
TRAIN_DIFFUSE = ((0.15, 0.45),)
TEST_DIFFUSE = ((0.45, 0.60),)


@dataclass(frozen=True)
class Split:
    name: str
    hues: tuple[tuple[float, float], ...]
    ambient: tuple[tuple[float, float], ...]
    diffuse: tuple[tuple[float, float], ...]
    sim_red: float
    """Chance that an image's blocks are the sim's own red."""


SPLITS = {
    "train": Split("train", TRAIN_HUES, TRAIN_AMBIENT, TRAIN_DIFFUSE, 0.25),
    "val": Split("val", TRAIN_HUES, TRAIN_AMBIENT, TRAIN_DIFFUSE, 0.25),
    "test": Split("test", TEST_HUES, TEST_AMBIENT, TEST_DIFFUSE, 0.0),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="the dataset's folder (made if missing)")
    parser.add_argument("--images", type=int, default=1000, help="train and val images (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--val", type=float, default=0.15, help="share of --images for val (default 0.15)")
    parser.add_argument(
        "--test", type=int, default=None, help="held-out test images (default a fifth of --images)"
    )


def main(args: argparse.Namespace) -> int:
    if args.images < 2:
        print("vision dataset: --images must be at least 2 (one for train, one for val)", file=sys.stderr)
        return 2
    n_val = max(1, round(args.images * args.val))
    n_test = max(1, args.images // 5) if args.test is None else max(0, args.test)
    counts = {"train": args.images - n_val, "val": n_val, "test": n_test}
    out: Path = args.out
    total = sum(counts.values())
    started = time.perf_counter()
    done = 0
    boxes = 0
    for index, (name, count) in enumerate(counts.items()):
        generator = Generator(PadLayout(), SPLITS[name], np.random.default_rng([args.seed, index]))
        (out / "images" / name).mkdir(parents=True, exist_ok=True)
        (out / "labels" / name).mkdir(parents=True, exist_ok=True)
        for i in range(count):
            sample = generator.sample()
            stem = f"{name}_{i:05d}"
            sample.write(out / "images" / name / f"{stem}.jpg", out / "labels" / name / f"{stem}.txt")
            done += 1
            boxes += len(sample.labels)
            if done % 50 == 0 or done == total:
                rate = done / (time.perf_counter() - started) * 60
                print(
                    f"vision dataset: {done}/{total} images ({name}), {boxes} blocks, {rate:.0f} images/min"
                )
    write_data_yaml(out)
    elapsed = time.perf_counter() - started
    print(
        f"vision dataset: wrote {total} images ({counts['train']} train, {counts['val']} val, "
        f"{counts['test']} test), {boxes} labelled blocks to {out} in {elapsed:.1f} s"
    )
    return 0


def write_data_yaml(out: Path) -> None:
    names = "\n".join(f"  {i}: {n}" for i, n in enumerate(CLASS_NAMES))
    (out / "data.yaml").write_text(
        f"# made by `llmdrone vision dataset`\npath: {out.resolve()}\n"
        f"train: images/train\nval: images/val\ntest: images/test\nnames:\n{names}\n"
    )


@dataclass
class Sample:
    image: npt.NDArray[np.uint8]
    """BGR."""
    labels: list[tuple[float, float, float, float]]
    """Boxes x0, y0, x1, y1 in the image's pixels."""
    jpeg_quality: int
    roi: tuple[int, int, int, int]
    """The work area (workarea.work_area_roi), in the image's pixels."""

    def as_written(self) -> npt.NDArray[np.uint8]:
        """The image as it reads back from its JPEG."""
        import cv2

        ok, jpeg = cv2.imencode(".jpg", self.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        assert ok
        return np.asarray(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), np.uint8)

    def write(self, image_path: Path, label_path: Path) -> None:
        import cv2

        cv2.imwrite(str(image_path), self.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        h, w = self.image.shape[:2]
        lines = [
            f"0 {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} {(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}"
            for x0, y0, x1, y1 in self.labels
        ]
        label_path.write_text("".join(line + "\n" for line in lines))


class Generator:
    """Random labelled crops of sim frames for one split."""

    def __init__(self, layout: PadLayout, split: Split, rng: np.random.Generator, crop: bool = True) -> None:
        self.layout = layout
        self.split = split
        self.rng = rng
        self.crop = crop
        """Crop each frame to its work area (the dataset), or keep whole frames (benches)."""
        self._left = 0
        self._pose: _Pose | None = None

    def sample(self) -> Sample:
        if self._pose is None or self._left == 0:
            self._pose = _Pose(self.layout, self.split, self.rng, self.crop)
            self._left = IMAGES_PER_POSE
        self._left -= 1
        return self._pose.sample(self.rng)


def _uniform(rng: np.random.Generator, ranges: tuple[tuple[float, float], ...]) -> float:
    widths = np.array([hi - lo for lo, hi in ranges])
    k = int(rng.choice(len(ranges), p=widths / widths.sum()))
    return float(rng.uniform(*ranges[k]))


def _hsv_rgb(h_deg: float, s: float, v: float) -> tuple[int, int, int]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((h_deg % 360) / 360, s, v)
    return (round(r * 255), round(g * 255), round(b * 255))


def random_camera(layout: PadLayout, rng: np.random.Generator) -> SimCamera:
    """A camera near SimCamera.over's pose."""
    from llmdrone.sim.camera import SimCamera

    base = SimCamera.over(layout)
    eye, target = np.asarray(base.eye_m), np.asarray(base.target_m)
    offset = eye - target
    distance = float(np.linalg.norm(offset)) * rng.uniform(0.85, 1.2)
    tilt = math.atan2(math.hypot(offset[0], offset[1]), offset[2]) + math.radians(rng.uniform(-6, 14))
    yaw = math.atan2(offset[1], offset[0]) + math.radians(rng.uniform(-12, 12))
    target = target + np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0])
    direction = np.array(
        [math.sin(tilt) * math.cos(yaw), math.sin(tilt) * math.sin(yaw), math.cos(tilt)], np.float64
    )
    eye = target + distance * direction
    return SimCamera(base.width_px, base.height_px, _vec(eye), _vec(target))


class _Pose:
    """One camera, light and ground; a few images of different scenes under them."""

    def __init__(self, layout: PadLayout, split: Split, rng: np.random.Generator, crop: bool = True) -> None:
        import cv2

        from llmdrone.actors.vision.workarea import work_area_roi
        from llmdrone.sim.render import Renderer, RenderOptions

        self.layout = layout
        self.split = split
        self.crop = crop
        self.camera = random_camera(layout, rng)
        ambient, diffuse = _uniform(rng, split.ambient), _uniform(rng, split.diffuse)
        light = (rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0)
        self.options = RenderOptions(ambient=ambient, diffuse=diffuse, light_direction=light)
        self.renderer = Renderer(layout, self.camera, self.options)
        self.plain = cv2.cvtColor(self.renderer.render([]), cv2.COLOR_RGB2BGR)
        size = (self.camera.width_px, self.camera.height_px)
        self.roi = work_area_roi(layout, self.camera.project, size, margin_px=0)
        self.detect_roi = work_area_roi(layout, self.camera.project, size)
        # The printed pad's outline: everything else is ground, which gets a random look.
        lo, hi = -layout.margin_m, layout.size_m + layout.margin_m
        outline = self.camera.project([(lo, lo, 0), (hi, lo, 0), (hi, hi, 0), (lo, hi, 0)])
        pad = np.zeros(self.plain.shape[:2], np.uint8)
        cv2.fillConvexPoly(pad, np.round(outline).astype(np.int32), 255)
        light_n = np.asarray(light) / np.linalg.norm(light)
        brightness = min(ambient + diffuse * float(light_n[2]), 1.2)
        ground = _ground(rng, self.plain.shape[:2], brightness)
        self.background = np.where(pad[:, :, None] > 0, self.plain, ground)

    def sample(self, rng: np.random.Generator) -> Sample:
        import cv2

        blocks, occluders, hanging = self._scene(rng)
        boxes = blocks + occluders
        frame = cv2.cvtColor(self.renderer.render(boxes), cv2.COLOR_RGB2BGR)
        # Crop: the work area with a random margin on each side.
        x0, y0, x1, y1 = self.roi
        w, h = self.camera.width_px, self.camera.height_px
        m = rng.integers(4, 60, 4) if self.crop else np.array([w, h, w, h])
        cx0, cy0 = max(0, x0 - int(m[0])), max(0, y0 - int(m[1]))
        cx1, cy1 = min(w, x1 + int(m[2])), min(h, y1 + int(m[3]))
        crop = frame[cy0:cy1, cx0:cx1]
        plain = self.plain[cy0:cy1, cx0:cx1]
        painted = (crop != plain).any(axis=2)
        image = np.where(painted[:, :, None], crop, self.background[cy0:cy1, cx0:cx1])
        image = _degrade(rng, np.ascontiguousarray(image))
        labels = self._labels(blocks, occluders, hanging, (cx0, cy0, cx1, cy1))
        rx0, ry0, rx1, ry1 = self.detect_roi
        roi = (max(0, rx0 - cx0), max(0, ry0 - cy0), min(cx1, rx1) - cx0, min(cy1, ry1) - cy0)
        return Sample(image, labels, int(rng.integers(40, 96)), roi)

    # --- the scene --------------------------------------------------------------------------------

    def _colours(self, rng: np.random.Generator, n: int) -> list[tuple[int, int, int]]:
        if rng.random() < self.split.sim_red:
            return [SIM_RED] * n
        if rng.random() < 0.5:  # one colour for all, as a real supply
            one = _hsv_rgb(_uniform(rng, self.split.hues), rng.uniform(0.45, 1.0), rng.uniform(0.35, 0.95))
            return [one] * n
        return [
            _hsv_rgb(_uniform(rng, self.split.hues), rng.uniform(0.45, 1.0), rng.uniform(0.35, 0.95))
            for _ in range(n)
        ]

    def _scene(self, rng: np.random.Generator) -> tuple[list[Box], list[Box], int | None]:
        """Blocks (pad, stacks, supply, maybe one hanging, last), then the drone's boxes; and the
        hanging block's index among the blocks."""
        from llmdrone.sim.render import Box

        layout = self.layout
        b = layout.block_m
        centres: list[tuple[float, float, float, float]] = []  # x, y, z, yaw
        empty = rng.random() < 0.05
        n_pad = 0 if empty else int(rng.integers(0, 22))
        cells = rng.choice(layout.cells * layout.cells, size=n_pad, replace=False)
        for c in cells:
            x, y = layout.cell_centre_m((int(c) % layout.cells, int(c) // layout.cells))
            yaw = 0.0
            if rng.random() < 0.3:  # off-centre, turned: a misplaced block
                x += rng.uniform(-0.4, 0.4) * (layout.cell_m - b) * 2
                y += rng.uniform(-0.4, 0.4) * (layout.cell_m - b) * 2
                yaw = rng.uniform(-25, 25)
            centres.append((x, y, b / 2, yaw))
            if rng.random() < 0.12:  # stacked two high
                centres.append((x, y, 1.5 * b, yaw + rng.uniform(-8, 8)))
        if not empty:
            slots = np.flatnonzero(rng.random(layout.supply_slots) < rng.uniform(0, 1))
            for s in slots:
                x, y, _ = layout.supply_slot_m(int(s))
                centres.append((x, y, b / 2, rng.uniform(-5, 5)))
        colours = self._colours(rng, len(centres) + 1)
        blocks = [
            Box((x, y, z), yaw_quaternion(yaw), (b, b, b), colours[i])
            for i, (x, y, z, yaw) in enumerate(centres)
        ]
        occluders: list[Box] = []
        hanging = None
        if rng.random() < 0.55:
            lo, hi = -0.12, layout.size_m + 0.03
            at = np.array([rng.uniform(lo, hi), rng.uniform(lo, hi), rng.uniform(0.05, 0.16)])
            if rng.random() < 0.3 and blocks:  # right over a block, hiding it
                target = blocks[int(rng.integers(len(blocks)))].centre_m
                at[:2] = np.asarray(target[:2]) + rng.uniform(-0.03, 0.03, 2)
            grey = int(rng.integers(20, 90))
            body = (grey, grey, grey + int(rng.integers(0, 15)))
            yaw = rng.uniform(-45, 45)
            occluders.append(Box(_vec(at), yaw_quaternion(yaw), DRONE_BODY_M, body))
            end = at - np.array([0.0, 0.0, layout.tether_m])
            if rng.random() < 0.5 and not empty:
                hanging = len(blocks)
                blocks.append(
                    Box(_vec(end - np.array([0, 0, b / 2])), yaw_quaternion(yaw), (b, b, b), colours[-1])
                )
            occluders.append(Box.between(_vec(at), _vec(end), 0.002, (90, 90, 90)))
        return blocks, occluders, hanging

    # --- labels -----------------------------------------------------------------------------------

    def _labels(
        self, blocks: list[Box], occluders: list[Box], hanging: int | None, crop: tuple[int, int, int, int]
    ) -> list[tuple[float, float, float, float]]:
        import cv2

        cx0, cy0, cx1, cy1 = crop
        hulls = [self._hull(box) for box in blocks]
        front = [self._hull(box) for box in occluders]
        labels = []
        for i, hull in enumerate(hulls):
            if hull is None:
                continue
            hiders = front if hanging is None or i == hanging else [*front, hulls[hanging]]
            x0, y0 = np.floor(hull.min(axis=0)).astype(int) - 1
            x1, y1 = np.ceil(hull.max(axis=0)).astype(int) + 2
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            offset = np.array([x0, y0], np.float64)
            cv2.fillConvexPoly(mask, _fixed(hull - offset), 1, cv2.LINE_8, 4)
            whole = int(mask.sum())
            if whole == 0:
                continue
            for other in hiders:
                if other is not None:
                    cv2.fillConvexPoly(mask, _fixed(other - offset), 0, cv2.LINE_8, 4)
            # Only what the crop holds.
            mask[:, : max(0, cx0 - x0)] = 0
            mask[: max(0, cy0 - y0)] = 0
            mask[:, max(0, cx1 - x0) :] = 0
            mask[max(0, cy1 - y0) :] = 0
            if mask.sum() < MIN_VISIBLE * whole:
                continue
            if mask.sum() == whole:  # the whole block: its exact projected box
                bx0, by0 = hull.min(axis=0)
                bx1, by1 = hull.max(axis=0)
            else:
                ys, xs = np.nonzero(mask)
                bx0, by0, bx1, by1 = xs.min() + x0, ys.min() + y0, xs.max() + x0 + 1, ys.max() + y0 + 1
            labels.append(
                (
                    float(np.clip(bx0, cx0, cx1)) - cx0,
                    float(np.clip(by0, cy0, cy1)) - cy0,
                    float(np.clip(bx1, cx0, cx1)) - cx0,
                    float(np.clip(by1, cy0, cy1)) - cy0,
                )
            )
        return labels

    def _hull(self, box: Box) -> npt.NDArray[np.float64] | None:
        """The convex outline of a box's eight projected corners, in frame pixels."""
        import cv2

        pixels = self.camera.project(box_corners(box))
        if not np.isfinite(pixels).all():
            return None
        return cv2.convexHull(pixels.astype(np.float32))[:, 0, :].astype(np.float64)


def box_corners(box: Box) -> npt.NDArray[np.float64]:
    """The eight corners of a box, in the world frame."""
    x, y, z, w = box.orientation_xyzw
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    signs = np.array([[(k >> a & 1) * 2 - 1 for a in range(3)] for k in range(8)], np.float64)
    return np.asarray(box.centre_m) + (signs * np.asarray(box.size_m) / 2) @ rotation.T


def block_labels(
    camera: SimCamera,
    blocks: list[Box],
    occluders: Sequence[Box] = (),
    hanging: int | None = None,
) -> list[tuple[float, float, float, float]]:
    """Labels of blocks in a whole sim frame, as the dataset makes them (for tests and benches)."""
    pose = _Pose.__new__(_Pose)
    pose.camera = camera
    return pose._labels(blocks, list(occluders), hanging, (0, 0, camera.width_px, camera.height_px))


def _fixed(points: npt.NDArray[np.float64]) -> npt.NDArray[np.int32]:
    return np.round(points * 16).astype(np.int32)


def _vec(v: npt.NDArray[np.float64]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _ground(rng: np.random.Generator, shape: tuple[int, int], brightness: float) -> npt.NDArray[np.uint8]:
    """A random floor: flat, noisy, striped (boards) or tiled, lit like the pad."""
    import cv2

    h, w = shape
    base = np.array([rng.uniform(30, 230) for _ in range(3)])
    if rng.random() < 0.5:  # mostly greys and browns
        grey = rng.uniform(40, 200)
        base = np.array([grey, grey, grey]) + rng.uniform(-25, 25, 3) * np.array([1.0, 0.6, 0.3])
    kind = int(rng.integers(4))
    ground = np.empty((h, w, 3), np.float32)
    ground[:] = base
    if kind == 1:  # blotchy noise
        small = rng.normal(0, rng.uniform(5, 30), (h // 16 + 1, w // 16 + 1, 1)).astype(np.float32)
        ground += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[:, :, None]
    elif kind == 2:  # boards
        period = rng.uniform(20, 90)
        angle = rng.uniform(0, math.pi)
        u = np.arange(w)[None, :] * math.cos(angle) + np.arange(h)[:, None] * math.sin(angle)
        stripes = (np.floor(u / period) % 2).astype(np.float32) * rng.uniform(-35, 35)
        ground += stripes[:, :, None]
    elif kind == 3:  # tiles
        period = int(rng.integers(40, 160))
        yy, xx = np.mgrid[0:h, 0:w]
        grout = ((xx % period) < 3) | ((yy % period) < 3)
        ground[grout] = base * 0.6
    ground += rng.normal(0, 3, (h, w, 1)).astype(np.float32)
    return np.clip(ground * brightness, 0, 255).astype(np.uint8)


def _degrade(rng: np.random.Generator, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """A camera's faults: defocus or motion blur, then sensor noise (JPEG comes when written)."""
    import cv2

    if rng.random() < 0.5:
        cv2.GaussianBlur(image, (0, 0), rng.uniform(0.4, 1.4), dst=image)
    elif rng.random() < 0.3:
        length = int(rng.integers(3, 8))
        kernel = np.zeros((length, length), np.float32)
        angle = rng.uniform(0, math.pi)
        c = (length - 1) / 2
        dx, dy = math.cos(angle) * c, math.sin(angle) * c
        cv2.line(kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0)
        cv2.filter2D(image, -1, kernel / kernel.sum(), dst=image)
    sigma = rng.uniform(0, 7)
    if sigma > 0.5:
        noise = rng.normal(0, sigma, image.shape).astype(np.float32)
        image = np.clip(image.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    return image
