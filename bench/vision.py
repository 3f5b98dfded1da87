"""Vision's current-state and drop-off detectors, scored against the sim's ground truth.

Each placement is a block set down by hand in a pybullet world (sim/scenes.py), near a cell with
the scatter of a real drop-off, and left to settle where physics puts it: on the pad, on top of
another block, or tipped off it. Frames before and after come from the sim's renderer at
1280x720 with sensor noise, through JPEG, as the sim publishes them. A tenth of the trials place
nothing, to count false drop-offs.

The scenes mix lone blocks, blocks placed in the cell just behind an occupied one (seen from the
camera, partly hidden by it) and blocks set on top of one. Vision's belief before each drop is
the truth's cells and levels, so that each placement is scored on its own, with each block where
vision measured it when it landed.

Scored, for every trial with a block:
- the cell by the paper's interpolation between the corner tags and by the tags' homography,
  each with and without the height correction, and by the model-based classifier, from the
  camera overhead alone and with the sim's oblique camera (`up`'s default, 90,65) scoring its
  fits too; and the same without the blocks left tipped and the drop-offs vision calls disturbed;
- stacked against placed behind, among the trials next to an occupied cell: the paper's rule
  (distance and area thresholds) against the model-based classifier, and the model-based one
  again without the blocks that came to rest tipped against another, which are neither;
- how long the model-based classifier takes a drop-off, against finding the pad's tags in the
  same frames in the same run;
- the drop-off detector's precision and recall: the block detector's count on the pad going up,
  the frame difference, and either.

Run: `python bench/vision.py [--placements 550] [--seed 1 [3 ...]] [--sweep]`. Several seeds are
scored together, each its own run of scenes.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from llmdrone.actors.vision.actor import DISTURBED_FROM
from llmdrone.actors.vision.detector import MODEL_PATH, OnnxDetector
from llmdrone.actors.vision.pad import PadFinder, blocks_on_pad, decode_jpeg
from llmdrone.actors.vision.pad import PadPose as PadView
from llmdrone.actors.vision.state import (
    HEIGHT_AT,
    MIN_BLOCK_FRACTION,
    PAPER_AREA_FRACTION,
    PAPER_DISTANCE_CELLS,
    STACK_SMALL_FRACTION,
    Block,
    OtherView,
    PadCamera,
    Region,
    block_area_px,
    by_homography,
    by_interpolation,
    changed_region,
    changed_regions,
    classify,
    height_corrected,
    pad_roi,
    paper_level,
)
from llmdrone.schemas.messages import Cell
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import scene_boxes
from llmdrone.sim.render import Renderer, RenderOptions
from llmdrone.sim.scenes import set_down
from llmdrone.sim.world import World

OBLIQUE_DEG = (90.0, 65.0)
"""The second camera's direction, azimuth and elevation: `llmdrone up`'s default --oblique."""
BLOCKS_PER_WORLD = 30
SCATTER_M = 0.003
"""One sigma of a drop-off's error, per axis: the lab preset's bias and wander together."""
WIDE_SHARE, WIDE_M = 0.15, (0.005, 0.008)
"""A share of drop-offs land this far off, near a cell's border."""
NOTHING_SHARE = 0.1
KINDS = {"lone": 0.6, "behind": 0.2, "stacked": 0.2}
TIPPED_DEG = 10.0
KNOCKED_M = 0.001
"""A block that has moved further than this since it landed was knocked by a later one."""


@dataclass
class Trial:
    kind: str
    truth_cell: Cell | None
    truth_level: int
    found: bool
    cells: dict[str, Cell | None]
    changed: bool = False
    """The frame difference found a change the size of a block."""
    counted: bool = False
    """The block detector counted one more block on the pad."""
    level_model: int = 0
    level_two_views: int = 0
    level_paper: int = 0
    cell_paper: Cell | None = None
    classify_s: float = 0.0
    find_s: float = 0.0
    tipped: bool = False
    """The block came to rest tipped, leaning on another: neither stacked nor beside it."""
    disturbed: bool = False
    """The drop-off changed more than DISTURBED_FROM times a block's image: vision says it moved
    more than its own block, and a build stops there."""


def camera_of(sim: SimCamera) -> PadCamera:
    rotation, translation = sim.extrinsics()
    return PadCamera(sim.intrinsics(), np.zeros(0), rotation, translation)


def tilt_deg(xyzw: tuple[float, ...]) -> float:
    """The angle between the vertical and the nearest of a cube's face normals."""
    x, y, z, w = xyzw
    up = (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y))  # the rotation's third row
    return float(np.degrees(np.arccos(min(1.0, max(abs(c) for c in up)))))


def blocks_of(world: World) -> list[tuple[tuple[float, float], Cell, int]]:
    return [
        (world.pad_pose.to_pad(t.position_m[0], t.position_m[1]), t.cell, t.level)
        for t in world.truth()
        if t.cell is not None
    ]


def heights_of(world: World) -> dict[Cell, int]:
    """Blocks stacked in each cell, as the truth has them."""
    heights: dict[Cell, int] = {}
    for t in world.truth():
        if t.cell is not None:
            heights[t.cell] = max(heights.get(t.cell, 0), t.level + 1)
    return heights


def pick_target(
    rng: np.random.Generator, heights: dict[Cell, int], layout: PadLayout, camera_m
) -> tuple[str, Cell]:
    empty = [(x, y) for x in range(layout.cells) for y in range(layout.cells) if not heights.get((x, y))]
    kind = str(rng.choice(list(KINDS), p=list(KINDS.values())))
    singles = [c for c, h in heights.items() if h == 1]
    if kind == "stacked" and singles:
        return kind, singles[rng.integers(len(singles))]
    if kind == "behind":
        options = []
        for c in singles:
            centre = np.array(layout.cell_centre_m(c))
            away = centre - camera_m[:2]
            step = (
                int(np.sign(away[0])) if abs(away[0]) > abs(away[1]) else 0,
                int(np.sign(away[1])) if abs(away[1]) >= abs(away[0]) else 0,
            )
            behind = (c[0] + step[0], c[1] + step[1])
            if layout.contains(behind) and not heights.get(behind):
                options.append(behind)
        if options:
            return kind, options[rng.integers(len(options))]
    return "lone", empty[rng.integers(len(empty))]


@dataclass
class Scene:
    """One trial's frames and what is true of them."""

    kind: str
    truth_cell: Cell | None
    truth_level: int
    heights: dict[Cell, int]
    blocks: list[tuple[tuple[float, float], Cell, int]]
    """Every block on the grid before: where it truly rests on the pad, its cell and level."""
    truth_xy: tuple[float, float] | None
    """Where the new block truly came to rest on the pad."""
    truth_tilt_deg: float
    """How far the new block is tipped from resting on a face."""
    region: Region | None
    pose: PadView
    counts: tuple[int, int]
    """The block detector's count on the pad, before and after."""
    find_s: float = 0.0
    """How long finding the pad's tags in the frame after took: the baseline for classify's time."""
    before_jpeg: bytes = b""
    """The frame before, as the camera sent it: classify reads the colours of the blocks in it."""
    oblique_jpegs: tuple[bytes, bytes] = (b"", b"")
    """The oblique camera's frames before and after."""


@dataclass(frozen=True)
class Thresholds:
    min_block: float = MIN_BLOCK_FRACTION
    stack_small: float = STACK_SMALL_FRACTION
    paper_distance: float = PAPER_DISTANCE_CELLS
    paper_area: float = PAPER_AREA_FRACTION


@dataclass(frozen=True)
class Setup:
    layout: PadLayout
    camera: PadCamera
    lone_px: int
    oblique: PadCamera
    oblique_roi: np.ndarray


def render_scenes(placements: int, seed: int) -> tuple[Setup, list[Scene]]:
    rng = np.random.default_rng(seed)
    layout = PadLayout(cells=10)
    sim_camera = SimCamera.over(layout, 1280, 720)
    options = RenderOptions(noise_sigma=2.0, seed=seed)
    renderer = Renderer(layout, sim_camera, options)
    camera = camera_of(sim_camera)
    sim_oblique = SimCamera.oblique(layout, *OBLIQUE_DEG, 1280, 720)
    oblique_renderer = Renderer(layout, sim_oblique, options)
    oblique = camera_of(sim_oblique)
    finder = PadFinder(layout)
    detector = OnnxDetector(MODEL_PATH)
    world = World(layout)
    scenes: list[Scene] = []
    lost = 0
    started = time.monotonic()
    shape = (sim_camera.height_px, sim_camera.width_px)
    setup = Setup(
        layout,
        camera,
        block_area_px(camera, layout, (layout.cells // 2, layout.cells // 2), shape),
        oblique,
        pad_roi(oblique, layout, shape),
    )
    roi = pad_roi(camera, layout, shape)
    while len(scenes) < placements:
        if sum(1 for b in world.blocks if b.slot is None) >= BLOCKS_PER_WORLD:
            world.close()
            world = World(layout)
        heights, blocks = heights_of(world), blocks_of(world)
        before_jpeg = renderer.render_jpeg(scene_boxes(world))
        oblique_before = oblique_renderer.render_jpeg(scene_boxes(world))
        before = decode_jpeg(before_jpeg)
        assert before is not None
        view_before = finder.find(before)
        nothing = rng.random() < NOTHING_SHARE
        kind, cell = ("nothing", (0, 0)) if nothing else pick_target(rng, heights, layout, camera.centre_m)
        truth = None
        if not nothing:
            x, y = layout.cell_centre_m(cell)
            dx, dy = rng.normal(0.0, SCATTER_M, 2)
            if rng.random() < WIDE_SHARE:
                angle, reach = rng.uniform(0, 2 * np.pi), rng.uniform(*WIDE_M)
                dx, dy = reach * np.cos(angle), reach * np.sin(angle)
            truth = set_down(world, x + dx, y + dy, float(rng.uniform(-15, 15)))
        after = decode_jpeg(renderer.render_jpeg(scene_boxes(world)))
        oblique_after = oblique_renderer.render_jpeg(scene_boxes(world))
        assert before is not None and after is not None
        found_at = time.perf_counter()
        pose = finder.find(after)
        find_s = time.perf_counter() - found_at
        if pose is None:  # a block that tipped off the grid onto a tag: a scene vision cannot judge
            lost += 1
            continue
        region = changed_region(before, after, roi)
        counts = (
            len(blocks_on_pad(detector, before, view_before or pose, layout)),
            len(blocks_on_pad(detector, after, pose, layout)),
        )
        scenes.append(
            Scene(
                kind,
                truth.cell if truth else None,
                truth.level if truth else 0,
                heights,
                blocks,
                world.pad_pose.to_pad(*truth.position_m[:2]) if truth else None,
                tilt_deg(truth.orientation_xyzw) if truth else 0.0,
                region,
                pose,
                counts,
                find_s,
                before_jpeg if region is not None else b"",
                (oblique_before, oblique_after) if region is not None else (b"", b""),
            )
        )
        if len(scenes) % 50 == 0:
            print(f"  {len(scenes)}/{placements} scenes, {time.monotonic() - started:.0f} s", flush=True)
    world.close()
    if lost:
        print(f"  {lost} scenes left out: a block hid one of the pad's tags")
    return setup, scenes


def judge(setup: Setup, scenes: list[Scene], limits: Thresholds) -> list[Trial]:
    """Each scene's trial, in the order they were rendered. Vision's belief of where each block
    rests is its own measurement from when that block landed (a block knocked since, it places at
    its cell's centre), with the truth's cells and levels."""
    layout, camera, lone_px = setup.layout, setup.camera, setup.lone_px
    trials = []
    measured: list[tuple[tuple[float, float], Block]] = []
    """Where each block truly landed, and the block as vision measured it."""

    def measurement(xy: tuple[float, float], cell: Cell, level: int) -> Block:
        near = [m for t, m in measured if np.hypot(t[0] - xy[0], t[1] - xy[1]) < KNOCKED_M]
        return (
            Block(near[-1].x_m, near[-1].y_m, level, near[-1].yaw_deg)
            if near
            else Block(*layout.cell_centre_m(cell), level)
        )

    for scene in scenes:
        region, pose, heights = scene.region, scene.pose, scene.heights
        believed = [measurement(xy, cell, level) for xy, cell, level in scene.blocks]
        changed = region is not None and region.area_px >= limits.min_block * lone_px
        counted = scene.counts[1] > scene.counts[0]
        cells: dict[str, Cell | None] = {}
        trial = Trial(
            scene.kind, scene.truth_cell, scene.truth_level, changed or counted, cells, changed, counted
        )
        trial.tipped = scene.truth_tilt_deg > TIPPED_DEG
        trial.disturbed = region is not None and region.area_px > DISTURBED_FROM * lone_px
        trials.append(trial)
        if not changed or region is None:
            continue
        points = {
            "homography": by_homography(pose.image_to_pad, region.centroid_px),
            "interpolated": by_interpolation(pose.tag_px, layout, region.centroid_px),
        }
        for name, point in points.items():
            if point is None:
                continue
            cells[name] = layout.cell_at(*point)
            lifted = height_corrected(point, camera.centre_m, HEIGHT_AT * layout.block_m)
            cells[f"{name}+height"] = layout.cell_at(*lifted)
        assert points["homography"] is not None
        near = height_corrected(points["homography"], camera.centre_m, HEIGHT_AT * layout.block_m)
        before = decode_jpeg(scene.before_jpeg)
        assert before is not None

        # One view, then the same with the oblique camera's.
        classified = partial(
            classify,
            region,
            before,
            camera,
            layout,
            believed,
            points["homography"],
            lone_px,
            limits.stack_small,
        )
        classified_at = time.perf_counter()
        model = classified()
        trial.classify_s, trial.find_s = time.perf_counter() - classified_at, scene.find_s
        if scene.truth_xy is not None and model.block is not None:
            measured.append((scene.truth_xy, model.block))
        cells["model"] = model.cell
        trial.level_model = model.level
        both = classified([other_view(setup, scene)])
        cells["model+oblique"] = both.cell
        trial.level_two_views = both.level
        paper = paper_level(
            near, region.area_px, lone_px, heights, layout, limits.paper_distance, limits.paper_area
        )
        trial.cell_paper, trial.level_paper = paper.cell, paper.level
    return trials


def other_view(setup: Setup, scene: Scene) -> OtherView:
    """The oblique camera's view of a scene's drop-off."""
    before, after = (decode_jpeg(jpeg) for jpeg in scene.oblique_jpegs)
    assert before is not None and after is not None
    changed = np.zeros(before.shape[:2], bool)
    for region in changed_regions(before, after, setup.oblique_roi):
        changed |= region.mask
    return OtherView(setup.oblique, before, changed)


def judge_runs(runs: list[tuple[Setup, list[Scene]]], limits: Thresholds) -> list[Trial]:
    """Every run's trials, each run (one seed's scenes) judged on its own."""
    return [trial for setup, scenes in runs for trial in judge(setup, scenes, limits)]


def sweep(runs: list[tuple[Setup, list[Scene]]]) -> dict[str, float]:
    """The thresholds that score best on these scenes, each chosen with the others at their
    defaults: what the constants in actors/vision/state.py were set from."""
    grids = {
        "min_block": [0.01, 0.02, 0.03, 0.05, 0.1, 0.2],
        "stack_small": [0.3, 0.4, 0.5, 0.6, 0.7, 0.8],
        "paper_distance": [0.25, 0.5, 0.75, 1.0],
        "paper_area": [0.4, 0.5, 0.6, 0.7, 0.8, 0.9],
    }
    objective = {
        "min_block": lambda r: sum(r["dropoff"]["difference_alone"].values()),
        "stack_small": lambda r: r["stacked_vs_behind"]["model"] + r["cell_accuracy"]["model"],
        "paper_distance": lambda r: r["stacked_vs_behind"]["paper_rule"],
        "paper_area": lambda r: r["stacked_vs_behind"]["paper_rule"],
    }
    chosen = {}
    for name, values in grids.items():
        scored = [
            (objective[name](score(judge_runs(runs, replace(Thresholds(), **{name: v})))), v) for v in values
        ]
        chosen[name] = max(scored)[1]
        print(f"  {name}: " + ", ".join(f"{v}: {s:.4f}" for s, v in scored), flush=True)
    return chosen


def score(trials: list[Trial]) -> dict[str, object]:
    placed = [t for t in trials if t.kind != "nothing" and t.truth_cell is not None]
    nothing = [t for t in trials if t.kind == "nothing"]
    methods = sorted({name for t in placed for name in t.cells})
    cell_accuracy = {
        name: sum(t.cells.get(name) == t.truth_cell for t in placed) / len(placed) for name in methods
    }
    near = [t for t in placed if t.kind in ("behind", "stacked")]
    flat = [t for t in near if not t.tipped]
    timed = [t for t in placed if t.classify_s] or placed
    spent, finds = [t.classify_s for t in timed], [t.find_s for t in timed]

    def right(t: Trial, cell: Cell | None, level: int) -> bool:
        return cell == t.truth_cell and level == t.truth_level

    def stacked(t: Trial, level: int) -> bool:
        """Whether the trial was found, and called stacked or not as it truly is."""
        return t.changed and (level > 0) == (t.truth_level > 0)

    def precision_recall(said: str) -> dict[str, float]:
        hits = sum(getattr(t, said) for t in placed)
        false = sum(getattr(t, said) for t in nothing)
        return {"precision": round(hits / max(hits + false, 1), 4), "recall": round(hits / len(placed), 4)}

    judged = [t for t in placed if not t.tipped and not t.disturbed]
    return {
        "trials": len(trials),
        "placed_on_grid": len(placed),
        "stacked_in_truth": sum(t.truth_level > 0 for t in placed),
        "cell_accuracy": {k: round(v, 4) for k, v in cell_accuracy.items()},
        "resting_flat_undisturbed": {
            "trials": len(judged),
            "tipped": sum(t.tipped for t in placed),
            "disturbed": sum(t.disturbed for t in placed),
            **{
                name: round(sum(t.cells.get(name) == t.truth_cell for t in judged) / max(len(judged), 1), 4)
                for name in ("model", "model+oblique")
            },
        },
        "stacked_vs_behind": {
            "trials": len(near),
            "paper_rule": round(
                sum(right(t, t.cell_paper, t.level_paper) for t in near) / max(len(near), 1), 4
            ),
            "model": round(
                sum(right(t, t.cells.get("model"), t.level_model) for t in near) / max(len(near), 1), 4
            ),
            "model+oblique": round(
                sum(right(t, t.cells.get("model+oblique"), t.level_two_views) for t in near)
                / max(len(near), 1),
                4,
            ),
            "decision_model": round(sum(stacked(t, t.level_model) for t in near) / max(len(near), 1), 4),
            "decision_model+oblique": round(
                sum(stacked(t, t.level_two_views) for t in near) / max(len(near), 1), 4
            ),
            "decision_paper_rule": round(sum(stacked(t, t.level_paper) for t in near) / max(len(near), 1), 4),
            "tipped": len(near) - len(flat),
            "model_resting_flat": round(
                sum(right(t, t.cells.get("model"), t.level_model) for t in flat) / max(len(flat), 1), 4
            ),
        },
        "classify_ms": {
            "mean": round(1000 * float(np.mean(spent)), 1),
            "p95": round(1000 * float(np.percentile(spent, 95)), 1),
            "vs_finding_the_tags": round(float(np.mean(spent)) / max(float(np.mean(finds)), 1e-9), 2),
        },
        "dropoff": {
            "empty_trials": len(nothing),
            "count_or_difference": precision_recall("found"),
            "count_alone": precision_recall("counted"),
            "difference_alone": precision_recall("changed"),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--placements", type=int, default=550)
    parser.add_argument("--seed", type=int, nargs="+", default=[1], help="one run of scenes for each")
    parser.add_argument("--sweep", action="store_true", help="choose the thresholds on these scenes")
    args = parser.parse_args()
    started = time.monotonic()
    runs = [render_scenes(args.placements, seed) for seed in args.seed]
    if args.sweep:
        print("thresholds chosen:", sweep(runs))
    result = score(judge_runs(runs, Thresholds()))
    result["seconds"] = round(time.monotonic() - started, 1)
    for name, value in result["cell_accuracy"].items():  # type: ignore[attr-defined]
        print(f"cell accuracy {name:<22} {value:.4f}")
    print("stacked vs behind", result["stacked_vs_behind"])
    print("cell, resting flat and undisturbed", result["resting_flat_undisturbed"])
    print("drop-off", result["dropoff"])
    print("classify per drop-off (ms)", result["classify_ms"])
    print(json.dumps(result))


if __name__ == "__main__":
    main()
