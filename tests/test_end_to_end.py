"""Every actor as its own process over Zenoh on loopback, building a design in the sim."""

import io
from pathlib import Path

import pytest
from mcap.reader import make_reader

from llmdrone.actors.registry import SIM_DEPLOYMENT
from llmdrone.actors.runtime import QueryError
from llmdrone.client import follow_build
from llmdrone.recorder.mcapfile import read_messages
from llmdrone.report import load_build
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from tests.conftest import (
    ROUTE_TIMEOUT_S,
    actor,
    free_endpoint,
    free_udp_port,
    llmdrone,
    llmdrone_up,
    recorded_so_far,
    wait_served,
    wait_until,
)

pytestmark = pytest.mark.integration

GARBAGE = b"\xc1 not msgpack"
LISTENERS = ("vision", "planner", "coordsync", "drone", "sim", "recorder")
"""Actors that receive at least one key, and so must survive garbage on it."""
GARBAGE_ROUNDS = 12


def put_garbage_on_every_key(cli, site: str) -> None:
    for topic in keys.TOPICS:
        key = topic.key(site)
        if topic.kind == "pub":
            cli.publish_bytes(key, GARBAGE)
            continue
        if topic.actor not in SIM_DEPLOYMENT:
            continue  # the camera, say, does not run here to answer its health queries
        wait_served(cli, key)  # an actor's token comes before its queryables
        errors = [r.err for r in cli.session.get(key, payload=GARBAGE, timeout=5) if r.ok is None]
        assert errors, f"garbage on {key} got no error answer"
        assert b"not a valid" in errors[0].payload.to_bytes()


def recorded_results(mcap: Path, scratch: Path) -> int:
    return sum(isinstance(msg, m.BuildResult) for msg in recorded_so_far(mcap, scratch))


@pytest.mark.timeout(240)
def test_build_with_a_misplacement_replans_and_records(tmp_path, site):
    endpoint = free_endpoint()
    mcap = tmp_path / "build.mcap"
    args = ("--grid", "4", "--misplace", "1", "--misplace-by", "0,1", "--record", str(mcap))
    complaints: dict[str, list[str]] = {}
    truth: list[m.SimTruth] = []

    def complain(log: m.LogMessage) -> None:
        if log.level == "warning":
            complaints.setdefault(log.actor, []).append(log.text)

    def silent() -> list[str]:
        return [a for a in LISTENERS if not any("not a valid" in t for t in complaints.get(a, []))]

    with llmdrone_up(endpoint, site, tmp_path / "logs", *args) as up, actor("cli", endpoint, site) as cli:
        assert cli.wait_for(SIM_DEPLOYMENT, 90) == []
        cli.subscribe([keys.LOGS[a] for a in LISTENERS], complain)
        cli.subscribe(keys.SIM_TRUTH, truth.append)
        # Garbage sent before an actor's subscription has crossed the router never reaches it,
        # and its warning is lost until the cli's own subscription has: send until each says so.
        for _ in range(GARBAGE_ROUNDS):
            put_garbage_on_every_key(cli, site)
            if wait_until(lambda: not silent(), 5):
                break
        assert not silent(), f"{silent()} said nothing of the garbage: {complaints}"
        assert up.poll() is None, "garbage stopped llmdrone up"

        out = io.StringIO()
        result = follow_build(cli, "a 3 by 1 rectangle", 4, out=out, timeout_s=180)
        assert up.poll() is None, "llmdrone up exited during the build"
        second_plans: list[m.Plan] = []
        cli.subscribe(keys.PLANNER_PLAN, second_plans.append)
        second = follow_build(cli, "a 1 by 1 square at (3, 3)", 4, out=io.StringIO(), timeout_s=120)
        assert wait_until(lambda: truth and (3, 3) in truth[-1].blocks_on_pad, ROUTE_TIMEOUT_S)
        assert wait_until(lambda: recorded_results(mcap, tmp_path) == 2, ROUTE_TIMEOUT_S), (
            "the recorder has both builds' results"
        )

    assert result.ok, result.error
    assert result.misplaced == 1 and result.replans >= 1
    assert result.first_target == [(0, 1), (1, 1), (2, 1)]
    assert result.final_target == [(0, 2), (1, 2), (2, 2)], "the offline replan shifts up one"
    assert result.final_cells == result.final_target
    assert result.iou_final == 1.0
    assert truth[-1].blocks_on_pad == sorted([*result.final_cells, (3, 3)]), "vision and the sim disagree"
    assert "replan 1" in out.getvalue()
    assert second.ok and second.final_cells == [(3, 3)] and second.misplaced == 0
    assert second_plans[0].occupied == result.final_cells, "the planner knows the first build's blocks"

    with mcap.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts: dict[str, int] = {}
        plans = []
        for schema, channel, message in reader.iter_messages():
            counts[schema.name] = counts.get(schema.name, 0) + 1
            if channel.metadata.get("derived") == "true" or schema.name == "foxglove.CompressedImage":
                continue  # views, and camera frames, stored as images (test_recorder reads those)
            topic = keys.topic_of(channel.topic)
            assert topic is not None and channel.metadata["key_expr"] == channel.topic
            decoded = codec.from_json(message.data, topic.message)
            if isinstance(decoded, m.Plan):
                plans.append(decoded)
    assert summary is not None and summary.statistics.message_count == sum(counts.values())
    assert counts["foxglove.CompressedImage"] > 10 and "llmdrone.Frame" not in counts, (
        "frames once, as images"
    )
    assert counts["foxglove.SceneUpdate"] == len(plans) + result.placed + second.placed
    assert counts["llmdrone.Observation"] == result.placed + second.placed
    assert counts["llmdrone.BuildResult"] == 2
    assert counts["llmdrone.LlmExchange"] == len(plans), "every plan's prompt and answer is recorded"
    first_build = [p for p in plans if p.build_id == result.build_id]
    assert [p.revision for p in first_build] == list(range(len(first_build))) and len(first_build) >= 2
    assert first_build[-1].target == result.final_target


@pytest.mark.timeout(300)
def test_demo_without_replanning_builds_the_first_plan_and_says_so(tmp_path, site):
    """The paper's comparison: the sim drops the first block a cell too high, and with replanning
    off the build flies the first plan's cells as they are, and reports the pad's IoU against it."""
    run = llmdrone(
        "demo", "a 3 by 1 rectangle", "--grid", "4", "--no-replan", "--runs", str(tmp_path), "--site", site,
        "--listen-router", free_endpoint(), "--crtp-port", str(free_udp_port()), timeout=280,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "offline planner, replanning off" in run.stdout and "replanning was off" in run.stdout
    assert "final IoU: 0.500" in run.stdout, "(0, 2), (1, 1), (2, 1) against (0, 1), (1, 1), (2, 1)"
    (folder,) = tmp_path.iterdir()
    record = load_build(folder / "build.mcap")
    assert [p.revision for p in record.plans] == [0], "no replan"
    placed = {}
    for _, trace, _ in read_messages(folder / "build.mcap", keys.TRACES["coordsync"]):
        assert isinstance(trace, m.QueryRecord)
        request = codec.from_json(trace.request.encode(), m.PlaceRequest)
        placed.setdefault(request.action_id, request.cell)
    assert list(placed.values()) == record.plans[0].new == [(0, 1), (1, 1), (2, 1)]
    assert [o.cell for o in record.observations] == [(0, 2), (1, 1), (2, 1)]
    result = record.result
    assert result is not None and result.misplaced == 1 and result.replans == 0 and not result.replanning
    assert "replanning was off" in (folder / "report.md").read_text()


def test_build_fails_clearly_without_a_planner(router, site):
    with actor("cli", router, site) as cli:
        cli_wait = cli.wait_for(["planner"], 0.5)
        assert cli_wait == ["planner"]
        with pytest.raises(QueryError):
            cli.query(keys.PLANNER_BUILD, m.DesignRequest(build_id="b", text="x", grid=3), timeout_s=1)
