"""Coordinate sync end to end: the sim's pad moved and turned in the world, vision finding it by
the AprilTag method over real Zenoh on loopback, and a build flown through coordsync's
--sync apriltag onto the moved pad. Each actor is its own process, as `llmdrone actor` runs it."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from llmdrone.actors.vision import tags as T
from llmdrone.client import follow_build
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import ROUTE_TIMEOUT_S, actor, free_udp_port, wait_until
from tests.test_drone_faults import Processes

pytestmark = pytest.mark.integration

GRID = "6"
PAD_POSE = (0.03, 0.0, 20.0)
"""Moved 3 cm along x and turned 20 degrees: the pad's bottom-left grid corner and its turn."""
ORIGIN_TAG_M = (0.26, 0.03, 0.0)
"""Clear of the turned pad, in the sim camera's view."""


def pad_file(folder: Path) -> str:
    path = folder / "pad.toml"
    x, y, z = ORIGIN_TAG_M
    path.write_text(f"cells = {GRID}\norigin_tag_m = [{x}, {y}, {z}]\n")
    return str(path)


def true_pad() -> np.ndarray:
    x, y, yaw = PAD_POSE
    return T.se3(T.rot_z(yaw), (x, y, 0.0))


def start_sim_and_vision(p: Processes, pad: str, port: int) -> None:
    common = ("--grid", GRID, "--pad", pad)
    pose = ",".join(str(v) for v in PAD_POSE)
    p.start(
        "sim",
        *common,
        "--pad-pose",
        pose,
        "--fps",
        "5",
        "--noise",
        "2",
        "--crtp-port",
        str(port),
        "--speed",
        "2",
    )
    p.start("vision", *common, "--sync", "apriltag", "--detector", "classical")


def wait_for_poses(router: str, site: str, count: int, timeout_s: float = 60) -> list[m.PadPose]:
    poses: list[m.PadPose] = []
    with actor("probe", router, site) as probe:
        probe.subscribe(keys.VISION_PAD, poses.append)
        wait_until(lambda: len(poses) >= count, timeout_s)
    return poses


@pytest.mark.timeout(120)
def test_vision_finds_a_moved_and_turned_pad_within_2_mm_and_1_degree(router, site, tmp_path):
    p = Processes(router, site, tmp_path / "logs")
    try:
        start_sim_and_vision(p, pad_file(tmp_path), free_udp_port())
        poses = wait_for_poses(router, site, 3)
    finally:
        p.stop()
    assert len(poses) >= 3, f"vision published {len(poses)} pad poses:\n{p.log('vision')}"
    for pose in poses:
        assert pose.method == "apriltag" and pose.tags_seen == [0, 1, 2, 3, 4] and pose.camera == "sim"
        moved_m, turned_deg = T.difference(T.from_pose(pose.pad_to_world), true_pad())
        assert moved_m < 0.002 and turned_deg < 1.0, f"{moved_m * 1000:.2f} mm, {turned_deg:.2f} degrees off"
        assert pose.reprojection_px < 1.0
    assert "the camera moved" not in p.log("vision")


@pytest.mark.timeout(240)
def test_a_build_on_the_moved_pad_through_apriltag_sync_lands_in_the_right_cells(router, site, tmp_path):
    pad = pad_file(tmp_path)
    port = free_udp_port()
    p = Processes(router, site, tmp_path / "logs")
    truth: list[m.SimTruth] = []
    try:
        start_sim_and_vision(p, pad, port)
        common = ("--grid", GRID, "--pad", pad)
        p.start("coordsync", *common, "--sync", "apriltag")
        p.start("planner", *common)
        p.start("drone", *common, "--uri", f"udp://127.0.0.1:{port}", "--profile", "fast")
        with actor("cli", router, site) as cli:
            assert cli.wait_for(["sim", "vision", "planner", "coordsync", "drone"], 60) == []
            cli.subscribe(keys.SIM_TRUTH, truth.append)
            assert wait_for_poses(router, site, 1), "vision publishes the pad's pose"
            result = follow_build(cli, "a 3 by 1 rectangle", int(GRID), out=io.StringIO(), timeout_s=180)
            # the sim's truth of the last drop-off comes after it on another key
            wait_until(lambda: truth and truth[-1].blocks_on_pad == result.final_cells, ROUTE_TIMEOUT_S)
    finally:
        p.stop()
    assert result.ok, f"{result.error}\n{p.log('coordsync')}"
    assert result.misplaced == 0 and result.final_cells == result.final_target
    assert "is blocked" not in p.log("planner"), "the drone turns its blocks square to the turned pad"
    assert truth[-1].blocks_on_pad == result.final_cells, "the sim's truth, in the moved pad's cells"
    assert "pad pose from vision" in p.log("coordsync")
