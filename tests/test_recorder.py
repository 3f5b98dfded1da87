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
    with pytest.raises(ValueError, match="holds no build"):
        load_build(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError):
        list(read_messages(path))
