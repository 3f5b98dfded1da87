"""Builds that fly through stock cflib over UDP, as the hardware is flown, with each actor its own
process: one per error preset, and one for each fault the drone must meet cleanly: a link cut
mid-flight, a plan that asks for a point outside the flight volume, a flat battery, an empty
supply and a missed pickup."""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import pytest

from llmdrone.actors.drone.cflink import TELEMETRY
from llmdrone.client import follow_build
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.sim.models import DEFAULT_MODEL, MODELS
from tests.conftest import (
    ROUTE_TIMEOUT_S,
    actor,
    free_endpoint,
    free_udp_port,
    llmdrone,
    llmdrone_up,
    log_tails,
    wait_until,
)
from tests.radio import Radio

pytestmark = pytest.mark.integration

CORE = ("vision", "planner", "coordsync", "recorder")
FAST = ("--profile", "fast")


class Processes:
    """Actors started one by one, each with the options a test needs; all stopped at the end."""

    def __init__(self, router: str, site: str, logs: Path) -> None:
        self.router, self.site, self.logs = router, site, logs
        self.running: dict[str, subprocess.Popen[bytes]] = {}
        self.outputs: list[IO[bytes]] = []
        logs.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, *args: str) -> None:
        command = [sys.executable, "-m", "llmdrone", "actor", name, "--connect", self.router]
        command += ["--site", self.site, *args]
        if name == "recorder":
            command += ["--output", str(self.logs / "build.mcap")]
        log = (self.logs / f"{name}.log").open("wb")
        self.outputs.append(log)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.running[name] = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def stop(self) -> None:
        for name in ("drone", *[n for n in self.running if n != "drone"]):  # the drone lands first
            process = self.running.get(name)
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(20)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
        for output in self.outputs:
            output.close()


@contextmanager
def system(
    router: str,
    site: str,
    logs: Path,
    grid: int = 4,
    sim: tuple[str, ...] = (),
    drone: tuple[str, ...] = (),
    ports: tuple[int, int] | None = None,
    skip: tuple[str, ...] = (),
) -> Iterator[Processes]:
    """A sim deployment, actor by actor: the sim's Crazyflie on a free UDP port, and the drone
    flying it there; ports gives both, where a test puts something between them."""
    port = free_udp_port()
    sim_port, drone_port = ports or (port, port)
    p = Processes(router, site, logs)
    grid_args = ("--grid", str(grid))
    try:
        p.start("sim", *grid_args, "--crtp-port", str(sim_port), "--speed", "2", "--fps", "10", *sim)
        for name in CORE:
            if name not in skip:
                p.start(name, *grid_args)
        uri = f"udp://127.0.0.1:{drone_port}"
        p.start("drone", *grid_args, "--uri", uri, *FAST, *drone)
        yield p
    finally:
        p.stop()


def build(router: str, site: str, text: str, grid: int = 4, timeout_s: float = 150) -> m.BuildResult:
    with actor("cli", router, site) as cli:
        assert cli.wait_for(["sim", "vision", "planner", "coordsync", "drone"], 60) == []
        return follow_build(cli, text, grid, out=io.StringIO(), timeout_s=timeout_s)


def last_truth(router: str, site: str) -> m.SimTruth:
    got: list[m.SimTruth] = []
    with actor("probe", router, site) as probe:
        probe.subscribe(keys.SIM_TRUTH, got.append)
        assert wait_until(lambda: got, ROUTE_TIMEOUT_S), "the sim publishes its truth"
    return got[-1]


def heights(truth: m.SimTruth) -> dict[tuple[int, int], int]:
    """Blocks per cell in the sim's truth, from the levels they rest at."""
    tops: dict[tuple[int, int], int] = {}
    for block in truth.blocks:
        if block.cell is not None:
            tops[block.cell] = max(tops.get(block.cell, 0), block.level + 1)
    return tops


def named_cells(text: str) -> list[tuple[int, int]]:
    """The cells a final check's words name, as in "(2, 1): the build has 2 block(s) ..."."""
    return [(int(x), int(y)) for x, y in re.findall(r"\((\d+), (\d+)\)", text)]


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    ("preset", "seed", "request_text"),
    [
        ("ideal", 2, "a 2 by 1 rectangle"),
        ("lab", 2, "a 2 by 1 rectangle"),
        ("lab", 3, "a 3 by 1 rectangle"),
        ("lab", 4, "a 2 by 2 square"),
        ("windy", 2, "a 2 by 1 rectangle"),
    ],
)
def test_a_build_of_touching_blocks_never_ends_ok_on_a_pad_the_sim_does_not_hold(
    tmp_path, site, preset, seed, request_text
):
    """Blocks side by side under each preset, through cflib: a build may stop with a clear
    reason, but one that ends ok holds exactly its reported pad, level by level."""
    mcap = tmp_path / "build.mcap"
    args = ("--grid", "4", "--preset", preset, "--seed", str(seed), "--record", str(mcap))
    endpoint = free_endpoint()
    with llmdrone_up(endpoint, site, tmp_path / "logs", *args):
        result = build(endpoint, site, request_text, timeout_s=240)
        truth = last_truth(endpoint, site)
    if preset == "ideal":
        assert result.ok, result.error
        assert result.misplaced == 0 and result.iou_final == 1.0
    if result.ok:
        assert {c.cell: c.height for c in result.final_pad} == heights(truth), "reported done but wrong"
        assert "agreed with" in result.final_check, result.final_check
        assert "judged from cameras sim, oblique" in result.final_check, "up runs the second camera"
    else:
        # With the lab's and the draught's errors the hanging magnet can miss its block three
        # times (bench/sim.py measures 2 to 4% of actions in lab, a fifth in windy), cells can be
        # in the way, vision can keep doubting the pad, find a block nowhere (one CI run: block 2
        # of the 3 by 1, cause unknown then), or see a drop-off move more than its block (the next
        # clean-clone run, the same build: its third drop-off changed 2.2 times its block's
        # image), or, in a draught, not settle over a cell within the arrival tolerance (one CI
        # run: 8.7 mm off on the third try): the build must then stop, clearly.
        clear_stops = (
            "caught no block at supply slot",
            "did not settle over",
            "were blocked",
            "is not what the build placed",
            "vision did not see block",
            "times a block's image",
        )
        assert any(stop in result.error for stop in clear_stops), result.error + log_tails(tmp_path / "logs")
    taken = len(truth.blocks) - truth.supply_left
    assert result.placed <= taken, "nothing counted twice: more blocks counted than left the supply"
    # A block can fall where no camera sees it (one CI run: a windy drop-off on a neighbour's top
    # that left the pad); the build's final look must then name its cell, whether the build
    # reached its end or stopped before. Away from the cells it names, its record holds what the
    # sim holds.
    named = set(named_cells(result.final_check)) if "disagreed" in result.final_check else set()
    record = {c.cell: c.height for c in result.final_pad}
    outside = (
        sum(h for c, h in record.items() if c not in named),
        sum(h for c, h in heights(truth).items() if c not in named),
    )
    unnamed = f"nothing lost or doubled unnamed, build against sim {outside}"
    assert outside[0] == outside[1], unnamed + log_tails(tmp_path / "logs")
    drone_log = (tmp_path / "logs" / "drone.log").read_text()
    assert "connected to the Crazyflie at udp://127.0.0.1:" in drone_log


@pytest.mark.timeout(300)
def test_a_link_cut_mid_flight_fails_the_action_cleanly_and_the_build_goes_on(router, site, tmp_path):
    sim_port = free_udp_port()
    radio = Radio(sim_port)
    try:
        with (
            system(router, site, tmp_path / "logs", ports=(sim_port, radio.port)) as p,
            actor("watch", router, site) as watch,
        ):
            flying = threading.Event()
            watch.subscribe(keys.DRONE_STATE, lambda s: s.flying and flying.set())

            def cut_once() -> None:
                if flying.wait(120):
                    time.sleep(1.0)  # the scenario: a second into the flight, the link is gone for 3 s
                    radio.cut.set()
                    time.sleep(3.0)
                    radio.cut.clear()

            cutter = threading.Thread(target=cut_once, daemon=True)
            cutter.start()
            result = build(router, site, "a 2 by 1 rectangle", timeout_s=240)
            cutter.join(5)
            drone_log = p.log("drone")
            planner_log = p.log("planner")
    finally:
        radio.close()
    assert flying.is_set() and not radio.cut.is_set(), "the cut happened, in flight"
    assert "the link to the vehicle" in drone_log and "was lost" in drone_log
    assert "sending it again" in planner_log, "the planner sent the action again after the reconnect"
    assert result.ok, result.error
    # Reconnected, cflib warns for each packet of the old link's log blocks, 100 a second.
    assert drone_log.count("no LogEntry to handle") <= len(TELEMETRY), drone_log


@pytest.mark.timeout(180)
def test_a_plan_that_asks_for_a_point_outside_the_flight_volume_is_refused(router, site, tmp_path):
    with system(router, site, tmp_path / "logs", skip=("coordsync",)) as p:
        # A coordsync that believes the pad is 2 m away sends targets no drone may fly to.
        p.start("coordsync", "--grid", "4", "--pad-pose", "2.0,0,0")
        result = build(router, site, "a 1 by 1 square at (1, 1)")
        truth = last_truth(router, site)
    assert not result.ok and "outside the flight volume" in result.error
    resting = MODELS[DEFAULT_MODEL].rest_height_m
    assert truth.drone_m[2] < resting + 0.01 and truth.supply_left == 15, "the drone never took off"


@pytest.mark.timeout(240)
def test_a_flat_battery_pauses_the_build_until_a_fresh_one_is_in_and_the_rebooted_drone_flies_on(
    router, site, tmp_path
):
    sim = ("--battery", "0.06", "--battery-swap", "15")
    with system(router, site, tmp_path / "logs", sim=sim) as p:
        result = build(router, site, "a 2 by 1 rectangle at (1, 1)", timeout_s=180)
        truth = last_truth(router, site)
        drone_log, sim_log = p.log("drone"), p.log("sim")
    assert result.ok, result.error
    assert sorted(truth.blocks_on_pad) == [(1, 1), (2, 1)]
    assert "the battery is low (3." in drone_log and "put in a fresh battery" in drone_log
    assert "the operator put a fresh battery in drone 0" in sim_log
    assert "a fresh battery (4." in drone_log, "the rebooted vehicle's link came back, and it flew on"


@pytest.mark.timeout(300)
def test_an_empty_supply_pauses_the_build_until_the_operator_refills_it(router, site, tmp_path):
    pad = tmp_path / "pad.toml"
    pad.write_text("supply_slots = 2\n")
    pad_args = ("--pad", str(pad))
    with system(router, site, tmp_path / "logs", sim=pad_args, drone=pad_args):
        progress: list[m.BuildProgress] = []
        results: list[m.BuildResult] = []
        with actor("probe", router, site) as probe:
            probe.subscribe(keys.PLANNER_PROGRESS, progress.append)
            builder = threading.Thread(
                target=lambda: results.append(build(router, site, "a 3 by 1 rectangle"))
            )
            builder.start()

            def paused() -> list[str]:
                return [p.text for p in progress if p.text.startswith("paused: the supply is empty")]

            assert wait_until(paused, 150), "the build pauses when the supply runs out"
            assert "llmdrone drone refill" in paused()[0]
            assert last_truth(router, site).supply_left == 0
            refill = llmdrone("drone", "refill", "--connect", router, "--site", site, timeout=60)
            assert refill.returncode == 0, refill.stderr
            assert "2 of 2 supply slots" in refill.stdout
            builder.join(150)
    assert results and results[0].ok, results and results[0].error
    assert results[0].placed == 3, "the third block came from the refilled supply"


@pytest.mark.timeout(180)
def test_a_missed_pickup_is_tried_again_and_the_build_succeeds(router, site, tmp_path):
    with system(router, site, tmp_path / "logs", sim=("--miss-pickup", "1")) as p:
        result = build(router, site, "a 1 by 1 square at (2, 2)")
        drone_log = p.log("drone")
    assert result.ok, result.error
    assert result.final_cells == [(2, 2)]
    assert "no block caught at supply slot 0 (try 1 of 3; hover thrust" in drone_log


@pytest.mark.timeout(240)
def test_with_a_second_camera_on_the_bus_vision_judges_its_own_and_each_view_finds_the_pad(
    router, site, tmp_path
):
    """The sim's oblique camera publishes on the same key as its overhead one: vision follows one
    camera by name and keeps the other's frames only for the whole-pad check, and the oblique view
    alone shows the pad's four tags."""
    from llmdrone.actors.vision.pad import PadFinder, decode_jpeg
    from llmdrone.schemas.pad import PadLayout

    frames: dict[str, m.Frame] = {}
    infos: dict[str, m.CameraInfo] = {}
    sim = ("--preset", "ideal", "--oblique", "0,45", "--oblique-fps", "2")
    with system(router, site, tmp_path / "logs", sim=sim) as p, actor("probe", router, site) as probe:
        probe.subscribe(keys.CAMERA_FRAME, lambda frame: frames.setdefault(frame.camera, frame), queue_size=4)
        probe.subscribe(keys.CAMERA_INFO, lambda info: infos.setdefault(info.camera, info))
        result = build(router, site, "a 2 by 1 rectangle")
        assert wait_until(lambda: len(frames) == 2 and len(infos) == 2, ROUTE_TIMEOUT_S), (frames, infos)
        vision_log = p.log("vision")
    assert result.ok and result.misplaced == 0, result.error
    assert "vision follows camera 'sim'" in vision_log
    assert "camera 'oblique' judges only the whole-pad check" in vision_log
    finder = PadFinder(PadLayout(cells=4))
    for name in ("sim", "oblique"):
        image = decode_jpeg(frames[name].data)
        assert image is not None and finder.find(image) is not None, f"the {name} view shows the pad's tags"
