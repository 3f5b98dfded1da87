"""Coordinate sync against the sim's truth: how far the pad's pose in the world, found by the
AprilTag method from one frame, is from where the sim put it.

The pad lies at a random pose for each render: its centre shifted by up to --shift, the pad turned
about it by up to --turn. The camera adds sensor noise. Two cameras look: the sim's own
(SimCamera.over, about 0.4 m above the pad) and one 1 m from the pad's centre. Both ways of finding
the origin tag's pose are measured: in the pad's plane (vision's default) and from its own 4
corners alone. The raw AprilTag detection time of a 1280x720 frame is measured in the same run,
on one thread.

Errors are of single frames; the vision actor averages its syncs while the camera is still, which
lowers them further. Targets: 2 mm and 1 degree at 1 m.

    python bench/vision_sync.py [--renders 40] [--noise 3]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import cv2
import numpy as np

from llmdrone.actors.vision import tags as T
from llmdrone.actors.vision.sync import OriginTag, TagSync
from llmdrone.schemas.pad import PadLayout, PadPlacement
from llmdrone.sim.camera import SimCamera
from llmdrone.sim.engine import scene_boxes
from llmdrone.sim.render import Renderer, RenderOptions
from llmdrone.sim.world import World

TARGET_MM, TARGET_DEG = 2.0, 1.0
WIDTH, HEIGHT = 1280, 720


def cameras(layout: PadLayout) -> dict[str, SimCamera]:
    centre = layout.size_m / 2
    tilt = math.radians(20)
    one_metre = SimCamera(
        WIDTH,
        HEIGHT,
        (centre + 0.06, centre - math.sin(tilt), math.cos(tilt)),
        (centre + 0.06, centre, 0.0),
    )
    return {"sim camera": SimCamera.over(layout, WIDTH, HEIGHT), "1 m": one_metre}


def distance_m(camera: SimCamera, layout: PadLayout) -> float:
    centre = np.array([layout.size_m / 2, layout.size_m / 2, 0.0])
    return float(np.linalg.norm(np.asarray(camera.eye_m) - centre))


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--renders", type=int, default=40, help="pad poses per camera (default 40)")
    parser.add_argument("--noise", type=float, default=3.0, help="sensor noise, grey levels (default 3)")
    parser.add_argument(
        "--shift", type=float, default=0.01, help="largest shift of the pad, metres (default 0.01)"
    )
    parser.add_argument(
        "--turn", type=float, default=12.0, help="largest turn of the pad, degrees (default 12)"
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    # The origin tag sits clear of the pad at any of these poses, in both cameras' views.
    layout = PadLayout(origin_tag_m=(0.36, 0.03, 0.0))
    world = World(layout)
    boxes = scene_boxes(world)  # the supply and the drone at home: they stay put in the world
    world.close()
    rng = np.random.default_rng(args.seed)
    origin = OriginTag.of(layout)
    detector = T.TagDetector(threads=1)
    syncs = {plane: TagSync(layout, origin, detector, plane) for plane in ("pad", "own")}
    errors: dict[tuple[str, str], list[tuple[float, float]]] = {}
    failures: dict[str, list[str]] = {}
    detect_ms: list[float] = []
    views = cameras(layout)
    centre = np.array([layout.size_m / 2, layout.size_m / 2, 0.0])
    for i in range(args.renders):
        # Turned about its own centre, so that its corner tags stay clear of the supply.
        shift = np.array([*rng.uniform(-args.shift, args.shift, 2), 0.0])
        yaw = float(rng.uniform(-args.turn, args.turn))
        corner = centre + shift - T.rot_z(yaw) @ centre
        pose = PadPlacement(float(corner[0]), float(corner[1]), yaw)
        truth = T.se3(T.rot_z(yaw), corner)
        for name, camera in views.items():
            renderer = Renderer(
                layout,
                camera,
                RenderOptions(noise_sigma=args.noise, seed=args.seed * 1000 + i),
                pad_pose=pose,
            )
            gray = cv2.cvtColor(renderer.render(boxes), cv2.COLOR_RGB2GRAY)
            start = time.perf_counter()
            detector.detect(gray)
            detect_ms.append((time.perf_counter() - start) * 1000)
            info = camera.info(0, name)
            for plane, sync in syncs.items():
                found = sync.estimate(gray, info)
                if isinstance(found, str):
                    failures.setdefault(f"{name}, {plane}", []).append(found)
                    continue
                moved_m, turned_deg = T.difference(found.world_pad, truth)
                errors.setdefault((name, plane), []).append((moved_m * 1000, turned_deg))

    print(
        f"{args.renders} pad poses (shift up to {args.shift * 1000:.0f} mm, turn up to {args.turn:g} deg), ",
        end="",
    )
    print(f"noise {args.noise:g} grey levels, {WIDTH}x{HEIGHT}, single frames")
    print(
        f"{'camera':<11} {'distance':>8} {'origin tag':<11} {'mm mean':>8} {'mm p95':>7} {'mm max':>7}",
        end="",
    )
    print(f" {'deg mean':>8} {'deg p95':>7} {'deg max':>7} {'found':>6}")
    summary: dict[str, object] = {}
    for (name, plane), values in errors.items():
        mm, deg = [v[0] for v in values], [v[1] for v in values]
        d = distance_m(views[name], layout)
        how = "in plane" if plane == "pad" else "own pose"
        print(
            f"{name:<11} {d:>7.2f}m {how:<11} {statistics.mean(mm):8.2f} {percentile(mm, 95):7.2f} "
            f"{max(mm):7.2f} {statistics.mean(deg):8.3f} {percentile(deg, 95):7.3f} {max(deg):7.3f} "
            f"{len(values):>3}/{args.renders}"
        )
        key = f"{'sim' if name == 'sim camera' else '1m'}_{plane}"
        summary[key] = {
            "distance_m": round(d, 3),
            "mm_mean": round(statistics.mean(mm), 3),
            "mm_p95": round(percentile(mm, 95), 3),
            "mm_max": round(max(mm), 3),
            "deg_mean": round(statistics.mean(deg), 4),
            "deg_p95": round(percentile(deg, 95), 4),
            "deg_max": round(max(deg), 4),
            "found": len(values),
        }
    clean_ms = []
    for camera in views.values():
        gray = cv2.cvtColor(Renderer(layout, camera).render(boxes), cv2.COLOR_RGB2GRAY)
        for _ in range(5):
            start = time.perf_counter()
            detector.detect(gray)
            clean_ms.append((time.perf_counter() - start) * 1000)
    median_ms, clean_median_ms = statistics.median(detect_ms), statistics.median(clean_ms)
    print(
        f"AprilTag detection, {WIDTH}x{HEIGHT}, one thread: median {median_ms:.1f} ms a frame with noise, "
        f"{clean_median_ms:.1f} ms without"
    )
    one_m = summary.get("1m_pad", {})
    ok = (
        isinstance(one_m, dict)
        and one_m.get("mm_max", 99) <= TARGET_MM
        and one_m.get("deg_max", 99) <= TARGET_DEG
    )
    verdict = "met" if ok else "NOT met"
    print(f"target at 1 m (in plane, worst frame): {TARGET_MM} mm and {TARGET_DEG} deg: {verdict}")
    print(
        json.dumps(
            {
                "bench": "vision_sync",
                "renders": args.renders,
                "noise": args.noise,
                **summary,
                "detect_ms_median": round(median_ms, 2),
                "detect_ms_clean_median": round(clean_median_ms, 2),
                "failures": failures,
                "target_met": ok,
            }
        )
    )


if __name__ == "__main__":
    main()
