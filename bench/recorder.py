"""The recorder under load: 1280x720 JPEG frames at 30 Hz plus the control traffic of a build, for
60 s, into a real `llmdrone record` process.

Reports what reached the file (MB/s), the recorder's CPU use in cores, and dropped messages. As a
baseline in the same run, the same messages are written straight to MCAP in this process, with no
bus, and the recorder's CPU is given as a ratio to that. Target: no drops, under one core.
Run: `python bench/recorder.py [--seconds 60]`.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import zenoh

from llmdrone.actors.runtime import Actor, zenoh_config
from llmdrone.recorder.mcapfile import McapRecorder, read_messages
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m

SITE = "benchrec"
FPS = 30


def jpeg_frame() -> memoryview:
    rng = np.random.default_rng(1)
    image = cv2.GaussianBlur(rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8), (9, 9), 0)
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise RuntimeError("OpenCV failed to encode the bench frame")
    return memoryview(data.tobytes())


def traffic(seconds: float) -> list[tuple[float, keys.Topic, m.Message]]:
    """The schedule: (time offset, topic, message) for frames and control traffic."""
    data = jpeg_frame()
    plan: list[tuple[float, keys.Topic, m.Message]] = [
        (
            t / FPS,
            keys.CAMERA_FRAME,
            m.Frame(
                stamp_ns=0, camera="bench", seq=t, format="jpeg", width_px=1280, height_px=720, data=data
            ),
        )
        for t in range(int(seconds * FPS))
    ]
    for i in range(int(seconds * 10)):
        plan.append(
            (
                i / 10,
                keys.PLANNER_PROGRESS,
                m.BuildProgress(
                    build_id="bench",
                    stamp_ns=0,
                    phase="placing",
                    placed=i,
                    planned=100,
                    misplaced=0,
                    replans=0,
                    elapsed_s=i / 10,
                ),
            )
        )
    for i in range(int(seconds * 5)):
        plan.append(
            (
                i / 5,
                keys.DRONE_EVENT,
                m.DroneEvent(
                    build_id="bench", action_id=i, stamp_ns=0, phase="picked", position_m=(0.1, 0.2, 0.3)
                ),
            )
        )
        plan.append(
            (
                i / 5,
                keys.LOGS["drone"],
                m.LogMessage(stamp_ns=0, actor="drone", level="info", text=f"step {i}"),
            )
        )
    for i in range(int(seconds * 2)):
        plan.append(
            (
                i / 2,
                keys.SIM_TRUTH,
                m.SimTruth(
                    stamp_ns=0, blocks_on_pad=[(1, 1)] * (i % 20), drone_m=(0.0, 0.0, 0.3), carrying=False
                ),
            )
        )
    return sorted(plan, key=lambda p: p[0])


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    schedule = traffic(args.seconds)
    endpoint = "tcp/127.0.0.1:17451"
    router = zenoh.open(zenoh_config(mode="router", listen=[endpoint], connect=[]))
    workdir = Path(tempfile.mkdtemp(prefix="llmdrone-bench-"))
    path = workdir / "bench.mcap"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "llmdrone", "record", "-o", str(path), "--connect", endpoint, "--site", SITE],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    with Actor("planner", zenoh_config(connect=[endpoint]), SITE) as publisher:
        if publisher.wait_for(["recorder"], 60):
            raise SystemExit("the recorder did not start")
        time.sleep(1.0)
        cpu_start, wall_start = cpu_seconds(recorder.pid), time.monotonic()
        for offset, topic, msg in schedule:
            delay = wall_start + offset - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            publisher.publish(topic, msg)
        time.sleep(2.0)  # let the recorder drain
        cpu = cpu_seconds(recorder.pid) - cpu_start
        wall = time.monotonic() - wall_start
    recorder.send_signal(signal.SIGTERM)
    recorder.wait(60)
    router.close()
    written = sum(1 for k, _, _ in read_messages(path) if k.split("/")[2] != "recorder")
    size_mb = path.stat().st_size / 1e6

    direct = workdir / "direct.mcap"
    start = time.process_time()
    writer = McapRecorder(direct)
    for offset, topic, msg in schedule:
        writer.write(topic.key(SITE), msg, int(offset * 1e9))
    writer.close()
    baseline_cpu = time.process_time() - start

    print(
        f"published {len(schedule)} messages in {wall:.1f} s ({args.seconds * FPS:.0f} frames of "
        f"{len(jpeg_frame()) / 1e3:.0f} KB)"
    )
    print(f"recorded  {written}, dropped {len(schedule) - written}")
    print(f"file      {size_mb:.1f} MB, {size_mb / wall:.1f} MB/s")
    print(
        f"recorder CPU {cpu / wall:.2f} cores (target < 1); direct MCAP write of the same messages "
        f"{baseline_cpu:.1f} s CPU; recorder/direct CPU {cpu / baseline_cpu:.2f}x"
    )


if __name__ == "__main__":
    main()
