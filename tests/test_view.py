"""The live Foxglove view, `llmdrone view`, as its own process over Zenoh on loopback: a client of
the Foxglove WebSocket protocol (tests/foxglove_client.py) watches a simulated build, the live
views are the recording's, and with no client the view subscribes to nothing on the bus."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from websockets.sync.client import connect

from llmdrone.actors.registry import SIM_DEPLOYMENT
from llmdrone.actors.runtime import zenoh_config
from llmdrone.client import follow_build
from llmdrone.recorder.foxglove import CAMERA_CHANNELS, SITE_CHANNELS
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import (
    ROUTE_TIMEOUT_S,
    actor,
    free_endpoint,
    llmdrone_up,
    recorded_so_far,
    wait_heard,
    wait_until,
)
from tests.foxglove_client import SUBPROTOCOLS, FoxgloveClient, decode

LAYOUT = Path(__file__).parent.parent / "deploy" / "foxglove-layout.json"


def free_tcp_port() -> int:
    return int(free_endpoint().rsplit(":", 1)[1])


@contextmanager
def view_process(endpoint: str, site: str, log: Path) -> Iterator[str]:
    """`llmdrone view` in a process of its own on a free port; yields its URL, read from its log."""
    port = free_tcp_port()
    command = [sys.executable, "-m", "llmdrone", "view", "--connect", endpoint, "--site", site]
    with log.open("wb") as out:
        process = subprocess.Popen([*command, "--port", str(port), "--grid", "4"], stdout=out, stderr=out)
    try:
        assert wait_until(lambda: "view ready" in log.read_text() or process.poll() is not None, 60)
        assert process.poll() is None, log.read_text()
        text = log.read_text()
        assert f"connect Foxglove to ws://127.0.0.1:{port}" in text
        assert f"ssh -L {port}:127.0.0.1:{port} " in text, "the startup log says how to reach it safely"
        yield f"ws://127.0.0.1:{port}"
    finally:
        process.send_signal(signal.SIGTERM)
        assert process.wait(30) == 0, log.read_text()


@dataclass
class Watched:
    recording: Path
    live: dict[str, list[bytes]]
    """Each live channel's messages as the client got them, by topic."""
    decoded: dict[str, list[dict]]
    result: m.BuildResult
    site: str


def topics(site: str) -> dict[str, str]:
    return {
        "image": f"/{site}/camera/sim/image",
        "overlay": f"/{site}/camera/sim/pad",
        "plan": f"/{site}/scene/plan",
        "observed": f"/{site}/scene/observed",
        "tf": f"/{site}/tf",
        "log": f"/{site}/log",
        "progress": f"/{site}/progress",
        "drone": f"/{site}/drone",
    }


@pytest.fixture(scope="module")
def watched(tmp_path_factory: pytest.TempPathFactory) -> Watched:
    """A simulated build with a misplacement, recorded, and watched live by a Foxglove client."""
    tmp = tmp_path_factory.mktemp("watched")
    endpoint, site = free_endpoint(), "view" + os.urandom(3).hex()
    path = tmp / "build.mcap"
    args = ("--grid", "4", "--misplace", "1", "--misplace-by", "0,1", "--record", str(path))
    with (
        llmdrone_up(endpoint, site, tmp / "logs", *args),
        actor("cli", endpoint, site) as cli,
        view_process(endpoint, site, tmp / "view.log") as url,
        FoxgloveClient(url) as client,
    ):
        assert cli.wait_for(SIM_DEPLOYMENT, 90) == []
        wanted = list(topics(site).values())
        assert client.wait_for(wanted) == []
        client.subscribe(wanted)  # what is kept comes to a late subscription too: nothing to wait for
        result = follow_build(cli, "a 3 by 1 rectangle", 4, timeout_s=180)
        progress = topics(site)["progress"]

        def ended() -> bool:
            """The client has the build's last progress, and the recorder every progress the
            client has."""
            shown = client.data(progress)
            if not shown or client.decode(progress, shown[-1])["phase"] != "done":
                return False
            return sum(isinstance(msg, m.BuildProgress) for msg in recorded_so_far(path, tmp)) == len(shown)

        assert wait_until(ended, ROUTE_TIMEOUT_S), "the client and the recorder have the whole build"
        live = {topic: client.data(topic) for topic in wanted}
        decoded = {
            topic: [client.decode(topic, data) for data in live[topic][-3 if "image" in topic else 0 :]]
            for topic in wanted
        }
    assert result.ok and result.replans == 1
    return Watched(path, live, decoded, result, site)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_a_client_sees_the_camera_and_the_scene_of_a_build(watched: Watched) -> None:
    t, result = topics(watched.site), watched.result
    assert len(watched.live[t["image"]]) > 30, "frames while the build ran"
    image = watched.decoded[t["image"]][-1]
    assert image["format"] == "jpeg" and image["frame_id"] == "sim"
    jpeg = np.frombuffer(base64.b64decode(image["data"]), np.uint8)
    picture = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
    assert picture is not None and picture.shape == (720, 1280, 3)
    assert watched.decoded[t["overlay"]], "vision's pad outline over the image"

    plans = watched.decoded[t["plan"]]
    cubes = [len(p["entities"][0]["cubes"]) for p in plans]
    assert cubes[-1] == len(result.final_target) and len(plans) >= 1 + result.replans
    (last,) = watched.decoded[t["observed"]][-1]["entities"]
    assert last["frame_id"] == "pad" and len(last["cubes"]) == result.placed
    frames_seen = {tf["child_frame_id"] for tf in watched.decoded[t["tf"]]}
    assert {"pad", "tag0", "tag3", "drone", "drone_truth", "camera_sim"} <= frames_seen
    assert {log["name"] for log in watched.decoded[t["log"]]} >= {"planner", "drone"}
    assert [p["phase"] for p in watched.decoded[t["progress"]]][-1] == "done"
    assert max(d["battery_v"] for d in watched.decoded[t["drone"]]) > 3.0, "the drone's battery"


def recorded(path: Path, topic: str) -> list[tuple[bytes, dict]]:
    """A recorded channel's messages, each as it is and decoded with the file's own schema."""
    with path.open("rb") as f:
        records = list(make_reader(f).iter_messages(topics=[topic]))
    schemas = [schema for schema, _, _ in records if schema is not None]
    assert len(schemas) == len(records), f"{topic} has messages with no schema"
    return [
        (message.data, decode(schema.name, schema.encoding, schema.data, message.data))
        for schema, (_, _, message) in zip(schemas, records, strict=True)
    ]


def without_stamps(scene: dict) -> dict:
    return {**scene, "entities": [{**e, "timestamp": None} for e in scene["entities"]]}


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_the_live_views_are_the_recordings_views(watched: Watched) -> None:
    t = topics(watched.site)
    for name in ("observed", "progress"):  # views of kept messages, stamped by the messages
        live, file = watched.live[t[name]], [data for data, _ in recorded(watched.recording, t[name])]
        assert live and live == file, f"{name}: the live channel and the file's differ"
    live_plans = [without_stamps(p) for p in watched.decoded[t["plan"]]]
    file_plans = [without_stamps(plan) for _, plan in recorded(watched.recording, t["plan"])]
    assert live_plans == file_plans, "the plans' cubes, stamped when each side heard the plan"
    # The drone's transforms come from streams that drop under load, in the recorder or the view.
    flown = [d for d, tf in zip(watched.live[t["tf"]], watched.decoded[t["tf"]], strict=True)
             if tf["child_frame_id"] in ("drone", "drone_truth")]  # fmt: skip
    in_file = {data for data, _ in recorded(watched.recording, t["tf"])}
    assert len(flown) > 20 and sum(d in in_file for d in flown) >= 0.8 * len(flown)


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_with_no_client_the_view_subscribes_to_nothing(router: str, site: str, tmp_path: Path) -> None:
    session = zenoh.open(zenoh_config(connect=[router]))
    publishers = {t.key(site): session.declare_publisher(t.key(site)) for t in keys.TOPICS if t.kind == "pub"}

    def listened() -> set[str]:
        # zenoh's stub calls matching_status a bool; it is a MatchingStatus, whose truth is always True
        return {key for key, p in publishers.items() if p.matching_status.matching}  # type: ignore[attr-defined]

    frames = keys.CAMERA_FRAME.key(site)
    try:
        with view_process(router, site, tmp_path / "view.log") as url:
            assert not wait_until(listened, 2.0), "a view with no client listens to nothing"
            with FoxgloveClient(url) as client:
                image = f"/{site}/camera/sim/image"
                assert client.wait_for([image], ROUTE_TIMEOUT_S) == []
                assert not wait_until(listened, 1.0), "a connected client that shows nothing costs nothing"
                client.subscribe([image])
                assert wait_until(lambda: listened() == {frames}, ROUTE_TIMEOUT_S), listened()
                client.unsubscribe([image])
                assert wait_until(lambda: listened() == set(), ROUTE_TIMEOUT_S), listened()
                client.subscribe([f"/{site}/scene/plan", image])
                assert wait_until(
                    lambda: listened() == {frames, keys.PLANNER_PLAN.key(site)}, ROUTE_TIMEOUT_S
                )
            assert wait_until(lambda: listened() == set(), ROUTE_TIMEOUT_S), (
                "a client that leaves takes its subscriptions"
            )
    finally:
        session.close()


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_client_that_stops_reading_slows_nothing_and_still_gets_the_plan(
    router: str, site: str, tmp_path: Path
) -> None:
    frame = m.Frame(
        stamp_ns=1,
        camera="sim",
        seq=0,
        format="jpeg",
        width_px=1280,
        height_px=720,
        data=memoryview(bytes(200_000)),
    )
    plan = m.Plan(build_id="b", revision=0, title="t", grid=4, new=[(1, 1)], existing_used=[])
    heard: list[m.Frame] = []
    with (
        view_process(router, site, tmp_path / "view.log") as url,
        actor("sim", router, site) as sim,
        actor("planner", router, site) as planner,
        actor("vision", router, site) as other,
        connect(url, subprotocols=SUBPROTOCOLS, proxy=None, max_size=None) as stalled,
    ):
        other.subscribe(keys.CAMERA_FRAME, heard.append, queue_size=4)
        wait_heard(sim, keys.CAMERA_FRAME.key(site))
        channels: dict[str, int] = {}
        while len(channels) < 2:
            message = json.loads(stalled.recv(timeout=10))
            channels.update({c["topic"]: c["id"] for c in message.get("channels", [])})
        wanted = [channels[f"/{site}/camera/sim/image"], channels[f"/{site}/scene/plan"]]
        stalled.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in wanted]})
        )
        wait_heard(planner, keys.PLANNER_PLAN.key(site))  # the view's, for this client alone
        # From now on the client reads nothing: its socket fills, then its outbox in the view.
        start, sent = time.monotonic(), 0
        while time.monotonic() - start < 6.0:  # 180 frames, within the view's backlog for a client
            sim.publish(keys.CAMERA_FRAME, msgspec.structs.replace(frame, seq=sent))
            if sent == 30:
                planner.publish(keys.PLANNER_PLAN, plan)
            sent += 1
            time.sleep(max(0.0, start + sent / 30 - time.monotonic()))
        assert len(heard) >= 0.9 * sent, (
            f"the bus slowed: another subscriber heard {len(heard)} of {sent} frames"
        )
        subscriptions: list[int] = []
        with contextlib.suppress(TimeoutError):
            while True:
                data = stalled.recv(timeout=2)
                if isinstance(data, bytes):
                    subscriptions.append(struct.unpack_from("<BI", data)[1])
    assert wanted[1] in subscriptions, "the plan reached the client that fell behind"


def test_the_layout_shows_channels_the_view_serves() -> None:
    served = {c.topic("local") for c in SITE_CHANNELS} | {c.topic("local", "sim") for c in CAMERA_CHANNELS}
    found: set[str] = set()

    def walk(node: object) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(k)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
        elif isinstance(node, str) and node.startswith("/local/"):
            found.add(node.split(".")[0])

    layout = json.loads(LAYOUT.read_text())
    walk(layout["configById"])
    assert found and found <= served, f"the layout names channels the view does not serve: {found - served}"
    panels = {panel.split("!")[0] for panel in layout["configById"]}
    assert {"Image", "3D", "RosOut", "RawMessages"} <= panels, "camera, 3D scene, log and progress panels"
