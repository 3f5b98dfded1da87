"""Coordsync's two methods on the fake bus: a hardcoded pad turned about z, and the pose vision
publishes (apriltag), refused until one arrives."""

from __future__ import annotations

import argparse
from typing import Literal

import numpy as np
import pytest

from llmdrone.actors import coordsync as cs
from llmdrone.actors.coordsync import CoordSync, cell_to_world_by_pose
from llmdrone.actors.vision import tags as T
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout, PadPlacement
from tests.fakes import FakeBus, FakeNetwork

LAYOUT = PadLayout(cells=4)


def drone(network: FakeNetwork) -> list[m.DroneTarget]:
    targets: list[m.DroneTarget] = []

    def fly(target: m.DroneTarget) -> m.PlaceResult:
        targets.append(target)
        return m.PlaceResult(build_id=target.build_id, action_id=target.action_id, ok=True)

    FakeBus("drone", network).serve(keys.DRONE_PLACE, fly)
    return targets


def test_a_hardcoded_pad_turned_a_quarter():
    # Turned 90 degrees anticlockwise: the pad's x runs along the world's y, its y against the world's x.
    x, y = LAYOUT.cell_centre_m((2, 1))
    assert PadPlacement(1.0, 2.0, 90.0, 0.1).cell_point(LAYOUT, (2, 1)) == pytest.approx(
        (1.0 - y, 2.0 + x, 0.1)
    )
    assert PadPlacement(1.0, 2.0, 0.0, 0.1).cell_point(LAYOUT, (2, 1)) == pytest.approx(
        (1.0 + x, 2.0 + y, 0.1)
    )


def test_a_pose_maps_cells_with_its_full_rotation_and_height():
    rng = np.random.default_rng(3)
    for _ in range(20):
        world_pad = T.se3(T.quat_to_matrix(rng.normal(size=4)), rng.normal(size=3))
        x, y = LAYOUT.cell_centre_m((3, 2))
        expected = T.apply(world_pad, [x, y, 0.0])
        assert cell_to_world_by_pose(LAYOUT, (3, 2), T.to_pose(world_pad)) == pytest.approx(tuple(expected))
    # A pose that only turns about z agrees with the hardcoded method.
    pose = T.to_pose(T.se3(T.rot_z(20), (0.03, 0.01, 0.002)))
    assert cell_to_world_by_pose(LAYOUT, (1, 3), pose) == pytest.approx(
        PadPlacement(0.03, 0.01, 20.0, 0.002).cell_point(LAYOUT, (1, 3))
    )


def test_hardcoded_coordsync_sends_the_turned_cell():
    network = FakeNetwork()
    targets = drone(network)
    sync = CoordSync(FakeBus("coordsync", network), LAYOUT, PadPlacement(0.1, 0.0, 30.0))
    sync.start()
    assert sync.place(m.PlaceRequest(build_id="b", action_id=0, cell=(2, 3))).ok
    assert targets[0].drop_m == pytest.approx(PadPlacement(0.1, 0.0, 30.0).cell_point(LAYOUT, (2, 3)))
    assert targets[0].drop_yaw_deg == 30.0, "the drone turns its block square to the cell"


def pad_pose(world_pad: np.ndarray, method: Literal["apriltag", "hardcoded"] = "apriltag") -> m.PadPose:
    return m.PadPose(
        stamp_ns=1, camera="cam", method=method, pad_to_world=T.to_pose(world_pad), tags_seen=[0, 1, 2, 3, 4]
    )


def test_apriltag_coordsync_refuses_until_vision_gives_a_pose_then_follows_the_latest():
    network = FakeNetwork()
    targets = drone(network)
    sync = CoordSync(FakeBus("coordsync", network), LAYOUT, sync="apriltag")
    sync.start()
    refused = sync.place(m.PlaceRequest(build_id="b", action_id=0, cell=(1, 1)))
    assert not refused.ok and refused.error.startswith("no pad pose from vision yet: ")
    assert targets == [] and any("no pad pose from vision yet" in text for _, _, text in network.logs)

    vision = FakeBus("vision", network)
    vision.publish(keys.VISION_PAD, pad_pose(T.se3(T.rot_z(5), (1.0, 1.0, 1.0)), method="hardcoded"))
    assert not sync.place(m.PlaceRequest(build_id="b", action_id=1, cell=(1, 1))).ok, "not an AprilTag pose"

    first = T.se3(T.rot_z(20), (0.03, -0.01, 0.004))
    vision.publish(keys.VISION_PAD, pad_pose(first))
    assert sync.place(m.PlaceRequest(build_id="b", action_id=2, cell=(1, 2))).ok
    x, y = LAYOUT.cell_centre_m((1, 2))
    assert targets[-1].drop_m == pytest.approx(tuple(T.apply(first, [x, y, 0.0])))
    assert targets[-1].drop_m[2] == pytest.approx(0.004 + 0.0, abs=1e-12), "the pad's height"
    assert targets[-1].drop_yaw_deg == pytest.approx(20.0), "the pose's turn about z"

    below = T.se3(T.rot_z(3), (0.0, 0.0, -0.0004))
    vision.publish(keys.VISION_PAD, pad_pose(below))
    assert sync.place(m.PlaceRequest(build_id="b", action_id=4, cell=(1, 2))).ok
    assert targets[-1].drop_m[2] == 0.0, "a pad found a hair under the floor lies on it"

    second = T.se3(T.rot_z(-10), (0.0, 0.02, 0.0))
    vision.publish(keys.VISION_PAD, pad_pose(second))
    assert sync.place(m.PlaceRequest(build_id="b", action_id=3, cell=(1, 2))).ok
    assert targets[-1].drop_m == pytest.approx(tuple(T.apply(second, [x, y, 0.0])))
    assert targets[-1].drop_yaw_deg == pytest.approx(-10.0)
    assert next(text for _, level, text in network.logs if level == "info").startswith("pad pose from vision")


def test_coordsync_options():
    parser = argparse.ArgumentParser()
    cs.add_arguments(parser)
    args = parser.parse_args([])
    assert (args.sync, cs.hardcoded_placement(args)) == ("hardcoded", (PadPlacement(), ""))
    args = parser.parse_args(["--sync", "apriltag", "--pad-pose", "1,2,12.5"])
    assert (args.sync, cs.hardcoded_placement(args)) == ("apriltag", (PadPlacement(1.0, 2.0, 12.5), ""))
    on_a_table = parser.parse_args(["--pad-pose", "1,2,0.7,12.5"])
    assert cs.hardcoded_placement(on_a_table)[0] == PadPlacement(1.0, 2.0, 12.5, 0.7)
    for wrong in (["--sync", "guess"], ["--pad-pose", "1,2"], ["--pad-pose", "1,2,north"]):
        with pytest.raises(SystemExit):
            parser.parse_args(wrong)


def test_the_old_spelling_of_the_pad_pose_works_for_one_release_and_says_what_replaces_it():
    parser = argparse.ArgumentParser()
    cs.add_arguments(parser)
    placement, warning = cs.hardcoded_placement(
        parser.parse_args(["--pad-yaw", "12.5", "--pad-origin", "1,2,3"])
    )
    assert placement == PadPlacement(1.0, 2.0, 12.5, 3.0)
    assert "give --pad-pose 1,2,3,12.5 instead" in warning
    with pytest.raises(SystemExit, match="without --pad-origin or --pad-yaw"):
        cs.hardcoded_placement(parser.parse_args(["--pad-pose", "1,2,3", "--pad-yaw", "4"]))
