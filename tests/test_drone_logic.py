"""The drone actor's flight code on an in-memory vehicle (tests/fakes.py FakeDroneLink, whose
magnet is passive like the sim's): the order of a pickup and a drop-off, the thrust check of what
it carries, retries, the supply, the battery, the geofence, its record and its recovery."""

from __future__ import annotations

import logging
import math
import time

import pytest

from llmdrone.actors.drone.cflink import RepeatFilter
from llmdrone.actors.drone.link import BatteryRanLow, InFlightFault
from llmdrone.actors.drone.mission import LINK_LOST, Drone
from llmdrone.actors.drone.profile import PROFILES
from llmdrone.actors.drone.record import FlightRecord
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout
from tests.fakes import FakeBus, FakeDroneLink, FakeNetwork

LAYOUT = PadLayout(cells=4)


def drone_with(tmp_path, link: FakeDroneLink | None = None, layout: PadLayout = LAYOUT):
    network = FakeNetwork()
    link = link or FakeDroneLink(layout=layout)
    record = FlightRecord(tmp_path / "drone.sqlite")
    return Drone(FakeBus("drone", network), link, layout, record, PROFILES["paper"]), link, network


def target(action: int = 0, cell: m.Cell = (1, 2)) -> m.DroneTarget:
    x, y = LAYOUT.cell_centre_m(cell)
    return m.DroneTarget(build_id="b", action_id=action, drop_m=(x, y, 0.0))


def points(link: FakeDroneLink) -> list[m.Vec3]:
    return [c[1] for c in link.calls if c[0] == "go_to"]


def test_a_placement_takes_off_picks_from_the_first_slot_and_lowers_the_block_onto_its_cell(tmp_path):
    drone, link, network = drone_with(tmp_path)
    result = drone.place(target())
    assert result.ok, result.error
    names = [c[0] for c in link.calls]
    assert names[:2] == ["connect", "set_param"], "connects, then sets the thrust base"
    assert names.index("arm") < names.index("takeoff") < names.index("go_to"), "armed before take-off"
    slot = LAYOUT.supply_slot_m(0)
    # The vehicle's reference point flies its resting height above where its underside must be.
    lowest_at_slot = min(p[2] for p in points(link) if p[:2] == slot[:2])
    assert lowest_at_slot == pytest.approx(LAYOUT.block_m + LAYOUT.tether_m + 0.001 + link.rest_m), (
        "magnet just over the block"
    )
    x, y, _ = target().drop_m
    lowest_at_cell = min(p[2] for p in points(link) if p[:2] == (x, y))
    assert lowest_at_cell == pytest.approx(LAYOUT.block_m + LAYOUT.tether_m - 0.004 + link.rest_m), (
        "block pressed onto the pad"
    )
    assert ("hover", PROFILES["paper"].swing_settle_s) in link.calls, "the swing settles before the drop"
    assert not link.held, "the pad's magnet took the block"
    assert [e.phase for e in network.of(keys.DRONE_EVENT)] == ["picked", "released", "clear"]
    assert drone.supply().next_slot == 1


def test_every_setpoint_stays_in_the_flight_volume(tmp_path):
    drone, link, _ = drone_with(tmp_path)
    for action, cell in enumerate([(0, 0), (3, 3), (0, 3)]):
        assert drone.place(target(action, cell)).ok
    assert all(LAYOUT.in_flight_volume(p) for p in points(link))


def test_a_target_outside_the_flight_volume_is_refused_and_nothing_flies(tmp_path):
    drone, link, _ = drone_with(tmp_path)
    result = drone.place(m.DroneTarget(build_id="b", action_id=2, drop_m=(5.0, 0.1, 0.0)))
    assert not result.ok and "outside the flight volume" in result.error
    assert result.failure == m.Failure.FENCED and link.calls == []


def test_a_missed_catch_is_retried_and_a_block_that_never_comes_fails_clearly(tmp_path):
    drone, _link, network = drone_with(tmp_path, FakeDroneLink(layout=LAYOUT, misses=1))
    assert drone.place(target()).ok
    warning = "no block caught at supply slot 0 (try 1 of 3; hover thrust 36000, empty 36000)"
    assert ("drone", "warning", warning) in network.logs
    other = tmp_path / "other"
    other.mkdir()
    stubborn, _, _ = drone_with(other, FakeDroneLink(layout=LAYOUT, misses=9))
    failed = stubborn.place(target(5))
    assert not failed.ok and "caught no block at supply slots 0 and 1, 3 tries each" in failed.error
    assert failed.failure == m.Failure.NO_BLOCK
    assert "llmdrone drone refill" in failed.error
    assert stubborn.supply().next_slot == 2, "both slots tried count as used"


def test_a_slot_whose_block_is_never_caught_is_taken_for_empty_and_the_next_slot_is_tried(tmp_path):
    drone, link, network = drone_with(tmp_path, FakeDroneLink(layout=LAYOUT, misses=3))
    assert drone.place(target()).ok, "caught at slot 1"
    assert ("drone", "warning", "no block caught at supply slot 0: trying slot 1") in network.logs
    slot_1 = LAYOUT.supply_slot_m(1)
    assert any(p[:2] == slot_1[:2] for p in points(link)), "went to slot 1"
    (picked,) = [e for e in network.of(keys.DRONE_EVENT) if e.phase == "picked"]
    assert picked.position_m[:2] == slot_1[:2], "vision is told the block came from slot 1"
    assert drone.supply().next_slot == 2


def test_an_empty_supply_refuses_with_how_to_refill_and_a_refill_goes_on(tmp_path):
    layout = PadLayout(cells=4, supply_slots=2)
    drone, link, _ = drone_with(tmp_path, layout=layout)
    assert drone.place(target(0, (0, 0))).ok and drone.place(target(1, (1, 1))).ok
    flown = len(link.calls)
    empty = drone.place(target(2, (2, 2)))
    assert not empty.ok and empty.failure == m.Failure.SUPPLY, "the planner waits for a refill"
    assert "the supply is empty" in empty.error and "llmdrone drone refill" in empty.error
    assert len(link.calls) == flown, "nothing flew"
    assert drone.refill(m.SupplyRefill()).left == 2
    assert drone.place(target(2, (2, 2))).ok


def test_a_link_failure_fails_the_action_as_one_the_planner_sends_again(tmp_path):
    drone, _, _network = drone_with(tmp_path, FakeDroneLink(layout=LAYOUT, fail_on="takeoff"))
    result = drone.place(target())
    assert not result.ok and result.failure == m.Failure.LINK_LOST and result.error.startswith(LINK_LOST)
    assert drone.record.state("b/0")[0] == "failed"


def test_a_low_battery_keeps_the_drone_on_the_ground_until_a_fresh_one_is_in(tmp_path):
    drone, link, _ = drone_with(tmp_path, FakeDroneLink(layout=LAYOUT, battery_v=3.5))
    result = drone.place(target())
    assert not result.ok and result.failure == "battery", "the planner waits, and sends it again"
    assert "battery is low (3.50 V)" in result.error and "put in a fresh battery" in result.error
    assert "takeoff" not in [c[0] for c in link.calls]
    assert not drone.place(target()).ok, "still the old battery"
    link.battery_v = 4.2
    assert drone.place(target()).ok, "the same action flies once the battery is fresh"


def test_a_battery_that_runs_low_in_flight_lands_and_waits_for_a_fresh_one(tmp_path):
    link = FakeDroneLink(layout=LAYOUT)
    drone, _, network = drone_with(tmp_path, link)
    link_state = link.state

    def low_after_takeoff():
        link.battery_low = link.flying or link.battery_low
        return link_state()

    link.state = low_after_takeoff
    assert drone.place(target()).ok, "the action under way finishes"
    assert not link.flying and link.calls[-1][0] == "land"
    flown = len(link.calls)
    refused = drone.place(target(1, (2, 2)))
    assert not refused.ok and refused.failure == "battery" and "battery is low" in refused.error
    assert "takeoff" not in [c[0] for c in link.calls[flown:]]
    assert any(level == "warning" and "landing at home" in text for _, level, text in network.logs)
    link.state, link.battery_low, link.battery_v = link_state, False, 4.2
    assert drone.place(target(1, (2, 2))).ok, "a swap, and the build goes on"
    assert any("a fresh battery (4.20 V)" in text for _, _, text in network.logs)


def test_a_repeated_action_is_answered_from_the_record_and_not_flown_twice(tmp_path):
    drone, link, _ = drone_with(tmp_path)
    assert drone.place(target(1)).ok
    flown = len(link.calls)
    again, _, _ = drone_with(tmp_path, link)  # a restarted actor, the same record
    answer = again.place(target(1))
    assert answer.ok and answer.from_record and len(link.calls) == flown


def test_over_a_turned_pad_the_drone_turns_its_block_the_least_way_and_back_for_the_supply(tmp_path):
    drone, link, _ = drone_with(tmp_path)
    x, y = LAYOUT.cell_centre_m((1, 2))
    assert drone.place(m.DroneTarget(build_id="b", action_id=0, drop_m=(x, y, 0.0), drop_yaw_deg=110.0)).ok
    flown = [(c[1], c[2]) for c in link.calls if c[0] == "go_to"]
    over_cell = {yaw for (px, py, _), yaw in flown if math.hypot(px - x, py - y) < 1e-9}
    elsewhere = {yaw for (px, py, _), yaw in flown if math.hypot(px - x, py - y) > 0.02}
    assert over_cell == {20.0}, "a square block fits at any quarter turn: 110 degrees is 20"
    assert elsewhere == {0.0}, "square to the supply again for the next block"


def test_a_restarted_drone_flies_again_what_it_cut_short_before_the_drop_off(tmp_path):
    drone, _, _ = drone_with(tmp_path)
    drone.record.mark("b/4", "flying")
    drone.settle_record()
    assert drone.record.state("b/4")[0] == "aborted"


def test_a_drop_off_cut_short_with_the_block_still_held_is_flown_again(tmp_path):
    """The chaos run's defect: the drone actor was killed on its way to the cell, and its
    restart counted the block as placed while it still hung under the drone."""
    link = FakeDroneLink(layout=LAYOUT, held=True, flying=True, position_m=(0.0, 0.0, 0.1))
    drone, _, network = drone_with(tmp_path, link)
    drone.record.mark("b/3", "releasing")
    drone.settle_record()
    answer = drone.place(target(3))
    assert answer.ok and not answer.from_record, "flown again, not answered from the record"
    tx, ty, _ = LAYOUT.tray_m
    assert any(p[:2] == (tx, ty) for p in points(link)), "the held block went to the tray first"
    assert drone.record.slots_used() == 1, "the new flight took a fresh block"
    assert any("now in the tray" in text for _, _, text in network.logs)


def test_a_drop_off_cut_short_after_the_pad_took_the_block_counts_as_placed(tmp_path):
    link = FakeDroneLink(layout=LAYOUT, held=False, flying=True, position_m=(0.0, 0.0, 0.1))
    drone, _, _ = drone_with(tmp_path, link)
    drone.record.mark("b/3", "releasing")
    drone.settle_record()
    answer = drone.place(target(3))
    assert answer.ok and answer.from_record
    assert drone.record.slots_used() == 0, "nothing flown again"


def test_a_vehicle_found_in_the_air_leaves_its_block_in_the_tray_and_lands(tmp_path):
    link = FakeDroneLink(layout=LAYOUT, held=True, flying=True, position_m=(0.0, 0.0, 0.1))
    drone, _, _ = drone_with(tmp_path, link)
    drone.ready()
    tx, ty, _ = LAYOUT.tray_m
    assert any(p[:2] == (tx, ty) for p in points(link)), "it went to the tray"
    assert not link.held and not link.flying and link.calls[-1][0] == "land"


def test_cflibs_warning_for_each_packet_of_an_unknown_log_block_is_let_through_once_a_window():
    seen: list[str] = []
    logger = logging.getLogger("test.repeat-filter")
    logger.setLevel(logging.INFO)
    logger.propagate = False
    handler = logging.Handler()
    handler.emit = lambda record: seen.append(record.getMessage())
    logger.addHandler(handler)
    logger.addFilter(RepeatFilter(0.2))
    for _ in range(100):
        for block in (1, 2):
            logger.warning("Error no LogEntry to handle id=%d", block)
    logger.info("Have successfully started logging for id=%d", 1)
    logger.info("Have successfully started logging for id=%d", 1)
    time.sleep(0.3)
    logger.warning("Error no LogEntry to handle id=%d", 1)
    assert seen == [
        "Error no LogEntry to handle id=1",
        "Error no LogEntry to handle id=2",
        "Have successfully started logging for id=1",
        "Have successfully started logging for id=1",
        "Error no LogEntry to handle id=1",
    ]


def test_a_drone_that_settles_too_far_across_does_not_come_down_and_fails_clearly(tmp_path):
    """_settle used to return its error on a timeout, and the mission came down anyway, off target."""
    link = FakeDroneLink(layout=LAYOUT, across_m=0.012)
    drone, _, _ = drone_with(tmp_path, link)
    result = drone.place(target())
    assert not result.ok
    assert "did not settle over supply slot 0 within 8 mm in 3 tries (last 12.0 mm off)" in result.error
    cruise = PROFILES["paper"].cruise_z_m + link.rest_m
    assert all(p[2] >= cruise - 1e-9 for p in points(link)), "it never came down"
    assert not link.held


def test_a_drone_that_cannot_settle_over_its_cell_leaves_the_block_in_the_tray_to_fly_again(tmp_path):
    """It used to fail there with the block still under it, hovering over the pad."""
    link = FakeDroneLink(layout=LAYOUT, across_over_pad_m=0.012)
    drone, _, _ = drone_with(tmp_path, link)
    result = drone.place(target())
    assert not result.ok and result.failure == m.Failure.NOT_SETTLED, result.error
    assert "did not settle over the cell at" in result.error and "left its block in the tray" in result.error
    tx, ty, _ = LAYOUT.tray_m
    assert any(p[:2] == (tx, ty) for p in points(link)) and not link.held
    link.across_over_pad_m = 0.0  # the gust has passed
    assert drone.place(target()).ok, "the same action flies again"


def test_the_thrust_base_and_mass_are_the_vehicles_own(tmp_path):
    """A Crazyflie 2.1 Brushless hovers from 30000, not the 2.1's 36000, and weighs 39.3 g."""
    link = FakeDroneLink(layout=LAYOUT, params={"posCtlPid.thrustBase": 30000.0, "ctrlMel.mass": 0.0393})
    drone, _, _ = drone_with(tmp_path, link)
    drone.ready()
    expected = round(30000 * (1 + LAYOUT.block_kg / 0.0393 / 2))
    assert ("set_param", "posCtlPid.thrustBase", expected) in link.calls
    link.close()
    again, _, _ = drone_with(tmp_path, link)  # restarted: the vehicle holds the base it was given
    again.ready()
    assert link.calls[-1] == ("set_param", "posCtlPid.thrustBase", expected), "not raised twice"


def test_after_a_landing_the_lagging_flying_flag_does_not_skip_the_take_off(tmp_path):
    """The firmware says "flying" for 2 s after the motors stop: a drone that trusted it flew its
    first go_to off the floor, unarmed and unchecked."""
    link = FakeDroneLink(layout=LAYOUT, flying_lag=True)
    drone, _, _ = drone_with(tmp_path, link)
    assert drone.place(target()).ok
    drone._land()
    assert link.flying, "the flag still says flying"
    flown = len(link.calls)
    assert drone.place(target(1, (2, 2))).ok
    names = [c[0] for c in link.calls[flown:]]
    assert names.index("arm") < names.index("takeoff") < names.index("go_to"), names


def test_a_battery_that_runs_low_mid_flight_leaves_the_block_in_the_tray_and_lands(tmp_path):
    link = FakeDroneLink(layout=LAYOUT, fault=BatteryRanLow("the battery ran low in flight (3.15 V)"))
    link.fault_at_go_to = 6  # on the way to the cell, holding the block
    drone, _, _ = drone_with(tmp_path, link)
    result = drone.place(target())
    assert not result.ok and result.failure == "battery", "the planner waits for a fresh battery"
    assert "the battery ran low in flight (3.15 V)" in result.error and "tray" in result.error
    tx, ty, _ = LAYOUT.tray_m
    assert any(p[:2] == (tx, ty) for p in points(link)), "the block went to the tray"
    assert link.calls[-1][0] == "land" and not link.held


def test_positioning_lost_in_flight_lands_where_it_is_and_names_the_fault(tmp_path):
    fault = InFlightFault("the Lighthouse base stations went out of view in flight", land_in_place=True)
    link = FakeDroneLink(layout=LAYOUT, fault=fault, fault_at_go_to=3)
    drone, _, _ = drone_with(tmp_path, link)
    result = drone.place(target())
    assert not result.ok and "Lighthouse base stations went out of view" in result.error
    assert "landed where it was" in result.error and result.failure == m.Failure.FLIGHT_FAULT
    gone_to = len(points(link))
    assert link.calls[-1][0] == "land" and gone_to == 3, "straight down: no flight without positioning"
    assert drone.record.state("b/0")[0] == "failed"
