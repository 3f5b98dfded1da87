"""The actors' logic on the in-memory bus (tests/fakes.py): the build loop and its replans, the
drone's flight, coordsync, the Foxglove views, the recorder's key filters and the supervisor's
restart rule. Each test runs in milliseconds and names the part that broke."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from llmdrone.actors.coordsync import CoordSync, cell_to_world
from llmdrone.actors.drone import CRUISE_Z_M, Drone
from llmdrone.actors.planner.backends import OfflineBackend
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.loop import Build, Observations
from llmdrone.deployment import ActorSpec
from llmdrone.recorder.actor import KeyFilter
from llmdrone.recorder.foxglove import FoxgloveViews
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout
from llmdrone.supervisor import Supervisor, _Child
from tests.fakes import FakeBus, FakeDroneLink, FakeNetwork

Lands = Callable[[int, m.Cell], m.Cell | None]
"""Where the block of an action that was meant for a cell lands (None: vision sees nothing)."""


def exact(action: int, cell: m.Cell) -> m.Cell | None:
    return cell


def world(network: FakeNetwork, lands: Lands, ok: bool = True) -> list[m.PlaceRequest]:
    """Coordsync, drone and vision in one: every place request lands where `lands` says."""
    bus = FakeBus("coordsync", network)
    vision = FakeBus("vision", network)
    asked: list[m.PlaceRequest] = []

    def place(request: m.PlaceRequest) -> m.PlaceResult:
        asked.append(request)
        if ok:
            cell = lands(request.action_id, request.cell)
            observed = m.Observation(
                build_id=request.build_id,
                action_id=request.action_id,
                stamp_ns=time.time_ns(),
                pad_found=True,
                cell=cell,
                changed_px=400 if cell else 0,
            )
            vision.publish(keys.VISION_OBSERVATION, observed)
        error = "" if ok else "the drone is out of blocks"
        return m.PlaceResult(build_id=request.build_id, action_id=request.action_id, ok=ok, error=error)

    bus.serve(keys.COORDSYNC_PLACE, place)
    return asked


def build(request: str, grid: int, lands: Lands = exact, ok: bool = True, existing=()):
    network = FakeNetwork()
    planner = FakeBus("planner", network)
    observations = Observations()
    planner.subscribe(keys.VISION_OBSERVATION, observations.add)
    asked = world(network, lands, ok)
    design = m.DesignRequest(build_id="b1", text=request, grid=grid)
    result = Build(planner, design, OfflineBackend(), PlannerConfig(), observations, tuple(existing)).run()
    return result, network, asked


# --- the build loop --------------------------------------------------------------------------------


def test_a_build_places_every_planned_cell_in_order():
    result, network, asked = build("a 3 by 1 rectangle", 4)
    assert result.ok and result.replans == 0 and result.iou_final == 1.0
    assert [r.cell for r in asked] == [(0, 1), (1, 1), (2, 1)]
    assert [r.action_id for r in asked] == [0, 1, 2]
    phases = [p.phase for p in network.of(keys.PLANNER_PROGRESS)]
    assert phases[0] == "planning" and phases[-1] == "done" and phases.count("placing") == 3
    assert network.of(keys.PLANNER_RESULT) == [result]


def test_a_misplaced_block_is_replanned_around():
    def second_lands_high(action: int, cell: m.Cell) -> m.Cell:
        return (cell[0], cell[1] + 1) if action == 0 else cell

    result, network, asked = build("a 3 by 1 rectangle", 4, second_lands_high)
    plans = network.of(keys.PLANNER_PLAN)
    assert [p.revision for p in plans] == [0, 1] and plans[
        1
    ].cause == "block meant for (0, 1) landed in (0, 2)"
    assert plans[1].target == [(0, 2), (1, 2), (2, 2)], "the design moves up to keep the stray block"
    assert result.ok and result.misplaced == 1 and result.replans == 1
    assert result.final_cells == result.final_target and result.iou_final == 1.0
    assert [r.cell for r in asked] == [(0, 1), (1, 2), (2, 2)]


def test_a_block_vision_never_sees_fails_the_build_clearly(monkeypatch):
    monkeypatch.setattr("llmdrone.actors.planner.loop.OBSERVATION_TIMEOUT_S", 0.01)
    result, network, _ = build("a 3 by 1 rectangle", 4, lambda a, c: None)
    assert not result.ok and result.error == "vision did not see block 1 land (0 px changed)"
    assert network.of(keys.PLANNER_PROGRESS)[-1].phase == "failed"


def test_a_failed_placement_ends_the_build_with_its_reason():
    result, _, asked = build("a 3 by 1 rectangle", 4, ok=False)
    assert not result.ok and "out of blocks" in result.error and len(asked) == 1


def test_a_request_the_planner_cannot_read_ends_with_a_result():
    result, network, asked = build("a purple dragon", 4)
    assert not result.ok and "does not understand" in result.error and asked == []
    assert result.iou_first == 0.0 and network.of(keys.PLANNER_RESULT) == [result]


def test_blocks_from_earlier_builds_are_planned_around():
    result, _, asked = build("a 3 by 1 rectangle", 4, existing=[(0, 1)])
    assert (0, 1) not in [r.cell for r in asked] and result.ok
    assert (0, 1) in result.final_cells


def test_no_coordsync_is_a_clear_failure():
    network = FakeNetwork()
    planner = FakeBus("planner", network)
    design = m.DesignRequest(build_id="b", text="row 0", grid=3)
    result = Build(planner, design, OfflineBackend(), PlannerConfig(), Observations()).run()
    assert not result.ok and "no coordsync actor is running" in result.error


# --- the drone and coordsync ----------------------------------------------------------------------


def test_the_drone_flies_pickup_then_drop_off_and_says_so():
    network = FakeNetwork()
    bus = FakeBus("drone", network)
    link = FakeDroneLink()
    layout = PadLayout(cells=4)
    target = m.DroneTarget(build_id="b", action_id=3, drop_m=(0.1, 0.2, 0.0))
    result = Drone(bus, link, layout).place(target)
    assert result.ok
    names = [c[0] for c in link.calls]
    assert names == ["goto", "goto", "grab", "goto", "goto", "goto", "release", "goto", "goto"]
    heights = [c[1][2] for c in link.calls if c[0] == "goto"]
    assert heights[0] == CRUISE_Z_M and min(heights) < 0.1, "down to the supply and the pad"
    release_at = link.calls[5][1]
    assert release_at[:2] == (0.1, 0.2), "dropped over the target"
    assert [e.phase for e in network.of(keys.DRONE_EVENT)] == ["picked", "released", "clear"]


def test_a_link_failure_is_an_error_result_not_a_crash():
    bus = FakeBus("drone")
    link = FakeDroneLink(fail_on="grab")
    result = Drone(bus, link, PadLayout(cells=4)).place(
        m.DroneTarget(build_id="b", action_id=0, drop_m=(0, 0, 0))
    )
    assert not result.ok and "grab failed" in result.error
    assert ("drone", "error", "action 0 failed: grab failed: the fake was told to fail") in bus.network.logs


def test_coordsync_sends_the_cell_centre_and_refuses_cells_off_the_pad():
    network = FakeNetwork()
    targets: list[m.DroneTarget] = []
    FakeBus("drone", network).serve(
        keys.DRONE_PLACE,
        lambda t: targets.append(t) or m.PlaceResult(build_id=t.build_id, action_id=t.action_id, ok=True),
    )
    layout = PadLayout(cells=4)
    sync = CoordSync(FakeBus("coordsync", network), layout, (1.0, 2.0, 0.5))
    assert sync.place(m.PlaceRequest(build_id="b", action_id=0, cell=(2, 3))).ok
    (target,) = targets
    x, y = layout.cell_centre_m((2, 3))
    assert target.drop_m == (1.0 + x, 2.0 + y, 0.5) == cell_to_world(layout, (2, 3), (1.0, 2.0, 0.5))
    for off in ((4, 0), (0, 4), (-1, 0)):
        refused = sync.place(m.PlaceRequest(build_id="b", action_id=1, cell=off))
        assert not refused.ok and "off the 4x4 pad" in refused.error
    assert len(targets) == 1, "nothing off the pad reaches the drone"


def test_coordsync_reports_a_missing_drone():
    sync = CoordSync(FakeBus("coordsync"), PadLayout(cells=4), (0.0, 0.0, 0.0))
    result = sync.place(m.PlaceRequest(build_id="b", action_id=0, cell=(1, 1)))
    assert not result.ok and "no drone actor is running" in result.error


# --- the recorder's views and filters -------------------------------------------------------------


def test_foxglove_views_of_each_message():
    views = FoxgloveViews(PadLayout(cells=4))
    plan = m.Plan(
        build_id="b",
        revision=0,
        title="t",
        grid=4,
        new=[(0, 0), (1, 0)],
        existing_used=[],
        occupied=[],
        reasoning="",
        cause="",
        planner="offline",
    )
    first = views.views("lab", plan, 5)
    assert [v.schema for v in first].count("foxglove.FrameTransform") == 5, "the pad and its four tags, once"
    (scene,) = [v for v in first if v.schema == "foxglove.SceneUpdate"]
    assert scene.topic == "/lab/scene/plan" and len(scene.message["entities"][0]["cubes"]) == 2
    log = m.LogMessage(stamp_ns=1, actor="sim", level="warning", text="hm")
    (view,) = views.views("lab", log, 6)
    assert view.schema == "foxglove.Log" and view.message["level"] == 3 and view.message["name"] == "sim"
    seen = [m.Observation(build_id="b", action_id=i, stamp_ns=i, pad_found=True, cell=(i, 0), changed_px=9)
            for i in range(2)]  # fmt: skip
    views.views("lab", seen[0], 7)
    (observed,) = views.views("lab", seen[1], 8)
    assert len(observed.message["entities"][0]["cubes"]) == 2, "observed blocks accumulate"
    assert views.views("lab", m.Observation(build_id="b", action_id=9, stamp_ns=9, pad_found=False, cell=None,
                                            changed_px=0), 9) == []  # fmt: skip


def test_key_filters_include_and_exclude():
    everything = KeyFilter([], [])
    assert everything("llmdrone/lab/camera/frame")
    frames_out = KeyFilter([], ["llmdrone/*/camera/**"])
    assert not frames_out("llmdrone/lab/camera/frame") and frames_out("llmdrone/lab/planner/plan")
    only_lab = KeyFilter(["llmdrone/lab/**"], ["llmdrone/lab/*/log"])
    assert only_lab("llmdrone/lab/planner/plan") and not only_lab("llmdrone/other/planner/plan")
    assert not only_lab("llmdrone/lab/sim/log")


# --- the supervisor's restart rule ----------------------------------------------------------------


class FakeProcess:
    def __init__(self, code: int | None) -> None:
        self.code = code

    def poll(self) -> int | None:
        return self.code


class Supervised(Supervisor):
    """A supervisor whose children are fake processes that exit with the codes given."""

    def __init__(self, codes: list[int | None], **kwargs) -> None:
        super().__init__([ActorSpec("vision")], listen="tcp/127.0.0.1:0", site="t", **kwargs)
        self.codes = codes
        self.said: list[str] = []

    def _spawn(self, spec: ActorSpec, restarts: int) -> _Child:
        return _Child(spec, FakeProcess(self.codes.pop(0)), time.monotonic(), restarts)  # type: ignore[arg-type]

    def report(self, text: str) -> None:
        self.said.append(text)


def test_an_actor_that_dies_is_restarted_up_to_the_limit():
    sup = Supervised([1, 1, 1, None], max_restarts=2)
    sup.children["vision"] = sup._spawn(ActorSpec("vision"), 0)
    for _ in range(3):
        sup.poll()
    assert sup.said == [
        "vision exited with code 1; restarting (1/2)",
        "vision exited with code 1; restarting (2/2)",
        "vision exited with code 1; gave up after 2 restarts",
    ]
    assert sup.failed == ["vision"] and "vision" not in sup.children


def test_an_actor_that_ran_long_gets_its_restarts_back(monkeypatch):
    sup = Supervised([1, 1, 1, None], max_restarts=1)
    sup.children["vision"] = sup._spawn(ActorSpec("vision"), 0)
    sup.poll()
    child = sup.children["vision"]
    child.started -= 3600  # it has run for an hour since
    child.process = FakeProcess(1)
    sup.poll()
    assert sup.said[-1] == "vision exited with code 1; restarting (1/1)" and sup.failed == []


@pytest.mark.parametrize("code", [0, -9])
def test_any_exit_counts_as_a_death(code):
    sup = Supervised([code, None], max_restarts=3)
    sup.children["vision"] = sup._spawn(ActorSpec("vision"), 0)
    sup.poll()
    assert sup.said == [f"vision exited with code {code}; restarting (1/3)"]


# --- the planner's front door ---------------------------------------------------------------------


def front_door(pad: int = 6):
    from llmdrone.actors.planner.actor import PlannerActor

    network = FakeNetwork()
    planner = PlannerActor(FakeBus("planner", network), PlannerConfig(), pad)
    return planner, network


def test_a_build_without_a_grid_gets_the_whole_pad():
    planner, _ = front_door(pad=6)
    accepted = planner.accept(m.DesignRequest(build_id="b", text="row 0", grid=0))
    assert accepted.ok and accepted.grid == 6


def test_a_grid_larger_than_the_pad_is_refused():
    planner, _ = front_door(pad=6)
    refused = planner.accept(m.DesignRequest(build_id="b", text="row 0", grid=10))
    assert not refused.ok and "this system's pad is 6x6" in refused.error


def test_a_huge_request_is_refused_without_being_echoed():
    planner, network = front_door()
    text = "a heart " * 1250
    refused = planner.accept(m.DesignRequest(build_id="b", text=text, grid=4))
    assert not refused.ok and "10000 characters; at most 2000" in refused.error
    assert all(len(line) < 400 for _, _, line in network.logs)
