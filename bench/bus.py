"""Round-trip latency and throughput through the actor runtime, against raw zenoh-python measured
in the same run.

A pong process echoes every message back; this process sends and times the echoes. The runtime
pong decodes each message into its type and publishes it again, as an actor would; the raw pong
hands the payload straight back from Zenoh's callback. Every mode runs over plain TCP and again
over mutual TLS, as between the hosts of a secured site, to give TLS's cost as a ratio.
Run: `python bench/bus.py`.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import zenoh

from llmdrone.actors.runtime import Actor
from llmdrone.schemas import codec
from llmdrone.schemas import messages as m
from llmdrone.schemas.keys import Topic
from llmdrone.security import cert_paths, make_certs, tls_link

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


def pong(mode: str, config_file: str) -> None:
    config = zenoh.Config.from_file(config_file)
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
    def __init__(self, config_file: str) -> None:
        self.session = zenoh.open(zenoh.Config.from_file(config_file))
        self.publishers = {k: self.session.declare_publisher(PING[k].key(SITE)) for k in PING}
        self.subscribers: list[zenoh.Subscriber] = []

    def on_echo(self, kind: str, callback: Callable[[], None]) -> None:
        self.subscribers.append(self.session.declare_subscriber(PONG[kind].key(SITE), lambda _: callback()))

    def send(self, kind: str, msg: m.Message) -> None:
        self.publishers[kind].put(codec.encode(msg))

    def close(self) -> None:
        self.session.close()


class RuntimeClient:
    def __init__(self, config_file: str) -> None:
        self.actor = Actor("ping", zenoh.Config.from_file(config_file), SITE)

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


def run_mode(mode: str, config_file: str, rounds: int, burst: int) -> dict[str, dict]:
    echo = subprocess.Popen(
        [sys.executable, __file__, "--pong", mode, "--config", config_file],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert echo.stdout is not None and echo.stdout.readline().strip() == b"ready"
    client = RuntimeClient(config_file) if mode == "runtime" else RawClient(config_file)
    try:
        data = payloads()
        sizes = {"small": rounds, "frame": max(rounds // 4, 50)}
        bursts = {"small": burst, "frame": max(burst // 20, 50)}
        return {kind: measure(client, kind, data[kind], sizes[kind], bursts[kind]) for kind in PING}
    finally:
        client.close()
        echo.communicate(b"", timeout=10)


def transports(folder: Path) -> dict[str, tuple[zenoh.Config, str]]:
    """The router config and a client config file, over TCP and over mutual TLS."""
    make_certs(folder / "certs", {"bench": ["127.0.0.1"]}, SITE)
    out = {}
    for name, proto, port in (("tcp", "tcp", 17450), ("tls", "tls", 17451)):
        endpoint = f"{proto}/127.0.0.1:{port}"
        router: dict = {
            "mode": "router",
            "listen": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
        client: dict = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
        if proto == "tls":
            router["transport"] = {
                "link": {"tls": tls_link(cert_paths(folder / "certs", "router-bench"), listen=True)}
            }
            client["transport"] = {
                "link": {"tls": tls_link(cert_paths(folder / "certs", "planner"), listen=False)}
            }
        path = folder / f"{name}.json5"
        path.write_text(json.dumps(client))
        out[name] = (zenoh.Config.from_json5(json.dumps(router)), str(path))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2000, help="round trips per small-message run")
    parser.add_argument("--burst", type=int, default=5000, help="small messages per throughput burst")
    parser.add_argument("--repeat", type=int, default=3, help="alternating runs of each mode")
    parser.add_argument("--pong", choices=["raw", "runtime"], help=argparse.SUPPRESS)
    parser.add_argument("--config", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong:
        pong(args.pong, args.config)
        return
    results: dict[str, list[dict[str, dict]]] = {}
    with tempfile.TemporaryDirectory() as folder:
        for transport, (router_config, client_file) in transports(Path(folder)).items():
            router = zenoh.open(router_config)
            try:
                for i in range(args.repeat):
                    for mode in ("raw", "runtime"):
                        run = run_mode(mode, client_file, args.rounds, args.burst)
                        results.setdefault(f"{mode}/{transport}", []).append(run)
                        print(f"run {i + 1}/{args.repeat} {mode} over {transport} done", file=sys.stderr)
            finally:
                router.close()
    print(f"{'message':<7} {'path':<12} {'p50 us':>8} {'p95 us':>8} {'msg/s':>9} {'MB/s':>8} {'lost':>5}")
    for kind in PING:
        best = {}
        for path, runs_of_path in results.items():
            runs = [r[kind] for r in runs_of_path]
            best[path] = {key: statistics.median(run[key] for run in runs) for key in runs[0]}
            b = best[path]
            print(
                f"{kind:<7} {path:<12} {b['p50_us']:8.0f} {b['p95_us']:8.0f} {b['msgs_s']:9.0f} "
                f"{b['mb_s']:8.1f} {b['lost']:5.0f}"
            )
        for transport in ("tcp", "tls"):
            runtime, raw = best[f"runtime/{transport}"], best[f"raw/{transport}"]
            rtt, tput = runtime["p50_us"] / raw["p50_us"], runtime["msgs_s"] / raw["msgs_s"]
            print(
                f"{kind:<7} over {transport}: runtime/raw p50 round trip {rtt:.2f}x (target <= 1.30x), "
                f"throughput {tput:.2f}x (target >= 0.9x)"
            )
        tls, tcp = best["runtime/tls"], best["runtime/tcp"]
        print(
            f"{kind:<7} TLS/TCP through the runtime: p50 round trip {tls['p50_us'] / tcp['p50_us']:.2f}x, "
            f"throughput {tls['msgs_s'] / tcp['msgs_s']:.2f}x"
        )


if __name__ == "__main__":
    main()
