"""Recording a simulated build, then reading it back: replay byte for byte, replay with a live
vision actor, an independent JavaScript reader, reports, and damaged files."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.writer import Writer

from llmdrone.actors.registry import SIM_DEPLOYMENT
from llmdrone.client import follow_build
from llmdrone.recorder.mcapfile import RecordingError, read_messages
from llmdrone.recorder.recover import recover
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from tests.conftest import (
    ROUTE_TIMEOUT_S,
    actor,
    free_endpoint,
    llmdrone,
    llmdrone_up,
    recorded_so_far,
    wait_heard,
    wait_routed,
    wait_until,
)
from tests.slowlink import SlowLink

pytestmark = pytest.mark.integration

FOXGLOVE_FIELDS = {
    "foxglove.CompressedImage": ["timestamp", "frame_id", "data", "format"],
    "foxglove.Log": ["timestamp", "level", "message", "name", "file", "line"],
    "foxglove.FrameTransform": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    "foxglove.SceneUpdate": ["deletions", "entities"],
}
BUILD_TOPICS = (
    "planner/plan",
    "planner/progress",
    "planner/result",
    "planner/llm",
    "vision/observation",
    "drone/event",
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One simulated build with a misplacement, recorded, with the raw wire bytes seen on the bus."""
    tmp = tmp_path_factory.mktemp("recorded")
    endpoint, site = free_endpoint(), "rec" + os.urandom(3).hex()
    path = tmp / "build.mcap"
    wire: list[tuple[str, bytes]] = []
    args = ("--grid", "4", "--misplace", "1", "--misplace-by", "0,1", "--record", str(path))
    with llmdrone_up(endpoint, site, tmp / "logs", *args), actor("cli", endpoint, site) as cli:
        assert cli.wait_for(SIM_DEPLOYMENT, 90) == []
        cli.subscribe_raw(f"llmdrone/{site}/**", wire.append)
        wait_routed(endpoint, keys.PLANNER_PLAN.key(site))
        result = follow_build(cli, "a 3 by 1 rectangle", 4, timeout_s=180)
        assert wait_until(lambda: by_key(wire, "planner/result"), ROUTE_TIMEOUT_S)
        assert wait_until(
            lambda: any(isinstance(msg, m.BuildResult) for msg in recorded_so_far(path, tmp)), ROUTE_TIMEOUT_S
        ), "the recorder has the build's result"
    assert result.ok and result.replans == 1
    return path, wire, result


def by_key(samples, topic: str) -> list[bytes]:
    return [payload for key, payload in samples if key.endswith("/" + topic)]


@pytest.mark.timeout(120)
def test_replay_at_10x_is_byte_faithful(recorded, router, site):
    path, wire, _ = recorded
    seen: list[tuple[str, bytes]] = []
    recorded_site = next(k for k, _ in wire).split("/")[1]
    with actor("cli", router, recorded_site) as listener:
        listener.subscribe_raw(f"llmdrone/{recorded_site}/**", seen.append, queue_size=100_000)
        wait_routed(router, keys.PLANNER_PLAN.key(recorded_site))
        start = time.monotonic()
        done = llmdrone("replay", str(path), "--rate", "10", "--connect", router)
        elapsed = time.monotonic() - start
        assert done.returncode == 0, done.stderr
        assert wait_until(
            lambda: all(len(by_key(seen, t)) >= len(by_key(wire, t)) for t in BUILD_TOPICS), ROUTE_TIMEOUT_S
        )
    recorded_span = [t for _, _, t in read_messages(path)]
    assert elapsed < (recorded_span[-1] - recorded_span[0]) / 1e9 / 2, (
        "10x must be much faster than real time"
    )
    for topic in BUILD_TOPICS:
        assert by_key(seen, topic) == by_key(wire, topic), f"{topic} differs from the wire"
    # Frames are samples: their publishers drop them under load rather than hold the bus back
    # (only what is kept blocks), so the recorder, this listener and the replay may each miss a
    # few on a busy machine. Every replayed frame must be one the file holds, byte for byte, and
    # most of the wire's frames must be in the file and come back out of it.
    wire_frames, replayed = set(by_key(wire, "camera/frame")), set(by_key(seen, "camera/frame"))
    in_file = {codec.encode(msg) for _, msg, _ in read_messages(path) if isinstance(msg, m.Frame)}
    assert replayed <= in_file, "a replayed frame differs from every frame in the file"
    assert len(in_file & wire_frames) >= len(wire_frames) / 2, "the file lost most frames"
    assert len(replayed) >= len(in_file) / 2, f"{len(replayed)} of {len(in_file)} frames replayed"


@pytest.mark.timeout(180)
def test_replace_vision_gives_the_same_observations(recorded, tmp_path):
    path, _, result = recorded
    done = llmdrone(
        "replay",
        str(path),
        "--rate",
        "4",
        "--replace",
        "vision",
        "--compare",
        "--listen-router",
        free_endpoint(),
        "--log-dir",
        str(tmp_path),
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert (
        f"vision/observation: {result.placed} recorded, {result.placed} live, 0 differ: same" in done.stdout
    )


@pytest.mark.timeout(180)
def test_replace_planner_reruns_the_build_from_the_recorded_commands(recorded, tmp_path):
    """The recording holds the build request and every placement with its reply (query traces):
    a live planner gets the request, its placements are answered from the record, and it plans and
    places the same way."""
    path, _, _ = recorded
    done = llmdrone(
        "replay", str(path), "--rate", "4", "--replace", "planner", "--compare",
        "--listen-router", free_endpoint(), "--log-dir", str(tmp_path),
    )  # fmt: skip
    assert "planner/plan:" in done.stdout, done.stdout + done.stderr
    lines = {line.split(":")[0]: line for line in done.stdout.splitlines() if ": " in line}
    assert lines["planner/plan"].endswith("same"), done.stdout
    assert lines["planner/result"].startswith("planner/result: 1 recorded, 1 live"), done.stdout
    assert "answered with an error" not in done.stderr


def test_replay_filters_and_window(recorded, router):
    path, _, _ = recorded
    done = llmdrone(
        "replay",
        str(path),
        "--rate",
        "50",
        "--connect",
        router,
        "--include",
        "llmdrone/*/planner/**",
        "--exclude",
        "llmdrone/*/planner/progress",
    )
    assert done.returncode == 0, done.stderr
    plans_and_more = sum(1 for k, _, _ in read_messages(path) if "/planner/" in k and "progress" not in k)
    assert f"published {plans_and_more} messages" in done.stdout
    short = llmdrone(
        "replay", str(path), "--rate", "50", "--connect", router, "--start-offset", "1", "--duration", "2"
    )
    count = int(short.stdout.split("published ")[1].split()[0])
    assert 0 < count < plans_and_more + 100


@pytest.mark.timeout(180)
def test_the_javascript_mcap_library_reads_and_validates_everything(recorded, tmp_path):
    path, _, _ = recorded
    if shutil.which("npm") is None or shutil.which("node") is None:
        pytest.skip("node and npm are needed for the JavaScript reader")
    js = Path(__file__).parent / "js"
    work = tmp_path / "js"
    shutil.copytree(js, work)
    installed = subprocess.run(
        ["npm", "install", "--no-audit", "--no-fund", "--silent"],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert installed.returncode == 0, installed.stderr
    checked = subprocess.run(
        ["node", "check_mcap.js", str(path), json.dumps(FOXGLOVE_FIELDS)],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert checked.returncode == 0, checked.stderr
    summary = json.loads(checked.stdout)
    assert summary["invalid"] == [] and summary["wrongFields"] == []
    for name in FOXGLOVE_FIELDS:
        assert summary["counts"].get(name, 0) > 0, f"no {name} messages"
    frames = [msg for k, msg, _ in read_messages(path) if k.endswith("camera/frame")]
    assert "llmdrone.Frame" not in summary["counts"], "frames are stored once, as images"
    assert summary["counts"]["foxglove.CompressedImage"] == len(frames)
    assert summary["imageBytes"] == sum(len(frame.data) for frame in frames)


def test_inspect_and_report(recorded, tmp_path):
    path, _, result = recorded
    info = llmdrone("inspect", str(path))
    assert info.returncode == 0, info.stderr
    assert "foxglove.CompressedImage" in info.stdout and "foxglove.SceneUpdate" in info.stdout
    assert "llmdrone.Frame" not in info.stdout and "zstd" in info.stdout
    png = tmp_path / "r.png"
    report = llmdrone("report", str(path), "-o", str(png))
    assert report.returncode == 0, report.stderr
    text = png.with_suffix(".md").read_text()
    assert "## Replan 1: block meant for (0, 1) landed in (0, 2)" in text
    assert f"final IoU against the last plan: {result.iou_final:.3f}" in text
    assert f"final whole-pad check: {result.final_check}" in text and "agreed" in result.final_check
    assert text.count("drone picked") == result.placed and text.count("vision saw the block") == result.placed


def test_bad_files_give_clear_errors(recorded, tmp_path):
    path, _, _ = recorded
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("just some text")
    unknown = tmp_path / "unknown.mcap"
    with unknown.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("acme.Widget", "jsonschema", b"{}")
        channel = writer.register_channel("acme/widgets", "json", schema)
        writer.add_message(channel, 1, b"{}", 1)
        writer.finish()
    for command in ("inspect", "report", "replay"):
        for bad, words in ((truncated, "record recover"), (not_mcap, "not a readable recording")):
            done = llmdrone(
                command, str(bad), *(["--connect", free_endpoint()] if command == "replay" else [])
            )
            assert done.returncode == 2, (command, bad, done.stdout)
            assert words in done.stderr, (command, bad, done.stderr)
    assert "holds no build" in llmdrone("report", str(unknown)).stderr
    assert "nothing to play" in llmdrone("replay", str(unknown), "--connect", free_endpoint()).stderr


@pytest.mark.timeout(120)
def test_a_recorder_killed_mid_build_leaves_a_recoverable_file(tmp_path, site):
    endpoint = free_endpoint()
    path = tmp_path / "killed.mcap"
    with (
        llmdrone_up(endpoint, site, tmp_path / "logs", "--actors", "sim", "--grid", "4"),
        actor("cli", endpoint, site) as cli,
    ):
        assert cli.wait_for(["sim"], 60) == []
        recorder = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "llmdrone",
                "record",
                "-o",
                str(path),
                "--connect",
                endpoint,
                "--site",
                site,
            ]
        )
        assert cli.wait_for(["recorder"], 60) == []
        assert wait_until(
            lambda: sum(isinstance(x, m.Frame) for x in recorded_so_far(path, tmp_path)) >= 10, 60
        )
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(10)
    with pytest.raises(RecordingError, match="record recover"):
        list(read_messages(path))
    fixed = tmp_path / "fixed.mcap"
    result = recover(path, fixed)
    assert result.messages > 10, "frames from the seconds before the kill"
    assert result.error
    frames = [m for k, m, _ in read_messages(fixed) if k.endswith("camera/frame")]
    assert len(frames) >= 10
    from mcap.reader import make_reader

    with fixed.open("rb") as f:
        assert "llmdrone" in {r.name for r in make_reader(f).iter_metadata()}, "metadata survives recovery"
    done = llmdrone("record", "recover", str(path), "-o", str(tmp_path / "again.mcap"))
    assert done.returncode == 0 and f"recovered {result.messages} messages" in done.stdout


def test_compare_names_what_differs():
    from llmdrone.recorder.replay import Item, compare
    from llmdrone.schemas import messages as msgs

    def seen(cell, stamp, block_px=1727):
        return Item(
            0,
            "llmdrone/s/vision/observation",
            msgs.Observation(
                build_id="b", action_id=0, stamp_ns=stamp, pad_found=True, cell=cell, changed_px=50,
                block_px=block_px,
            ),
        )  # fmt: skip

    # Timing, and a block's image area from whichever pad pose was the latest, are not decisions.
    assert compare([seen((1, 1), 1)], [seen((1, 1), 2, block_px=1726)]) == [
        "vision/observation: 1 recorded, 1 live, 0 differ: same"
    ]
    lines = compare([seen((1, 1), 1)], [seen((2, 1), 1)])
    assert lines[0].endswith("1 differ: DIFFERENT") and "(1, 1), (2, 1)" in lines[1]


@pytest.mark.parametrize(
    "delays",
    [(0.0, 0.0), (1.5, 0.0), (0.0, 1.5)],
    ids=["loopback", "slow-declarations", "slow-deliveries"],
)
def test_pause_and_step(router, site, delays):
    """Paused, replay plays nothing; a step plays one message; resumed, the rest. Also where the
    listener's link to the router holds everything back for 1.5 s (as a busy machine can), which
    a wait of a fixed time for the subscription, or a look at what arrived after the listener
    closed, gets wrong."""
    import threading

    from llmdrone.recorder.replay import Controls, Item, Options, play
    from llmdrone.schemas import keys as k
    from llmdrone.schemas import messages as msgs

    got: list[bytes] = []
    items = [
        Item(
            i * 1_000_000,
            k.PLANNER_PLAN.key(site),
            msgs.Plan(build_id="b", revision=i, title="t", grid=3, new=[], existing_used=[]),
        )
        for i in range(3)
    ]
    controls = Controls()
    controls.paused.set()
    up_s, down_s = delays
    with (
        SlowLink(router, up_s=up_s, down_s=down_s) as link,
        actor("cli", link.endpoint, site) as listener,
        actor("replay", router, site) as player,
    ):
        listener.subscribe_raw(k.PLANNER_PLAN.key(site), lambda s: got.append(s[1]))
        wait_heard(player, k.PLANNER_PLAN.key(site))
        worker = threading.Thread(target=play, args=(player, items, Options(), controls))
        worker.start()
        assert not wait_until(lambda: got, up_s + down_s + 1.0), "nothing plays while paused"
        controls.steps.release()
        assert wait_until(lambda: len(got) == 1, ROUTE_TIMEOUT_S)
        assert not wait_until(lambda: len(got) > 1, down_s + 1.0), "a step plays exactly one message"
        controls.paused.clear()
        worker.join(ROUTE_TIMEOUT_S)
        assert not worker.is_alive()
        assert wait_until(lambda: len(got) == 3, ROUTE_TIMEOUT_S), "resumed, it plays the rest"


@pytest.mark.timeout(120)
def test_replay_at_full_speed_loses_nothing_a_publisher_keeps(recorded, router):
    """Played with no spacing at all, the frames come in a burst that fills the send queue: the
    frames may be dropped, as their publishers drop them, but what the recording's publishers
    keep (plans, progress, observations, events) must all arrive, as it did on the wire."""
    path, wire, _ = recorded
    seen: list[tuple[str, bytes]] = []
    recorded_site = next(k for k, _ in wire).split("/")[1]
    with actor("cli", router, recorded_site) as listener:
        listener.subscribe_raw(f"llmdrone/{recorded_site}/**", seen.append, queue_size=100_000)
        wait_routed(router, keys.PLANNER_PLAN.key(recorded_site))
        done = llmdrone("replay", str(path), "--rate", "100000", "--connect", router)
        assert done.returncode == 0, done.stderr
        wait_until(lambda: all(len(by_key(seen, t)) >= len(by_key(wire, t)) for t in BUILD_TOPICS), 10)
    for topic in BUILD_TOPICS:
        assert by_key(seen, topic) == by_key(wire, topic), (
            f"{topic}: {len(by_key(seen, topic))} of {len(by_key(wire, topic))} arrived"
        )
