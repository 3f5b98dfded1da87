"""The recorder under load: 1280x720 JPEG frames at 30 Hz plus the control traffic of a build, for
60 s, into a real `llmdrone record` process.

Reports what reached the file (MB/s), the recorder's CPU use in cores, and dropped messages. As a
baseline in the same run, the same messages are written straight to MCAP in this process, with no
bus, and the recorder's CPU is given as a ratio to that. Target: no drops, under one core.

Then the MB per minute that the camera alone costs: each frame stored once (now), against the
layout before, which wrote each frame twice, as JSON on its raw channel and again as a JSON
foxglove.CompressedImage view, both with the JPEG in base64. The layout before is written here
as it was, into the same zstd chunks, from the same frames.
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
import msgspec
import numpy as np
import zenoh
from mcap.writer import CompressionType, Writer

from llmdrone.actors.runtime import Actor, zenoh_config
from llmdrone.recorder.mcapfile import McapRecorder, read_messages
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m

SITE = "benchrec"
FPS = 30
DISTINCT_FRAMES = FPS
"""A second of frames that all differ, repeated: no two frames that share a chunk are alike."""
START_NS = 1_700_000_000_000_000_000


def jpeg_frames() -> list[memoryview]:
    """Textured 1280x720 JPEGs of about 210 KB, each unlike the others."""
    rng = np.random.default_rng(1)
    frames = []
    for _ in range(DISTINCT_FRAMES):
        image = cv2.GaussianBlur(rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8), (9, 9), 0)
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        if not ok:
            raise RuntimeError("OpenCV failed to encode a bench frame")
        frames.append(memoryview(data.tobytes()))
    return frames


def camera(seconds: float) -> list[m.Frame]:
    """The camera's frames, FPS a second."""
    data = jpeg_frames()
    return [
        m.Frame(
            stamp_ns=START_NS + t * 1_000_000_000 // FPS,
            camera="bench",
            seq=t,
            format="jpeg",
            width_px=1280,
            height_px=720,
            data=data[t % len(data)],
        )
        for t in range(int(seconds * FPS))
    ]


def traffic(frames: list[m.Frame], seconds: float) -> list[tuple[float, keys.Topic, m.Message]]:
    """The schedule: (time offset, topic, message) for frames and control traffic."""
    plan: list[tuple[float, keys.Topic, m.Message]] = [
        ((frame.stamp_ns - START_NS) / 1e9, keys.CAMERA_FRAME, frame) for frame in frames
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


def mb_per_minute(path: Path, seconds: float) -> float:
    return path.stat().st_size / 1e6 / seconds * 60


def frames_once(frames: list[m.Frame], path: Path) -> Path:
    """The frames as the recorder writes them."""
    recorder = McapRecorder(path)
    for frame in frames:
        recorder.write(keys.CAMERA_FRAME.key(SITE), frame, frame.stamp_ns)
    recorder.close()
    return path


def frames_twice(frames: list[m.Frame], path: Path) -> Path:
    """The frames as the recorder wrote them before they were stored once: JSON on the raw
    channel, and a JSON foxglove.CompressedImage view beside it; zstd chunks of the same size."""
    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, chunk_size=256 * 1024)
        writer.start()
        raw_schema = writer.register_schema("llmdrone.Frame", "jsonschema", b"{}")
        view_schema = writer.register_schema("foxglove.CompressedImage", "jsonschema", b"{}")
        raw = writer.register_channel(keys.CAMERA_FRAME.key(SITE), "json", raw_schema)
        view = writer.register_channel(f"/{SITE}/camera/image", "json", view_schema)
        for frame in frames:
            sec, nsec = divmod(frame.stamp_ns, 1_000_000_000)
            image = {
                "timestamp": {"sec": sec, "nsec": nsec},
                "frame_id": frame.camera,
                "data": frame.data,
                "format": frame.format,
            }
            writer.add_message(raw, frame.stamp_ns, codec.to_json(frame), frame.stamp_ns)
            writer.add_message(view, frame.stamp_ns, msgspec.json.encode(image), frame.stamp_ns)
        writer.finish()
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    frames = camera(args.seconds)
    schedule = traffic(frames, args.seconds)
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
    once = mb_per_minute(frames_once(frames, workdir / "once.mcap"), args.seconds)
    twice = mb_per_minute(frames_twice(frames, workdir / "twice.mcap"), args.seconds)

    jpeg_kb = sum(len(f.data) for f in frames) / len(frames) / 1e3
    print(f"published {len(schedule)} messages in {wall:.1f} s ({len(frames)} frames of {jpeg_kb:.0f} KB)")
    print(f"recorded  {written}, dropped {len(schedule) - written}")
    print(
        f"file      {size_mb:.1f} MB, {size_mb / wall:.1f} MB/s, "
        f"{mb_per_minute(path, args.seconds):.0f} MB per minute of recording"
    )
    print(
        f"recorder CPU {cpu / wall:.2f} cores (target < 1); direct MCAP write of the same messages "
        f"{baseline_cpu:.1f} s CPU; recorder/direct CPU {cpu / baseline_cpu:.2f}x"
    )
    print(
        f"camera    {FPS} fps 1280x720 JPEG: {twice:.0f} MB/min with each frame twice (before), "
        f"{once:.0f} MB/min stored once (now): {twice / once:.2f}x smaller"
    )


if __name__ == "__main__":
    main()
