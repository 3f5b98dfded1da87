"""The recorder as its own process, and reports read back from its files."""

import signal
import subprocess
import sys
import time

import cv2
import pytest

from llmdrone.recorder.mcapfile import McapRecorder, RecordingError, read_messages, summary
from llmdrone.recorder.report import load_build, write_report
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import actor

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
)


@pytest.mark.timeout(90)
@pytest.mark.integration
def test_record_writes_every_message_and_closes_on_sigterm(router, site, tmp_path):
    path = tmp_path / "rec.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "llmdrone", "record", "-o", str(path), "--connect", router, "--site", site]
    )
    try:
        with actor("planner", router, site) as planner:
            assert planner.wait_for(["recorder"], 60) == []
            time.sleep(0.5)
            for msg, topic in (
                (PLAN0, keys.PLANNER_PLAN),
                (PLAN1, keys.PLANNER_PLAN),
                (RESULT, keys.PLANNER_RESULT),
            ):
                planner.publish(topic, msg)
            planner.publish_bytes(keys.PLANNER_PLAN.key(site), b"garbage")
            planner.publish_bytes(f"llmdrone/{site}/planner/undeclared", b"x")
            time.sleep(1.0)
    finally:
        process.send_signal(signal.SIGTERM)
        assert process.wait(30) == 0
    recorded = [(k, msg) for k, msg, _ in read_messages(path)]
    assert (keys.PLANNER_PLAN.key(site), PLAN0) in recorded
    assert (keys.PLANNER_RESULT.key(site), RESULT) in recorded
    warnings = [msg.text for _, msg in recorded if isinstance(msg, m.LogMessage) and msg.level == "warning"]
    assert any("not a valid Plan" in w for w in warnings)
    assert any("no message type is declared" in w for w in warnings)
    assert summary(path)[keys.PLANNER_PLAN.key(site)] == 2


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
    from mcap.reader import make_reader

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
