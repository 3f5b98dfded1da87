"""Round-trip latency and throughput through the actor runtime, against raw zenoh-python measured
in the same run.

A pong process echoes every message back; this process sends and times the echoes. The runtime
pong decodes each message into its type and publishes it again, as an actor would; the raw pong
hands the payload straight back from Zenoh's callback. Run: `python bench/bus.py`.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import cv2
import numpy as np
import zenoh

from llmdrone.actors.runtime import Actor, zenoh_config
from llmdrone.schemas import codec
from llmdrone.schemas import messages as m
from llmdrone.schemas.keys import Topic

SITE = "bench"
PING = {"small": Topic("bench", "ping/small", m.PlaceRequest), "frame": Topic("bench", "ping/frame", m.Frame)}
PONG = {"small": Topic("bench", "pong/small", m.PlaceRequest), "frame": Topic("bench", "pong/frame", m.Frame)}


def payloads() -> dict[str, m.Message]:
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8), (7, 7), 0)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return {
        "small": m.PlaceRequest(build_id="bench", action_id=1, cell=(3, 4)),
        "frame": m.Frame(
            stamp_ns=0,
            camera="bench",
            seq=0,
            format="jpeg",
            width_px=1280,
            height_px=720,
            data=memoryview(jpeg.tobytes()),
        ),
    }


# --- the echo side, in its own process ---------------------------------------------------------


def _forward(publisher: zenoh.Publisher, sample: zenoh.Sample) -> None:
    publisher.put(sample.payload.to_bytes())


def pong(mode: str, endpoint: str) -> None:
    config = zenoh_config(connect=[endpoint])
    if mode == "runtime":
        actor = Actor("pong", config, SITE)
        for kind in PING:
            actor.subscribe(PING[kind], functools.partial(actor.publish, PONG[kind]), queue_size=100_000)
        close = actor.close
    else:
        session = zenoh.open(config)
        for kind in PING:
            publisher = session.declare_publisher(PONG[kind].key(SITE))
            session.declare_subscriber(PING[kind].key(SITE), functools.partial(_forward, publisher))
        close = session.close
    print("ready", flush=True)
    sys.stdin.read()
    close()


# --- the timing side ---------------------------------------------------------------------------


class RawClient:
    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(zenoh_config(connect=[endpoint]))
        self.publishers = {k: self.session.declare_publisher(PING[k].key(SITE)) for k in PING}
        self.subscribers: list[zenoh.Subscriber] = []

    def on_echo(self, kind: str, callback: Callable[[], None]) -> None:
        self.subscribers.append(self.session.declare_subscriber(PONG[kind].key(SITE), lambda _: callback()))

    def send(self, kind: str, msg: m.Message) -> None:
        self.publishers[kind].put(codec.encode(msg))

    def close(self) -> None:
        self.session.close()


class RuntimeClient:
    def __init__(self, endpoint: str) -> None:
        self.actor = Actor("ping", zenoh_config(connect=[endpoint]), SITE)

    def on_echo(self, kind: str, callback: Callable[[], None]) -> None:
        self.actor.subscribe(PONG[kind], lambda _: callback(), queue_size=100_000)

    def send(self, kind: str, msg: m.Message) -> None:
        self.actor.publish(PING[kind], msg)

    def close(self) -> None:
        self.actor.close()


def measure(client: RawClient | RuntimeClient, kind: str, msg: m.Message, rounds: int, burst: int) -> dict:
    echoed = threading.Semaphore(0)
    client.on_echo(kind, echoed.release)
    time.sleep(0.5)
    for _ in range(20):  # warm up routes and publishers
        client.send(kind, msg)
        echoed.acquire(timeout=5)
    rtts = []
    for _ in range(rounds):
        start = time.perf_counter()
        client.send(kind, msg)
        if not echoed.acquire(timeout=5):
            raise SystemExit(f"{kind}: an echo did not come back")
        rtts.append(time.perf_counter() - start)
    start = time.perf_counter()
    for _ in range(burst):
        client.send(kind, msg)
    received = 0
    while received < burst and echoed.acquire(timeout=2.0):  # stop 2 s after the last echo
        received += 1
    elapsed = time.perf_counter() - start - (2.0 if received < burst else 0.0)
    rtts.sort()
    return {
        "p50_us": statistics.median(rtts) * 1e6,
        "p95_us": rtts[int(0.95 * len(rtts))] * 1e6,
        "msgs_s": received / elapsed,
        "mb_s": received * len(codec.encode(msg)) / elapsed / 1e6,
        "lost": burst - received,
    }


def run_mode(mode: str, endpoint: str, rounds: int, burst: int) -> dict[str, dict]:
    echo = subprocess.Popen(
        [sys.executable, __file__, "--pong", mode, "--endpoint", endpoint],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert echo.stdout is not None and echo.stdout.readline().strip() == b"ready"
    client = RuntimeClient(endpoint) if mode == "runtime" else RawClient(endpoint)
    try:
        data = payloads()
        sizes = {"small": rounds, "frame": max(rounds // 4, 50)}
        bursts = {"small": burst, "frame": max(burst // 20, 50)}
        return {kind: measure(client, kind, data[kind], sizes[kind], bursts[kind]) for kind in PING}
    finally:
        client.close()
        echo.communicate(b"", timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2000, help="round trips per small-message run")
    parser.add_argument("--burst", type=int, default=5000, help="small messages per throughput burst")
    parser.add_argument("--repeat", type=int, default=3, help="alternating runs of each mode")
    parser.add_argument("--pong", choices=["raw", "runtime"], help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong:
        pong(args.pong, args.endpoint)
        return
    endpoint = "tcp/127.0.0.1:17450"
    router = zenoh.open(zenoh_config(mode="router", listen=[endpoint], connect=[]))
    results: dict[str, list[dict[str, dict]]] = {"raw": [], "runtime": []}
    try:
        for i in range(args.repeat):
            for mode in ("raw", "runtime"):
                results[mode].append(run_mode(mode, endpoint, args.rounds, args.burst))
                print(f"run {i + 1}/{args.repeat} {mode} done", file=sys.stderr)
    finally:
        router.close()
    print(f"{'message':<7} {'path':<8} {'p50 us':>8} {'p95 us':>8} {'msg/s':>9} {'MB/s':>8} {'lost':>5}")
    for kind in PING:
        best = {}
        for mode in ("raw", "runtime"):
            runs = [r[kind] for r in results[mode]]
            best[mode] = {key: statistics.median(run[key] for run in runs) for key in runs[0]}
            b = best[mode]
            print(
                f"{kind:<7} {mode:<8} {b['p50_us']:8.0f} {b['p95_us']:8.0f} {b['msgs_s']:9.0f} "
                f"{b['mb_s']:8.1f} {b['lost']:5.0f}"
            )
        ratio = best["runtime"]["p50_us"] / best["raw"]["p50_us"]
        print(f"{kind:<7} runtime/raw p50 round trip: {ratio:.2f}x (target <= 1.30x)")
        tput = best["runtime"]["msgs_s"] / best["raw"]["msgs_s"]
        print(f"{kind:<7} runtime/raw throughput: {tput:.2f}x")


if __name__ == "__main__":
    main()
