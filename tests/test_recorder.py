"""The recorder as its own process, camera frames stored once, and reports read back from its
files."""

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from mcap.writer import Writer

from llmdrone import deployment
from llmdrone.actors.runtime import Actor
from llmdrone.recorder.foxglove import bus_schema
from llmdrone.recorder.mcapfile import McapRecorder, RecordingError, read_messages, summary
from llmdrone.recorder.replay import Options, load
from llmdrone.report import load_build, write_report
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from tests.conftest import (
    ROUTE_TIMEOUT_S,
    actor,
    actor_pid,
    free_endpoint,
    llmdrone,
    recorded_so_far,
    wait_heard,
    wait_until,
)
from tests.foxglove_client import protobuf_type

PLAN0 = m.Plan(build_id="b1", revision=0, title="bar", grid=4, new=[(0, 1), (1, 1)], existing_used=[])
PLAN1 = m.Plan(
    build_id="b1",
    revision=1,
    title="bar",
    grid=4,
    new=[(1, 2)],
    existing_used=[(0, 2)],
    occupied=[(0, 2)],
    cause="block meant for (0, 1) landed in (0, 2)",
)
RESULT = m.BuildResult(
    build_id="b1",
    ok=True,
    request="a bar",
    grid=4,
    first_target=[(0, 1), (1, 1)],
    final_target=[(0, 2), (1, 2)],
    final_cells=[(0, 2), (1, 2)],
    placed=2,
    misplaced=1,
    replans=1,
    iou_first=0.0,
    iou_final=1.0,
    elapsed_s=9.0,
    final_pad=[m.CellState(cell=(0, 2), height=1), m.CellState(cell=(1, 2), height=2)],
    final_check="vision's view of the whole pad agreed",
)


@contextmanager
def recorder_process(path: Path, router: str, site: str) -> Iterator[None]:
    """`llmdrone record` in a process of its own, stopped with SIGTERM, as a service manager would."""
    process = subprocess.Popen(
        [sys.executable, "-m", "llmdrone", "record", "-o", str(path), "--connect", router, "--site", site]
    )
    try:
        yield
    finally:
        process.send_signal(signal.SIGTERM)
        assert process.wait(30) == 0


@pytest.mark.timeout(90)
@pytest.mark.integration
def test_record_writes_every_message_and_closes_on_sigterm(router, site, tmp_path):
    path = tmp_path / "rec.mcap"
    warnings: list[m.LogMessage] = []
    undeclared = f"llmdrone/{site}/planner/undeclared"
    with (
        recorder_process(path, router, site),
        actor("planner", router, site) as planner,
        actor("cli", router, site) as cli,
    ):
        cli.subscribe(keys.LOGS["recorder"], lambda log: log.level == "warning" and warnings.append(log))
        assert planner.wait_for(["recorder"], 60) == []
        for key in (keys.PLANNER_PLAN.key(site), keys.PLANNER_RESULT.key(site), undeclared):
            wait_heard(planner, key)
        for msg, topic in (
            (PLAN0, keys.PLANNER_PLAN),
            (PLAN1, keys.PLANNER_PLAN),
            (RESULT, keys.PLANNER_RESULT),
        ):
            planner.publish(topic, msg)
        planner.publish_bytes(keys.PLANNER_PLAN.key(site), b"garbage")
        planner.publish_bytes(undeclared, b"x")
        # The recorder takes samples in the order they were published: once it has said what it
        # makes of the last, it has written the rest.
        assert wait_until(lambda: any(undeclared in w.text for w in warnings), ROUTE_TIMEOUT_S)
    recorded = [(k, msg) for k, msg, _ in read_messages(path)]
    assert (keys.PLANNER_PLAN.key(site), PLAN0) in recorded
    assert (keys.PLANNER_RESULT.key(site), RESULT) in recorded
    warnings = [msg.text for _, msg in recorded if isinstance(msg, m.LogMessage) and msg.level == "warning"]
    assert any("not a valid Plan" in w for w in warnings)
    assert any("no message type is declared" in w for w in warnings)
    assert summary(path)[keys.PLANNER_PLAN.key(site)] == 2


def jpegs(count: int) -> list[bytes]:
    """Distinct textured 320x240 JPEGs, as a camera gives them."""
    rng = np.random.default_rng(7)
    images = [
        cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (5, 5), 0) for _ in range(count)
    ]
    return [cv2.imencode(".jpg", image)[1].tobytes() for image in images]


def frames_of(cameras: tuple[str, ...], per_camera: int) -> list[m.Frame]:
    data = jpegs(len(cameras) * per_camera)
    return [
        m.Frame(
            stamp_ns=1_700_000_000_123_456_789 + 33_333_333 * n,
            camera=cameras[n % len(cameras)],
            seq=n // len(cameras),
            format="jpeg",
            width_px=320,
            height_px=240,
            data=memoryview(jpeg),
        )
        for n, jpeg in enumerate(data)
    ]


def by_camera_and_seq(frames: list[m.Frame]) -> list[m.Frame]:
    """Frames in one order whatever the file's: two cameras' frames may share a log time."""
    return sorted(frames, key=lambda f: (f.camera, f.seq))


@pytest.mark.timeout(90)
@pytest.mark.integration
def test_each_frame_is_stored_once_as_an_image_foxglove_shows_and_reads_back_exactly(router, site, tmp_path):
    path = tmp_path / "frames.mcap"
    sent = frames_of(("left", "right"), 10)
    with recorder_process(path, router, site), actor("camera", router, site) as camera:
        assert camera.wait_for(["recorder"], 60) == []
        wait_heard(camera, keys.CAMERA_FRAME.key(site))
        for frame in sent:
            camera.publish(keys.CAMERA_FRAME, frame)
            time.sleep(1 / 30)  # at a camera's pace: frames are published on a key that may drop
        assert wait_until(
            lambda: sum(isinstance(x, m.Frame) for x in recorded_so_far(path, tmp_path)) == len(sent), 30
        )

    recorded = [(key, msg) for key, msg, _ in read_messages(path) if isinstance(msg, m.Frame)]
    assert {key for key, _ in recorded} == {keys.CAMERA_FRAME.key(site)}
    back = by_camera_and_seq([frame for _, frame in recorded])
    assert back == by_camera_and_seq(sent)
    assert [codec.encode(f) for f in back] == [codec.encode(f) for f in by_camera_and_seq(sent)]

    with path.open("rb") as f:
        records = list(make_reader(f).iter_messages())
    jpeg_bytes = sum(len(f.data) for f in sent)
    payload_bytes = sum(len(message.data) for _, _, message in records)
    assert payload_bytes < 1.05 * jpeg_bytes, "each frame once, in no second encoding either"
    assert path.stat().st_size < 1.05 * jpeg_bytes
    carriers: dict[str, set[int]] = {}
    for frame in sent:
        holders = [channel for _, channel, message in records if bytes(frame.data) in message.data]
        assert len(holders) == 1, f"frame {frame.camera}/{frame.seq} is in {len(holders)} messages"
        carriers.setdefault(frame.camera, set()).add(holders[0].id)
    assert [len(ids) for ids in carriers.values()] == [1, 1], "one channel of images per camera"

    images = [(s, c, msg) for s, c, msg in records if s is not None and s.name == "foxglove.CompressedImage"]
    assert len(images) == len(sent)
    for schema, channel, message in images:
        assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
        image = protobuf_type(schema.name, schema.data).FromString(message.data)
        frame = next(f for f in sent if f.camera == image.frame_id and f.seq == message.sequence)
        assert channel.topic == f"/{site}/camera/{frame.camera}/image"
        assert image.data == frame.data and image.format == "jpeg"
        assert image.timestamp.seconds * 1_000_000_000 + image.timestamp.nanos == frame.stamp_ns


def test_frames_read_back_exactly_when_the_size_changes_or_an_image_cannot_hold_them(tmp_path):
    path = tmp_path / "odd.mcap"
    first, second = frames_of(("c",), 2)
    sent = (
        first,
        second,
        msgspec.structs.replace(second, width_px=640, height_px=480, seq=2),
        msgspec.structs.replace(first, seq=2**40),
        msgspec.structs.replace(first, seq=3, stamp_ns=2**32 * 1_000_000_000, format="png"),
    )
    recorder = McapRecorder(path)
    for n, frame in enumerate(sent):
        recorder.write(keys.CAMERA_FRAME.key("lab"), frame, n)
    recorder.close()
    assert [msg for _, msg, _ in read_messages(path)] == list(sent)
    assert summary(path) == {"/lab/camera/c/image": 3, keys.CAMERA_FRAME.key("lab"): 2, "/lab/tf": 5}


def test_a_recording_with_each_frame_twice_still_replays_each_once(tmp_path):
    """Recordings made before frames were stored once: a raw JSON channel, and a JSON view."""
    path = tmp_path / "twice.mcap"
    key = keys.CAMERA_FRAME.key("lab")
    sent = frames_of(("c",), 3)
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        raw_schema = bus_schema(m.Frame).data
        raw = writer.register_channel(
            key, "json", writer.register_schema("llmdrone.Frame", "jsonschema", raw_schema), {"key_expr": key}
        )
        view = writer.register_channel(
            "/lab/camera/image",
            "json",
            writer.register_schema("foxglove.CompressedImage", "jsonschema", b"{}"),
            {"key_expr": key, "derived": "true"},
        )
        for frame in sent:
            image = {
                "timestamp": {"sec": 0, "nsec": 0},
                "frame_id": "c",
                "data": frame.data,
                "format": "jpeg",
            }
            writer.add_message(raw, frame.stamp_ns, codec.to_json(frame), frame.stamp_ns)
            writer.add_message(view, frame.stamp_ns, msgspec.json.encode(image), frame.stamp_ns)
        writer.finish()
    play, _ = load(path, Options())
    assert [(item.key, item.msg) for item in play] == [(key, frame) for frame in sent]


def test_report_draws_every_plan_and_the_result(tmp_path):
    path = tmp_path / "b.mcap"
    recorder = McapRecorder(path)
    for msg, topic in ((PLAN0, keys.PLANNER_PLAN), (PLAN1, keys.PLANNER_PLAN), (RESULT, keys.PLANNER_RESULT)):
        recorder.write(topic.key("lab"), msg, time.time_ns())
    recorder.close()
    png = tmp_path / "r.png"
    record = write_report(path, png)
    assert record.plans == [PLAN0, PLAN1] and record.result == RESULT
    image = cv2.imread(str(png))
    assert image is not None and image.shape[1] > 2 * image.shape[0], "three panels side by side"
    text = png.with_suffix(".md").read_text()
    assert "- final whole-pad check: vision's view of the whole pad agreed" in text
    assert "- the pad as the build left it: (0, 2), (1, 2) x2" in text


def test_a_truncated_or_empty_recording_is_a_clear_error(tmp_path):
    path = tmp_path / "b.mcap"
    recorder = McapRecorder(path)
    recorder.close()
    with pytest.raises(RecordingError, match="holds no build"):
        load_build(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError):
        list(read_messages(path))


def test_split_by_size_and_lz4_and_metadata(tmp_path):
    from llmdrone.recorder.mcapfile import Split

    recorder = McapRecorder(
        tmp_path / "big.mcap", compression="lz4", split=Split(max_bytes=20_000), chunk_size=4_000
    )
    frame = m.Frame(
        stamp_ns=1, camera="c", seq=0, format="jpeg", width_px=1, height_px=1, data=memoryview(bytes(5000))
    )
    for i in range(20):
        recorder.write(keys.CAMERA_FRAME.key("lab"), frame, i)
    recorder.write(keys.PLANNER_RESULT.key("lab"), RESULT, 99)
    recorder.close()
    assert len(recorder.paths) > 2 and recorder.paths[0].name == "big_0.mcap"
    frames = sum(1 for p in recorder.paths for k, _, _ in read_messages(p) if k.endswith("camera/frame"))
    assert frames == 20
    with recorder.paths[-1].open("rb") as f:
        reader = make_reader(f)
        chunks = reader.get_summary().chunk_indexes
        metadata = {r.name: r.metadata for r in reader.iter_metadata()}
    assert {c.compression for c in chunks} == {"lz4"}
    assert {"versions", "git_revision", "host", "config"} <= set(metadata["llmdrone"])
    assert "msgspec" in metadata["llmdrone"]["versions"]
    assert metadata["build"]["requests"] == '["a bar"]'


def test_split_by_duration(tmp_path, monkeypatch):
    from llmdrone.recorder import mcapfile

    clock = [0.0]
    monkeypatch.setattr(mcapfile.time, "monotonic", lambda: clock[0])
    recorder = McapRecorder(tmp_path / "t.mcap", split=mcapfile.Split(max_seconds=10))
    for second in range(25):
        clock[0] = float(second)
        recorder.write(keys.PLANNER_PLAN.key("lab"), PLAN0, second)
    recorder.close()
    assert [p.name for p in recorder.paths] == ["t_0.mcap", "t_1.mcap", "t_2.mcap"]
    assert [sum(1 for _ in read_messages(p)) for p in recorder.paths] == [10, 10, 5]


PROGRESS_SAMPLE = m.BuildProgress(
    build_id="b", stamp_ns=1, phase="placing", placed=0, planned=1, misplaced=0, replans=0, elapsed_s=0.0
)


def test_a_restarted_recorder_starts_a_new_part_and_never_truncates(tmp_path):
    path = tmp_path / "build.mcap"
    first = McapRecorder(path)
    first.write(keys.PLANNER_PROGRESS.key("lab"), PROGRESS_SAMPLE, 1)
    first.close()
    size = path.stat().st_size
    second = McapRecorder(path)  # the same --output, after a restart
    second.write(keys.PLANNER_PROGRESS.key("lab"), PROGRESS_SAMPLE, 2)
    second.close()
    assert path.stat().st_size == size, "the first part is untouched"
    assert second.paths == [tmp_path / "build_1.mcap"]
    assert [n for _, _, n in read_messages(path)] == [1] and [
        n for _, _, n in read_messages(second.paths[0])
    ] == [2]


@pytest.mark.timeout(150)
@pytest.mark.integration
def test_a_recorder_restarted_under_a_sites_access_control_gets_back_what_publishers_keep(tmp_path, site):
    """A SIGKILL loses what the recorder had not yet written. The recorder that `up` starts again
    asks the publishers' caches for what they keep, over TLS with the site's access control on,
    as a deployment file runs it."""
    file = tmp_path / "site.toml"
    port = free_endpoint().rsplit(":", 1)[1]
    file.write_text(
        f'site = "{site}"\ngrid = 4\nsecurity = "tls"\n\n'
        f'[hosts.this]\naddress = "127.0.0.1"\nport = {port}\nactors = ["recorder"]\n'
    )
    certs = llmdrone("deploy", "certs", "--deployment", str(file))
    assert certs.returncode == 0, certs.stderr
    d = deployment.load(file)
    path = tmp_path / "build.mcap"
    command = [sys.executable, "-m", "llmdrone", "up", "--deployment", str(file), "--host", "this"]
    log = (tmp_path / "up.log").open("wb")
    up = subprocess.Popen(
        [*command, "--record", str(path), "--log-dir", str(tmp_path / "logs")], stdout=log, stderr=log
    )
    config = zenoh.Config.from_json5(json.dumps(deployment.session_config(d, "this", "planner")))
    try:
        with Actor("planner", config, site) as planner:
            assert planner.wait_for(["recorder"], 60) == [], (tmp_path / "up.log").read_text()
            # Its token comes before its file: killed before it opens one, the next would take
            # build.mcap, not build_1.mcap.
            assert wait_until(path.exists, 30)
            planner.publish(keys.PLANNER_PLAN, PLAN0)
            first = actor_pid("recorder", site)
            assert first is not None
            os.kill(first, signal.SIGKILL)  # before its second is up: the plan is not on disk yet
            assert wait_until(lambda: actor_pid("recorder", site) not in (None, first), 30)
            assert wait_until(lambda: (tmp_path / "build_1.mcap").exists(), 30)
            assert planner.wait_for(["recorder"], 30) == []
            assert wait_until(lambda: PLAN0 in recorded_so_far(tmp_path / "build_1.mcap", tmp_path), 30)
    finally:
        up.send_signal(signal.SIGINT)
        up.wait(60)
        log.close()
    again = [msg for _, msg, _ in read_messages(tmp_path / "build_1.mcap")]
    assert PLAN0 in again, "the restarted recorder has the plan from the planner's cache"
