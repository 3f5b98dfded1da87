"""The drone against a sim as strict as the Crazyflie firmware (sim/supervisor.py, sim/models.py):
arming a Brushless before each take-off, a first connect over a radio, a param the firmware lacks,
a battery that sags in flight, `llmdrone drone stop` and `llmdrone drone check`, and a whole build
with a Brushless over a radio link. Each was a way the sim was kinder than the hardware."""

from __future__ import annotations

import io
import threading
import time

import pytest

from bench.direct import DirectLink
from llmdrone.actors.drone.cflink import CflibLink
from llmdrone.actors.drone.link import BatteryRanLow, InFlightFault, PreflightError
from llmdrone.actors.drone.mission import Drone
from llmdrone.actors.drone.profile import PROFILES
from llmdrone.actors.drone.record import FlightRecord
from llmdrone.actors.registry import SIM_DEPLOYMENT
from llmdrone.client import follow_build
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout
from llmdrone.sim.flight import Errors
from llmdrone.sim.models import MODELS
from llmdrone.sim.world import World
from tests.conftest import actor, free_endpoint, llmdrone, llmdrone_up, wait_until
from tests.fakes import FakeBus, FakeNetwork
from tests.test_crazyflie_sim import HOST, bounded, free_udp_ports, sim_process, wait_for

pytestmark = pytest.mark.integration

BRUSHLESS = MODELS["cf21bl"]


def climbed(truths: list[m.SimTruth], above_m: float) -> bool:
    return bool(truths) and truths[-1].drone_m[2] > above_m


@pytest.mark.timeout(120)
def test_a_brushless_is_armed_before_every_take_off_and_its_own_thrust_base_is_read(router, site, tmp_path):
    # Its firmware requires arming (CONFIG_MOTORS_REQUIRE_ARMING) and disarms 3 s after a landing;
    # while it cannot fly, the high-level commander drops a take-off without a word. The drone
    # armed once per connection, so a Brushless did nothing after its first landing.
    port = free_udp_ports(1)
    truths: list[m.SimTruth] = []
    rest = BRUSHLESS.rest_height_m
    with (
        sim_process(router, site, tmp_path / "sim.log", port, 1, 1.0, "--vehicle", "cf21bl"),
        actor("cli", router, site) as cli,
    ):
        cli.subscribe(keys.SIM_TRUTH, truths.append)
        link = CflibLink(f"udp://{HOST}:{port}", tmp_path / "cache", connect_timeout_s=20)
        bounded(30, "connecting", link.connect)
        try:
            assert link.platform_text(2) == "C21B", "a Crazyflie 2.1 Brushless"
            assert link.get_param("posCtlPid.thrustBase") == 30000, "its firmware's own base"
            assert link.get_param("ctrlMel.mass") == pytest.approx(0.0393)
            assert not link.state().can_fly, "not armed yet"
            link._hl().takeoff(0.3, 1.0)  # unarmed: the firmware drops it
            link.hover(2.0)
            assert not climbed(truths, rest + 0.01), "an unarmed Brushless took off"
            for flight in (1, 2):
                bounded(5, f"arming for flight {flight}", link.arm)
                bounded(10, f"take-off {flight}", lambda: link.takeoff(0.3, 1.5))
                assert wait_for(lambda: climbed(truths, 0.25), 5), f"flight {flight} never climbed"
                bounded(10, f"landing {flight}", lambda: link.land(1.0, rest))
                link.hover(6.0)  # 2 s until the supervisor says landed, 3 s more until it disarms
                assert not link.state().can_fly, "the supervisor disarmed it after the landing"
        finally:
            link.close()


@pytest.mark.timeout(120)
def test_a_first_connect_over_a_radio_downloads_the_tables_for_seconds_and_the_next_reads_the_cache(
    router, site, tmp_path
):
    # A first connect downloads the log and param tables (about 480 and 300 entries, as a stock
    # firmware has), then every param's value: several seconds over a Crazyradio. The drone
    # allowed 5 s for all of it.
    port = free_udp_ports(1)
    cache = tmp_path / "cache"
    with sim_process(router, site, tmp_path / "sim.log", port, 1, 1.0, "--link", "radio"):
        times = []
        for _ in range(2):
            link = CflibLink(f"udp://{HOST}:{port}", cache, connect_timeout_s=5)
            try:
                bounded(90, "connecting over a radio", link.connect)
                times.append(link.connect_s)
            finally:
                link.close()
    print(f"connects over a radio link: first {times[0]:.1f} s, second (tables cached) {times[1]:.1f} s")
    assert times[0] > 5, "a first connect over a radio takes longer than the drone used to allow"
    assert times[1] < times[0] / 2, "the cached tables are not downloaded again"
    assert any(cache.iterdir()), "cflib cached the tables"


@pytest.mark.timeout(60)
def test_a_param_the_firmware_lacks_is_refused_before_any_take_off(router, site, tmp_path):
    # magnet.active is no stock firmware's param: the drone first wrote it over a supply slot.
    port = free_udp_ports(1)
    with sim_process(router, site, tmp_path / "sim.log", port):
        link = CflibLink(f"udp://{HOST}:{port}", tmp_path / "cache", connect_timeout_s=20)
        link.needed_params.append("magnet.active")
        try:
            with pytest.raises(PreflightError, match=r"has no magnet\.active"):
                bounded(30, "connecting", link.connect)
        finally:
            link.close()


@pytest.mark.timeout(120)
def test_a_battery_that_sags_in_flight_ends_the_flight_with_the_fault_named(router, site, tmp_path):
    # The battery was checked between actions only; the firmware shuts a vehicle down 5 s after
    # it reads critical, in the air or not (pm_stm32f4.c).
    port = free_udp_ports(1)
    tiny = ("--battery", "0.35", "--battery-mah", "8", "--battery-swap", "0")
    truths: list[m.SimTruth] = []
    rest = MODELS["cf21"].rest_height_m
    with (
        sim_process(router, site, tmp_path / "sim.log", port, 1, 1.0, *tiny),
        actor("cli", router, site) as cli,
    ):
        cli.subscribe(keys.SIM_TRUTH, truths.append)
        link = CflibLink(f"udp://{HOST}:{port}", tmp_path / "cache", connect_timeout_s=20)
        bounded(30, "connecting", link.connect)
        try:
            bounded(5, "arming", link.arm)
            with pytest.raises(BatteryRanLow, match="battery ran low in flight"):
                bounded(
                    60, "flying until the battery sags", lambda: (link.takeoff(0.2, 1.0), link.hover(40.0))
                )
            bounded(10, "landing", lambda: link.land(1.0, rest))
            assert wait_for(lambda: truths[-1].drone_m[2] < rest + 0.005, 5), "it did not land"
        finally:
            link.close()


@pytest.mark.timeout(120)
def test_positioning_lost_in_flight_ends_the_flight_with_the_fault_named(router, site, tmp_path):
    # Lighthouse status and the estimator's variance were checked before a flight, never in one.
    port = free_udp_ports(1)
    with sim_process(router, site, tmp_path / "sim.log", port, 1, 1.0, "--lose-lighthouse", "8"):
        link = CflibLink(f"udp://{HOST}:{port}", tmp_path / "cache", connect_timeout_s=20)
        bounded(30, "connecting", link.connect)
        try:
            bounded(5, "arming", link.arm)
            link.takeoff(0.2, 1.0)
            with pytest.raises(InFlightFault, match="Lighthouse base stations went out of view") as caught:
                bounded(30, "flying until the base stations go", lambda: link.hover(20.0))
            assert caught.value.land_in_place, "without positioning it comes straight down"
        finally:
            link.close()


@pytest.mark.timeout(60)
def test_a_drone_that_cannot_settle_over_a_slot_in_a_gale_never_comes_down(tmp_path):
    # _settle returned its error on a timeout, and the mission came down anyway, off target.
    # In-process, the mission flies the sim's physics (bench/direct.py), in gusts of 20 mN.
    layout = PadLayout(cells=4)
    world = World(layout, errors=Errors(gust_n=0.02, gust_tau_s=5.0), seed=1)
    network = FakeNetwork()
    record = FlightRecord(tmp_path / "drone.sqlite")
    link = DirectLink(world, world.drones[0])
    drone = Drone(FakeBus("drone", network), link, layout, record, PROFILES["fast"])
    try:
        x, y = layout.cell_centre_m((1, 1))
        result = drone.place(m.DroneTarget(build_id="b", action_id=0, drop_m=(x, y, 0.0)))
        assert not result.ok and "did not settle over supply slot 0 within 8 mm in 3 tries" in result.error
        assert world.drones[0].held is None and world.supply_left() == layout.supply_slots, "nothing caught"
        settles = [text for _, _, text in network.logs if "settled" in text]
        assert len(settles) == 3, settles
    finally:
        world.close()


@pytest.mark.timeout(120)
def test_drone_check_reports_the_vehicle_and_fails_on_a_drained_battery(router, site, tmp_path):
    fields = ("model", "firmware", "battery", "decks", "lighthouse", "position variance", "supervisor")
    fields += ("thrust base", "mass", "params", "link")
    for charge, code in (("1.0", 0), ("0.03", 1)):
        port = free_udp_ports(1)
        log = tmp_path / f"sim-{charge}.log"
        with sim_process(router, site, log, port, 1, 1.0, "--battery", charge, "--vehicle", "cf21bl"):
            done = llmdrone("drone", "check", "--uri", f"udp://{HOST}:{port}", "--site", site, timeout=60)
        out = done.stdout
        assert done.returncode == code, out + done.stderr
        for name in fields:
            assert f"  {name} " in out, f"no {name} in:\n{out}"
        assert "C21B" in out and "30000" in out and "39.3 g" in out
        if code:
            assert "cannot fly a build" in out and "the battery is at" in out
        else:
            assert "ready to fly a build" in out


@pytest.mark.timeout(300)
def test_a_ten_block_build_with_a_brushless_over_a_radio_link_and_drone_stop(tmp_path, site):
    endpoint = free_endpoint()
    args = ("--grid", "5", "--vehicle", "cf21bl", "--link", "radio", "--preset", "ideal")
    args += ("--profile", "fast", "--speed", "2", "--oblique", "off")
    truths: list[m.SimTruth] = []
    with llmdrone_up(endpoint, site, tmp_path / "logs", *args), actor("cli", endpoint, site) as cli:
        assert cli.wait_for([a for a in SIM_DEPLOYMENT if a != "recorder"], 120) == []
        cli.subscribe(keys.SIM_TRUTH, truths.append)
        out = io.StringIO()
        result = follow_build(cli, "a 5 by 2 rectangle", 5, out=out, timeout_s=240)
        assert result.ok, out.getvalue() + result.error
        assert len(result.final_cells) == 10
        assert wait_until(lambda: sorted(truths[-1].blocks_on_pad) == result.final_cells, 10), (
            "the pad holds what the build reported"
        )
        # The emergency stop: the vehicle is flying a placement when it comes.
        target = m.DroneTarget(build_id="stop", action_id=0, drop_m=(0.05, 0.05, 0.0))
        answers: list[m.PlaceResult] = []
        placing = threading.Thread(
            target=lambda: answers.append(cli.query(keys.DRONE_PLACE, target, timeout_s=60)), daemon=True
        )
        placing.start()
        assert wait_until(lambda: climbed(truths, 0.1), 30), "the drone never took off"
        stop = llmdrone("drone", "stop", "--connect", endpoint, "--site", site, timeout=30)
        answered = time.monotonic()
        assert stop.returncode == 0 and "stopped" in stop.stdout, stop.stdout + stop.stderr
        rest = BRUSHLESS.rest_height_m
        assert wait_until(lambda: truths[-1].drone_m[2] < rest + 0.005, 3), "the vehicle did not stop"
        stopped_after = time.monotonic() - answered
        print(f"on the floor {stopped_after:.2f} s after `drone stop` answered")
        assert stopped_after < 1.0
        placing.join(30)
        assert answers and not answers[0].ok, answers
        assert "stopped in flight" in answers[0].error, answers[0].error
