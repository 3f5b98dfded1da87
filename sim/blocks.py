"""The paper's pad and blocks as collision geometry, and their magnets as forces.

The paper's pad (BaratiLab/CrazyConstruct, vision_module/pad_template.JPG) is a grid of raised,
truncated pyramids, each with a magnet at its top. Its blocks have "a hump at the top, serving as
an auto-localizing feature to guide the alignment when stacking blocks"; a block's underside is
hollowed to fit the hump it sits on, pad's or block's. So a block set down a few millimetres off
meets a slope, and slides towards the middle of its cell. The outer edges of a block are
bevelled, so that one lowered onto a neighbour's edge slides off it.

The magnets pull with a force that falls off with distance, F(d) = F0 / (1 + (d/d0)^2)^2: the
shape of the pull between two small magnets, which goes as 1/d^4 far off and stays finite at
contact. A pad's (or a block's top) magnet pulls on the magnet in the hollow of a block near
it, and once that pull is stronger than what the drone's hanging magnet holds, the block is the
pad's.

pybullet takes each convex part from an OBJ file: a block is seven (its body, the bevel round
its top, its hump, and the four walls round its hollow), the pad one hump per cell. The camera's
renderer (sim/render.py) still draws blocks as cubes and the pad flat: from above, a hump on a
block of one colour, or a white hump on the white pad, barely shows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import pybullet as p

from llmdrone.schemas.pad import PadLayout

MARGIN_M = 0.0001
"""pybullet's collision margin for these parts. Its default (about a millimetre for meshes)
would be a third of the gap between two blocks; much less than this, and a block pressed onto
a hump jumps off it. Every part is drawn this much inside the true surface, which the margin
then makes up."""
Point = tuple[float, float, float]
_FACES = (
    *((1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8)),  # bottom, top
    *((1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 4, 8), (3, 8, 7), (4, 1, 5), (4, 5, 8)),  # sides
)


def magnet_pull_n(layout: PadLayout, distance_m: float) -> float:
    """The pull of a pad's or a block's top magnet on a block's, at this distance."""
    return layout.magnet_pull_n / (1.0 + (distance_m / layout.magnet_reach_m) ** 2) ** 2


def hollow_depth_m(layout: PadLayout) -> float:
    """How far the hollow under a block reaches up: the hump it sits on, and a little play."""
    return layout.hump_height_m + layout.hump_clearance_m


def _hexahedron(path: Path, bottom: Sequence[Point], top: Sequence[Point]) -> str:
    """An OBJ file of the convex solid between four points at its bottom and four at its top,
    each counter-clockwise seen from above. pybullet keeps only vertices that a face uses."""
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in [*bottom, *top]]
    lines += [f"f {a} {b} {c}" for a, b, c in _FACES]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _square(half: float, z: float) -> list[Point]:
    return [(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)]


def _frustum(path: Path, bottom_half: float, top_half: float, z0: float, z1: float) -> str:
    return _hexahedron(path, _square(bottom_half, z0), _square(top_half, z1))


def _hump(path: Path, layout: PadLayout, base_z: float) -> str:
    """A hump standing on a surface at base_z, inside its true surface by MARGIN_M."""
    top_z = base_z + layout.hump_height_m - MARGIN_M
    return _frustum(path, layout.hump_base_m / 2 - MARGIN_M, layout.hump_top_m / 2 - MARGIN_M, base_z, top_z)


def block_shape(client: int, layout: PadLayout, folder: Path) -> int:
    """A block's collision shape about its body's centre: a bevelled cube, hollowed underneath to
    fit a hump, with a hump on top."""
    h = layout.block_m / 2 - MARGIN_M
    bevel = layout.bevel_m
    depth = hollow_depth_m(layout) + MARGIN_M
    opening = layout.hump_base_m / 2 + layout.hump_clearance_m + MARGIN_M
    roof = layout.hump_top_m / 2 + layout.hump_clearance_m + MARGIN_M
    files = [
        _frustum(folder / "block-body.obj", h, h, -h + depth, h - bevel),
        _frustum(folder / "block-bevel.obj", h, h - bevel, h - bevel, h),
        _hump(folder / "block-hump.obj", layout, h),
    ]
    # The walls around the hollow, one per side: from the hollow's sloped face out to the
    # bevelled outside. Each is convex, and together they leave the hollow empty.
    low, high = -h, -h + depth
    outer_low = h - bevel
    wall = (
        [
            (opening, -outer_low, low),
            (outer_low, -outer_low, low),
            (outer_low, outer_low, low),
            (opening, outer_low, low),
        ],
        [(roof, -h, high), (h, -h, high), (h, h, high), (roof, h, high)],
    )
    for quarter in range(4):
        c, s = round(math.cos(quarter * math.pi / 2)), round(math.sin(quarter * math.pi / 2))
        turned = [[(c * x - s * y, s * x + c * y, z) for x, y, z in ring] for ring in wall]
        files.append(_hexahedron(folder / f"block-wall-{quarter}.obj", *turned))
    return p.createCollisionShapeArray(
        shapeTypes=[p.GEOM_MESH] * len(files), fileNames=files, physicsClientId=client
    )


def pad_humps_shape(client: int, layout: PadLayout, folder: Path) -> int:
    """The pad's humps, one in the middle of every cell, in the pad's frame."""
    hump = _hump(folder / "pad-hump.obj", layout, 0.0)
    centres = [(*layout.cell_centre_m((x, y)), 0.0) for x in range(layout.cells) for y in range(layout.cells)]
    return p.createCollisionShapeArray(
        shapeTypes=[p.GEOM_MESH] * len(centres),
        fileNames=[hump] * len(centres),
        collisionFramePositions=centres,
        physicsClientId=client,
    )
