"""The actors' logic on the in-memory bus (tests/fakes.py): the build loop and its replans, the
drone's flight, coordsync, the Foxglove views, the recorder's key filters and the supervisor's
restart rule. Each test runs in milliseconds and names the part that broke."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence

import msgspec
import pytest

from llmdrone.actors.coordsync import CoordSync
from llmdrone.actors.planner import loop
from llmdrone.actors.planner.backends import OfflineBackend, PlannerBackend
from llmdrone.actors.planner.config import AnthropicSettings, PlannerConfig
from llmdrone.actors.planner.loop import Build, Observations
from llmdrone.client import summarise
from llmdrone.deployment import ActorSpec
from llmdrone.recorder.actor import KeyFilter
from llmdrone.recorder.foxglove import FoxgloveViews
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout, PadPlacement
from llmdrone.supervisor import Supervisor, _Child
from tests.fakes import FakeBus, FakeNetwork, judged_scene
from tests.foxglove_client import decode_view

REFUSALS = {
    m.Failure.BATTERY: "the battery is low (3.15 V): the drone stays on the ground; put in a fresh one",
    m.Failure.SUPPLY: "the supply is empty: all 15 pickup slots are used; refill it",
    m.Failure.LINK_LOST: "the radio dropped for a moment",
    m.Failure.NOT_SETTLED: "a gust over the cell",
    m.Failure.FLIGHT_FAULT: "no answer on drone/place: the drone actor went away; the link to the vehicle",
}
"""What the drone says with each failure: the last two have each other's words, as the planner
once matched them."""
Lands = Callable[[int, m.Cell], m.Cell | None]
"""Where the block of an action that was meant for a cell lands (None: vision sees nothing)."""


def exact(action: int, cell: m.Cell) -> m.Cell | None:
    return cell


def world(
    network: FakeNetwork,
    lands: Lands,
    ok: bool = True,
    stacks: Callable[[int], int] = lambda action: 0,
    picks: Callable[[int], bool] = lambda action: True,
    existing: Sequence[m.Cell] = (),
    pad: Counter[m.Cell] | None = None,
    in_the_way: Sequence[m.Cell] = (),
    refusals: tuple[m.Failure, int] = (m.Failure.NONE, 0),
    unseen_drop_offs: Sequence[int] = (),
    disturbing_drop_offs: Sequence[int] = (),
) -> list[m.PlaceRequest]:
    """Coordsync, drone and vision in one: every place request lands where `lands` says, at the
    level `stacks` says; vision sees its block leave the supply unless `picks` says not, and
    judges the whole pad by where the blocks are (pad, when given, is that pad). A block for a
    cell of in_the_way meets something there, and goes to the tray. With
    refusals (kind, n) the drone refuses the first n requests with that failure kind and its
    words in REFUSALS: waiting for the operator, for a fresh battery or a refilled supply, or a
    flight that failed. The drop-offs of unseen_drop_offs (action ids) land, but
    vision's observation of them finds nothing, as when the camera was re-synced meanwhile; those
    of disturbing_drop_offs change half as much again as their block's image."""
    bus = FakeBus("coordsync", network)
    vision = FakeBus("vision", network)
    FakeBus("drone", network)
    asked: list[m.PlaceRequest] = []
    blocks = Counter(existing) if pad is None else pad
    vision.serve(keys.VISION_SCENE, lambda request: judged_scene(blocks, request))

    def place(request: m.PlaceRequest) -> m.PlaceResult:
        asked.append(request)

        def refused(error: str, failure: m.Failure) -> m.PlaceResult:
            return m.PlaceResult(
                build_id=request.build_id, action_id=request.action_id, ok=False, error=error, failure=failure
            )

        waiting, answers = refusals
        if len(asked) <= answers:
            return refused(REFUSALS[waiting], waiting)
        if request.cell in in_the_way:
            return refused(
                "the block is still under the drone after 2 drop-offs: left it in the tray",
                m.Failure.IN_THE_WAY,
            )
        if ok:
            picked = picks(request.action_id)
            vision.publish(
                keys.VISION_PICKUP,
                m.PickupObservation(
                    build_id=request.build_id,
                    action_id=request.action_id,
                    stamp_ns=time.time_ns(),
                    picked=picked,
                ),
            )
            cell = lands(request.action_id, request.cell)
            if cell is not None:
                blocks[cell] += 1
            seen = cell if request.action_id not in unseen_drop_offs else None
            observed = m.Observation(
                build_id=request.build_id,
                action_id=request.action_id,
                stamp_ns=time.time_ns(),
                pad_found=True,
                cell=seen,
                changed_px=(600 if request.action_id in disturbing_drop_offs else 400) if seen else 0,
                level=stacks(request.action_id),
                reason="" if seen else "nothing changed",
                block_px=400 if seen else 0,
                disturbed=request.action_id in disturbing_drop_offs,
            )
            vision.publish(keys.VISION_OBSERVATION, observed)
        error = "" if ok else "the drone is out of blocks"
        return m.PlaceResult(build_id=request.build_id, action_id=request.action_id, ok=ok, error=error)

    bus.serve(keys.COORDSYNC_PLACE, place)
    return asked


def build(
    request: str,
    grid: int,
    lands: Lands = exact,
    ok: bool = True,
    existing=(),
    replanning: bool = True,
    backend: PlannerBackend | None = None,
    **world_options,
):
    network = FakeNetwork()
    planner = FakeBus("planner", network)
    observations = Observations()
    planner.subscribe([keys.VISION_OBSERVATION, keys.VISION_PICKUP], observations.add)
    asked = world(network, lands, ok, existing=existing, **world_options)
    design = m.DesignRequest(build_id="b1", text=request, grid=grid, replanning=replanning)
    backend = backend or OfflineBackend()
    result = Build(planner, design, backend, PlannerConfig(), observations, tuple(existing)).run()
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


def first_lands_high(action: int, cell: m.Cell) -> m.Cell:
    return (cell[0], cell[1] + 1) if action == 0 else cell


def test_a_misplaced_block_is_replanned_around():
    result, network, asked = build("a 3 by 1 rectangle", 4, first_lands_high)
    plans = network.of(keys.PLANNER_PLAN)
    assert [p.revision for p in plans] == [0, 1] and plans[
        1
    ].cause == "block meant for (0, 1) landed in (0, 2)"
    assert plans[1].target == [(0, 2), (1, 2), (2, 2)], "the design moves up to keep the stray block"
    assert result.ok and result.misplaced == 1 and result.replans == 1
    assert result.final_cells == result.final_target and result.iou_final == 1.0
    assert [r.cell for r in asked] == [(0, 1), (1, 2), (2, 2)]


def test_with_replanning_off_the_first_plan_is_built_whatever_lands_where():
    result, network, asked = build("a 3 by 1 rectangle", 4, first_lands_high, replanning=False)
    assert [p.revision for p in network.of(keys.PLANNER_PLAN)] == [0], "no replan"
    assert [r.cell for r in asked] == [(0, 1), (1, 1), (2, 1)], "every cell of the first plan, in order"
    assert result.ok and result.misplaced == 1 and result.replans == 0 and not result.replanning
    assert result.final_target == result.first_target == [(0, 1), (1, 1), (2, 1)]
    assert result.final_cells == [(0, 2), (1, 1), (2, 1)] and result.iou_final == pytest.approx(2 / 4)
    texts = [p.text for p in network.of(keys.PLANNER_PROGRESS)]
    assert any("replanning is off" in t for t in texts)
    summary = summarise(result)
    assert "final IoU: 0.500" in summary and "replanning was off" in summary
    assert "replanning was off" not in summarise(build("a 3 by 1 rectangle", 4, first_lands_high)[0])


@pytest.mark.integration
def test_a_models_build_order_is_the_order_the_drone_flies(monkeypatch):
    """The paper's prompt leaves the order to the model: the build keeps it, however unusual."""
    from llmdrone.actors.planner.anthropic_backend import AnthropicBackend
    from tests.llm_server import TEST_KEY, LlmServer, plan

    monkeypatch.setenv("ANTHROPIC_API_KEY", TEST_KEY)
    order = [[2, 3], [0, 0], [3, 1], [1, 2]]
    answer = {"title": "t", "new_cells": order, "existing_cells_used": [], "reasoning": "as I like"}
    answer["recoverable"] = True
    with LlmServer([plan(answer)]) as server:
        config = PlannerConfig(prompt="paper", anthropic=AnthropicSettings(base_url=server.url))
        result, _, asked = build("four blocks, top first", 4, backend=AnthropicBackend(config))
    assert "the drone keeps to it" in server.requests[0].body["system"][0]["text"]
    assert result.ok and [list(r.cell) for r in asked] == order


def test_a_block_that_comes_to_rest_on_another_is_a_misplacement_to_replan_from():
    result, network, _ = build("a 2 by 1 rectangle", 6, stacks=lambda action: 1 if action == 0 else 0)
    assert result.replans == 1 and result.misplaced == 1
    plans = network.of(keys.PLANNER_PLAN)
    assert "on top of the block in" in plans[1].cause
    assert result.ok and set(result.final_target) <= set(result.final_cells)


def test_a_pickup_vision_saw_fail_is_flown_again_then_ends_the_build_clearly(monkeypatch):
    monkeypatch.setattr(loop, "PICKUP_WAIT_S", 0.2)
    missed_first = {
        "lands": lambda action, cell: None if action == 0 else cell,
        "picks": lambda action: action != 0,
    }
    result, network, asked = build("a 2 by 1 rectangle", 6, **missed_first)
    assert result.ok and len(asked) == 3, "the first cell was flown twice"
    assert asked[0].cell == asked[1].cell
    assert any("no block leave the supply" in text for _, _, text in network.logs)
    failed, _, asked = build(
        "a 2 by 1 rectangle", 6, lands=lambda action, cell: None, picks=lambda action: False
    )
    assert not failed.ok and "no block leave the supply in 3 tries" in failed.error and len(asked) == 3


def test_a_block_that_landed_counts_whatever_the_pickup_watch_said():
    result, _, asked = build("a 2 by 1 rectangle", 6, picks=lambda action: False)
    assert result.ok and len(asked) == 2, "a block vision saw land is not flown again"


def test_a_block_vision_never_sees_fails_the_build_clearly(monkeypatch):
    monkeypatch.setattr("llmdrone.actors.planner.loop.OBSERVATION_TIMEOUT_S", 0.01)
    result, network, _ = build("a 3 by 1 rectangle", 4, lambda a, c: None)
    assert not result.ok
    assert result.error == (
        "vision did not see block 1 land: vision found it nowhere (nothing changed), and its view"
        " of the pad shows no new block in 3 looks"
    )
    assert network.of(keys.PLANNER_PROGRESS)[-1].phase == "failed"


def test_a_block_the_drop_off_frames_missed_is_found_in_the_whole_pad():
    result, network, asked = build("a 3 by 1 rectangle", 4, unseen_drop_offs=[1])
    assert result.ok and len(asked) == 3 and result.misplaced == 0, result.error
    assert any(
        "found it nowhere (nothing changed); its view of the pad shows" in text for _, _, text in network.logs
    )


def test_a_drop_off_that_disturbed_the_pad_stops_the_build_and_says_where_to_look():
    """A block seated beside a knocked or leaning one looks from above like two seated blocks:
    the build must not go on to report such a pad done."""
    result, _, asked = build("a 3 by 1 rectangle", 4, disturbing_drop_offs=[1])
    assert not result.ok and len(asked) == 2 and result.placed == 2
    assert result.error.startswith("block 2, meant for (1, 1), changed 1.5 times a block's image"), (
        result.error
    )
    assert "Look at (1, 1) and the cells beside it" in result.error


def test_a_build_that_stops_early_names_the_cells_where_vision_sees_other_than_its_record():
    """A windy clean-clone run: a drop-off knocked a recorded block off the pad where no frame saw
    it go, and the build stopped later for another reason. Its result must still say where the
    pad differs from its record: one look at the whole pad after it stops."""
    pad: Counter[m.Cell] = Counter()

    def knocks_the_first_off(action: int, cell: m.Cell) -> m.Cell:
        if action == 1:
            del pad[(0, 1)]
        return cell

    result, _, _ = build("a 3 by 1 rectangle", 4, knocks_the_first_off, pad=pad, disturbing_drop_offs=[1])
    assert not result.ok and result.placed == 2
    assert result.final_check.startswith("after the build stopped, vision's view disagreed in one look: ")
    assert "(0, 1): the build has 1 block(s), vision sees 0" in result.final_check, result.final_check
    seated, _, _ = build("a 3 by 1 rectangle", 4, disturbing_drop_offs=[1])
    assert not seated.ok and "agreed with its 2 block(s) in 2 cell(s)" in seated.final_check, (
        seated.final_check
    )
    unread, _, _ = build("a purple dragon", 4)
    assert unread.final_check == loop.NOT_REACHED, "nothing placed, nothing to look at"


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


def test_a_build_pauses_while_an_actor_it_needs_is_unreachable():
    network = FakeNetwork()
    planner = FakeBus("planner", network)
    design = m.DesignRequest(build_id="b", text="row 0", grid=3)
    result = Build(planner, design, OfflineBackend(), PlannerConfig(), Observations()).run()
    assert not result.ok and result.error.startswith("coordsync, drone, vision stayed unreachable")
    phases = [p.phase for p in network.of(keys.PLANNER_PROGRESS)]
    assert "paused" in phases and "placing" not in phases, "no action starts while they are away"


# --- coordsync ----------------------------------------------------------------------


def test_coordsync_sends_the_cell_centre_and_refuses_cells_off_the_pad():
    network = FakeNetwork()
    targets: list[m.DroneTarget] = []
    FakeBus("drone", network).serve(
        keys.DRONE_PLACE,
        lambda t: targets.append(t) or m.PlaceResult(build_id=t.build_id, action_id=t.action_id, ok=True),
    )
    layout = PadLayout(cells=4)
    sync = CoordSync(FakeBus("coordsync", network), layout, PadPlacement(1.0, 2.0, z_m=0.5))
    assert sync.place(m.PlaceRequest(build_id="b", action_id=0, cell=(2, 3))).ok
    (target,) = targets
    x, y = layout.cell_centre_m((2, 3))
    assert target.drop_m == (1.0 + x, 2.0 + y, 0.5)
    for off in ((4, 0), (0, 4), (-1, 0)):
        refused = sync.place(m.PlaceRequest(build_id="b", action_id=1, cell=off))
        assert not refused.ok and "off the 4x4 pad" in refused.error
    assert len(targets) == 1, "nothing off the pad reaches the drone"


def test_coordsync_reports_a_missing_drone():
    sync = CoordSync(FakeBus("coordsync"), PadLayout(cells=4))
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
    names = [v.schema.name for v in first]
    assert names.count("foxglove.FrameTransform") == 5, "the pad and its four tags, once"
    (scene,) = [v for v in first if v.schema.name == "foxglove.SceneUpdate"]
    assert scene.topic == "/lab/scene/plan" and len(decode_view(scene)["entities"][0]["cubes"]) == 2
    log = m.LogMessage(stamp_ns=1, actor="sim", level="warning", text="hm")
    (view,) = views.views("lab", log, 6)
    assert view.schema.name == "foxglove.Log" and view.schema.encoding == "protobuf"
    assert decode_view(view)["level"] == 3 and decode_view(view)["name"] == "sim"
    seen = [m.Observation(build_id="b", action_id=i, stamp_ns=i, pad_found=True, cell=(i, 0), changed_px=9)
            for i in range(2)]  # fmt: skip
    views.views("lab", seen[0], 7)
    (observed,) = views.views("lab", seen[1], 8)
    assert len(decode_view(observed)["entities"][0]["cubes"]) == 2, "observed blocks accumulate"
    (again,) = views.views("lab", seen[1], 9)
    assert again.data == observed.data, "an observation heard twice (a resubscription's history) counts once"
    assert views.views("lab", m.Observation(build_id="b", action_id=9, stamp_ns=9, pad_found=False, cell=None,
                                            changed_px=0), 9) == []  # fmt: skip
    state = m.DroneState(
        stamp_ns=10, uri="udp://x", connected=True, position_m=(0.1, 0.2, 0.3), battery_v=3.9
    )
    drone, pose = views.views("lab", state, 10)
    assert drone.topic == "/lab/drone" and decode_view(drone)["battery_v"] == 3.9, "pose and battery as JSON"
    assert pose.topic == "/lab/tf" and decode_view(pose)["child_frame_id"] == "drone"
    assert decode_view(pose)["translation"] == {"x": 0.1, "y": 0.2, "z": 0.3}
    truth = m.SimTruth(stamp_ns=11, blocks_on_pad=[], drone_m=(0.0, 0.1, 0.0), carrying=False)
    assert decode_view(views.views("lab", truth, 11)[0])["child_frame_id"] == "drone_truth"
    progress = m.BuildProgress(
        build_id="b", stamp_ns=1, phase="placing", placed=1, planned=2, misplaced=0, replans=0, elapsed_s=1.0
    )
    (shown,) = views.views("lab", progress, 12)
    assert shown.topic == "/lab/progress" and decode_view(shown)["placed"] == 1
    overlay = m.VisionOverlay(
        stamp_ns=12_000_000_001,
        camera="sim",
        kind="drop-off",
        outlines=[m.Outline(points_px=[(1.0, 2.0), (5.0, 2.0), (5.0, 6.0)], label="cell (1, 2), level 0")],
        points_px=[(3.0, 3.0)],
    )
    (drawn,) = views.views("lab", overlay, 12)
    assert drawn.topic == "/lab/camera/sim/drop-off" and drawn.schema.name == "foxglove.ImageAnnotations"
    loop, features = decode_view(drawn)["points"]
    assert loop["type"] == 2 and loop["points"][1] == {"x": 5.0, "y": 2.0} and features["type"] == 1
    assert decode_view(drawn)["texts"][0]["text"] == "cell (1, 2), level 0"
    assert loop["timestamp"] == "1970-01-01T00:00:12.000000001Z", "drawn over the frame it came from"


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

    def _spawn(self, spec: ActorSpec, restarts: int, restarted: int) -> _Child:
        process = FakeProcess(self.codes.pop(0))
        return _Child(spec, process, time.monotonic(), restarts, restarted)  # type: ignore[arg-type]

    def report(self, text: str) -> None:
        self.said.append(text)


def test_an_actor_that_dies_is_restarted_up_to_the_limit():
    sup = Supervised([1, 1, 1, None], max_restarts=2)
    sup.children["vision"] = sup._spawn(ActorSpec("vision"), 0, 0)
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
    sup.children["vision"] = sup._spawn(ActorSpec("vision"), 0, 0)
    sup.poll()
    child = sup.children["vision"]
    child.started -= 3600  # it has run for an hour since
    child.process = FakeProcess(1)
    sup.poll()
    assert sup.said[-1] == "vision exited with code 1; restarting (1/1)" and sup.failed == []
    assert sup.children["vision"].restarted == 2, "what the actor reports counts every restart"


@pytest.mark.parametrize("code", [0, -9])
def test_any_exit_counts_as_a_death(code):
    sup = Supervised([code, None], max_restarts=3)
    sup.children["vision"] = sup._spawn(ActorSpec("vision"), 0, 0)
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


# --- builds that outlive the planner --------------------------------------------------------------


class Pad:
    """The physical pad of a fake world: the drone flies each action key once, and vision can be
    asked for the whole pad."""

    def __init__(self, network: FakeNetwork, lose_observation_of: int | None = None) -> None:
        self.blocks: dict[m.Cell, str] = {}
        self.flown: set[str] = set()
        self.lose = lose_observation_of
        self.vision = FakeBus("vision", network)
        FakeBus("drone", network)
        FakeBus("coordsync", network).serve(keys.COORDSYNC_PLACE, self.place)
        self.vision.serve(keys.VISION_SCENE, self.scene)

    def place(self, request: m.PlaceRequest) -> m.PlaceResult:
        key = f"{request.build_id}/{request.action_id}"
        if key not in self.flown:
            self.flown.add(key)
            assert request.cell not in self.blocks, f"a second block dropped on {request.cell}"
            self.blocks[request.cell] = key
            if request.action_id != self.lose:
                seen = m.Observation(build_id=request.build_id, action_id=request.action_id, stamp_ns=1,
                                     pad_found=True, cell=request.cell, changed_px=400)  # fmt: skip
                self.vision.publish(keys.VISION_OBSERVATION, seen)
        return m.PlaceResult(build_id=request.build_id, action_id=request.action_id, ok=True)

    def scene(self, request: m.SceneRequest) -> m.SceneState:
        return judged_scene(dict.fromkeys(self.blocks, 1), request)


def test_a_restarted_planner_resumes_the_build_from_its_journal(tmp_path, monkeypatch):
    from llmdrone.actors.planner.actor import PlannerActor
    from llmdrone.actors.planner.journal import Journal

    monkeypatch.setattr("llmdrone.actors.planner.loop.OBSERVATION_TIMEOUT_S", 0.01)
    network = FakeNetwork()
    pad = Pad(network, lose_observation_of=1)
    journal = Journal(tmp_path / "planner.sqlite")
    request = m.DesignRequest(build_id="b", text="a 3 by 1 rectangle", grid=4)
    # The planner that died: it planned, placed action 0, and sent action 1, whose block landed
    # while it was down (so its observation was lost).
    journal.begin(request, ())
    row = [(0, 1), (1, 1), (2, 1)]
    journal.plan(m.Plan(build_id="b", revision=0, title="r", grid=4, new=row, existing_used=[], occupied=[],
                        reasoning="", cause="", planner="offline"))  # fmt: skip
    pad.place(m.PlaceRequest(build_id="b", action_id=0, cell=(0, 1)))
    journal.sent("b", 0, (0, 1))
    journal.landed("b", 0, (0, 1))
    journal.sent("b", 1, (1, 1))
    pad.place(m.PlaceRequest(build_id="b", action_id=1, cell=(1, 1)))

    restarted = PlannerActor(
        FakeBus("planner", network), PlannerConfig(), 4, Journal(tmp_path / "planner.sqlite")
    )
    restarted.start()
    deadline = time.monotonic() + 5
    while not network.of(keys.PLANNER_RESULT) and time.monotonic() < deadline:
        time.sleep(0.01)
    (result,) = network.of(keys.PLANNER_RESULT)
    assert result.ok and result.final_cells == [(0, 1), (1, 1), (2, 1)], result.error
    assert result.final_target == result.final_cells and result.iou_final == 1.0
    assert sorted(pad.blocks) == [(0, 1), (1, 1), (2, 1)], "nothing lost, nothing doubled"
    assert restarted.status(m.StatusRequest(build_id="b")).state == "done"
    assert restarted.status(m.StatusRequest(build_id="nope")).state == "unknown"
    assert Journal(tmp_path / "planner.sqlite").pad() == {(0, 1), (1, 1), (2, 1)}, "the pad is remembered"


def test_a_build_without_replanning_resumes_past_its_misplaced_block(tmp_path):
    from llmdrone.actors.planner.actor import PlannerActor
    from llmdrone.actors.planner.journal import Journal

    network = FakeNetwork()
    pad = Pad(network)
    journal = Journal(tmp_path / "planner.sqlite")
    request = m.DesignRequest(build_id="b", text="a 3 by 1 rectangle", grid=4, replanning=False)
    # The planner that died had flown action 0, for (0, 1), and seen its block land in (0, 2).
    journal.begin(request, ())
    row = [(0, 1), (1, 1), (2, 1)]
    journal.plan(m.Plan(build_id="b", revision=0, title="r", grid=4, new=row, existing_used=[]))
    pad.blocks[(0, 2)] = "b/0"
    journal.sent("b", 0, (0, 1))
    journal.landed("b", 0, (0, 2))

    PlannerActor(FakeBus("planner", network), PlannerConfig(), 4, journal).start()
    deadline = time.monotonic() + 5
    while not network.of(keys.PLANNER_RESULT) and time.monotonic() < deadline:
        time.sleep(0.01)
    (result,) = network.of(keys.PLANNER_RESULT)
    assert result.ok and result.replans == 0 and not result.replanning, result.error
    assert sorted(pad.blocks) == [(0, 2), (1, 1), (2, 1)], "(0, 1) is not flown again"
    assert result.final_target == row and result.misplaced == 1


def test_blocks_that_landed_unseen_are_counted_before_a_replan():
    network = FakeNetwork()
    pad = Pad(network)
    pad.blocks[(3, 3)] = "someone else"
    planner = FakeBus("planner", network)
    observations = Observations()
    planner.subscribe(keys.VISION_OBSERVATION, observations.add)
    request = m.DesignRequest(build_id="b", text="row 0", grid=4)
    build = Build(planner, request, OfflineBackend(), PlannerConfig(), observations)
    build._reconcile()
    assert build.placed == [(3, 3)]


def test_a_block_seen_in_another_cell_than_recorded_is_not_counted_twice():
    """A windy clean-clone run: the build recorded a block stacked on (1, 3), vision then saw one
    block there and one in (0, 3), and counted (0, 3) as a block that landed unseen. It was the
    same block, in another cell than recorded: the build's count had one block the pad did not
    hold. Where the pad shows fewer blocks than believed anywhere, a block seen beyond the
    belief may be one of those, so none is counted; the final check settles the pad."""
    network = FakeNetwork()
    pad = Pad(network)
    pad.blocks.update({(1, 3): "b/0", (0, 3): "b/1"})
    planner = FakeBus("planner", network)
    request = m.DesignRequest(build_id="b", text="row 0", grid=4)
    build = Build(planner, request, OfflineBackend(), PlannerConfig(), Observations())
    build.placed = [(1, 3), (1, 3)]
    build._reconcile()
    assert build.placed == [(1, 3), (1, 3)], "nothing counted twice"


def test_the_build_summary_shows_what_the_model_cost():
    result, _, _ = build("a 3 by 1 rectangle", 4)
    assert "model:" not in summarise(result), "the offline planner makes no requests"
    paid = msgspec.structs.replace(
        result, planner_attempts=3, input_tokens=300, cache_read_tokens=5000, cost_usd=0.021
    )
    assert "model: 3 request(s), 300 tokens in, 0 out, 5000 read from the cache" in summarise(paid)
    assert "$0.0210" in summarise(paid)


def test_a_build_whose_pad_vision_disputes_is_not_done():
    """The build's word is the truth: a block the build does not know of (here one that a
    person left) keeps it from ending ok, and the error names the cell and both accounts."""
    result, network, _ = build("a 3 by 1 rectangle", 4, pad=Counter({(3, 3): 1}))
    assert not result.ok
    assert "(3, 3): the build has 0 block(s), vision sees 1 (judged)" in result.error
    assert result.final_check.startswith("disagreed after 3 looks")
    assert [(c.cell, c.height) for c in result.final_pad] == [((0, 1), 1), ((1, 1), 1), ((2, 1), 1)]
    warnings = [text for _, level, text in network.logs if level == "warning" and "final check" in text]
    assert len(warnings) == 3, "each of the three looks is a fresh question to vision"


def test_a_build_ends_ok_only_after_the_whole_pad_agrees():
    result, _, _ = build("a 3 by 1 rectangle", 4, stacks=lambda action: 0)
    assert result.ok and "agreed with the build's 3 block(s) in 3 cell(s)" in result.final_check
    stacked, _, _ = build(
        "a 3 by 1 rectangle", 4, lands=lambda a, c: (0, 1) if a == 1 else c, stacks=lambda a: int(a == 1)
    )
    assert dict((c.cell, c.height) for c in stacked.final_pad)[(0, 1)] == 2, "a stack is believed by level"


def test_a_plan_is_flown_so_that_no_block_goes_between_two_placed_ones_unless_the_paper_prompt_orders_it():
    from llmdrone.actors.planner.backends import Answer

    order = [(1, 0), (3, 0), (2, 0), (2, 1)]

    class Fixed(OfflineBackend):
        def ask(self, prompt, ctx, call):
            plan = {"title": "t", "new_cells": order, "existing_cells_used": [], "reasoning": "r"}
            return Answer(plan, model="fixed")

    def flown(config):
        network = FakeNetwork()
        planner = FakeBus("planner", network)
        observations = Observations()
        planner.subscribe([keys.VISION_OBSERVATION, keys.VISION_PICKUP], observations.add)
        asked = world(network, exact)
        design = m.DesignRequest(build_id="b", text="a 3 by 1 rectangle", grid=4)
        Build(planner, design, Fixed(), config, observations).run()
        return [r.cell for r in asked]

    assert flown(PlannerConfig()) == [(1, 0), (3, 0), (2, 1), (2, 0)]
    assert flown(PlannerConfig(prompt="paper")) == order, "the paper's prompt keeps the model's order"


@pytest.mark.parametrize("waiting", [m.Failure.BATTERY, m.Failure.SUPPLY])
def test_a_drone_waiting_for_the_operator_pauses_the_build_which_then_goes_on(monkeypatch, waiting):
    monkeypatch.setattr("llmdrone.actors.planner.loop.OPERATOR_POLL_S", 0.01)
    result, network, asked = build("a 3 by 1 rectangle", 4, refusals=(waiting, 7))
    assert result.ok, result.error
    assert [r.cell for r in asked] == [(0, 1)] * 8 + [(1, 1), (2, 1)], "the same action, until it flies"
    assert len({r.action_id for r in asked}) == 3, "each cell is one action: it flew once"
    texts = [p.text for p in network.of(keys.PLANNER_PROGRESS)]
    assert sum(t == f"paused: {REFUSALS[waiting]}" for t in texts) == 1, "said once, not per ask"
    assert any("waiting for the operator" in t for t in texts)


def test_a_failed_action_is_sent_again_by_its_failure_kind_never_by_its_words():
    for again in (m.Failure.LINK_LOST, m.Failure.NOT_SETTLED):
        result, _, asked = build("a 2 by 1 rectangle", 4, refusals=(again, 1))
        assert result.ok, result.error
        assert [r.action_id for r in asked] == [0, 0, 1], f"{again}: the same action again"
    result, _, asked = build("a 2 by 1 rectangle", 4, refusals=(m.Failure.FLIGHT_FAULT, 1))
    assert not result.ok and REFUSALS[m.Failure.FLIGHT_FAULT] in result.error
    assert len(asked) == 1, "a flight fault ends the build, whatever its words"


def test_a_drone_that_never_gets_a_fresh_battery_fails_the_build_after_the_pause_limit(monkeypatch):
    monkeypatch.setattr("llmdrone.actors.planner.loop.OPERATOR_POLL_S", 0.01)
    monkeypatch.setattr("llmdrone.actors.planner.loop.PAUSE_LIMIT_S", 0.2)
    result, _, asked = build("a 3 by 1 rectangle", 4, refusals=(m.Failure.BATTERY, 10_000))
    assert not result.ok and "waited 0 s, and is still waiting: the battery is low" in result.error
    assert 5 < len(asked) < 1000 and result.final_cells == []


def test_a_cell_with_something_in_the_way_is_planned_around_and_the_build_goes_on():
    result, network, asked = build("a 3 by 1 rectangle", 4, in_the_way=[(1, 1)])
    assert result.ok, result.error
    assert (1, 1) not in result.final_cells and (1, 1) not in result.final_target
    assert len(result.final_cells) == 3 and result.iou_final == 1.0, "the whole design, elsewhere"
    assert [r.cell for r in asked].count((1, 1)) == 1, "a blocked cell is not tried again"
    (plan,) = [p for p in network.of(keys.PLANNER_PLAN) if p.revision == 1]
    assert plan.cause.startswith("(1, 1) is blocked")
    first, _, _ = build("a 3 by 1 rectangle", 4, in_the_way=[(1, 1)], replanning=False)
    assert first.ok and first.final_cells == [(0, 1), (2, 1)], (
        "without replanning, the rest of the first plan"
    )


def test_a_restarted_planner_still_plans_around_a_blocked_cell(tmp_path):
    from llmdrone.actors.planner.journal import Journal

    journal = Journal(tmp_path / "planner.sqlite")
    request = m.DesignRequest(build_id="b", text="a 3 by 1 rectangle", grid=4)
    journal.begin(request, ())
    journal.sent("b", 0, (1, 1))
    journal.failed("b", 0, blocked=True)
    journal.sent("b", 1, (2, 1))
    journal.failed("b", 1)
    (resume,) = journal.unfinished()
    planner = FakeBus("planner", FakeNetwork())
    build = Build(
        planner, request, OfflineBackend(), PlannerConfig(), Observations(), journal=journal, resume=resume
    )
    assert build.blocked == {(1, 1)}, "a failed pickup blocks nothing"
