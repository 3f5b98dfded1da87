"""The recorder actor: writes every message under the project's root key to MCAP."""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

import zenoh

from llmdrone.actors.registry import add_grid_argument
from llmdrone.actors.runtime import Actor
from llmdrone.recorder.mcapfile import COMPRESSIONS, McapRecorder, Split
from llmdrone.schemas import keys
from llmdrone.schemas.pad import PadLayout


def default_output() -> Path:
    return Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S") / "build.mcap"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        help="MCAP file to write (default runs/<timestamp>/build.mcap)",
    )
    parser.add_argument(
        "--this-site-only",
        action="store_true",
        help="record only this actor's --site (default: every site under llmdrone/)",
    )
    add_filter_arguments(parser)
    parser.add_argument(
        "--compression", choices=sorted(COMPRESSIONS), default="zstd", help="chunk compression (default zstd)"
    )
    parser.add_argument(
        "--split-size",
        type=float,
        default=0.0,
        metavar="MB",
        help="start a new file after this many megabytes (files become NAME_0.mcap, ...)",
    )
    parser.add_argument(
        "--split-duration",
        type=float,
        default=0.0,
        metavar="S",
        help="start a new file after this many seconds",
    )
    add_grid_argument(parser)


def add_filter_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--include",
        action="append",
        default=[],
        metavar="KEYEXPR",
        help="only keys matching this Zenoh key expression (repeatable; default all)",
    )
    parser.add_argument(
        "--exclude",
        action="append",
        default=[],
        metavar="KEYEXPR",
        help="leave out keys matching this key expression (repeatable)",
    )


class KeyFilter:
    """Include and exclude key expressions, with each key's answer remembered."""

    def __init__(self, include: Sequence[str], exclude: Sequence[str]) -> None:
        self.include = [zenoh.KeyExpr(k) for k in include]
        self.exclude = [zenoh.KeyExpr(k) for k in exclude]
        self._seen: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        verdict = self._seen.get(key)
        if verdict is None:
            expr = zenoh.KeyExpr(key)
            included = not self.include or any(i.intersects(expr) for i in self.include)
            verdict = self._seen[key] = included and not any(e.includes(expr) for e in self.exclude)
        return verdict


def run(actor: Actor, args: argparse.Namespace) -> None:
    path = args.output or default_output()
    config = {k: str(v) for k, v in vars(args).items() if k != "func"}
    recorder = McapRecorder(
        path,
        layout=PadLayout(cells=args.grid),
        compression=args.compression,
        split=Split(int(args.split_size * 1e6), args.split_duration),
        config=config,
    )
    wanted = KeyFilter(args.include, args.exclude)
    unknown: set[str] = set()

    def record(sample: tuple[str, bytes]) -> None:
        key, payload = sample
        if not wanted(key):
            return
        topic = keys.topic_of(key)
        if topic is None:
            if key not in unknown:
                unknown.add(key)
                actor.log("warning", f"not recording {key}: no message type is declared for it")
            return
        msg = actor.decode_or_drop(key, payload, topic.message)
        if msg is not None:
            recorder.write(key, msg, time.time_ns())

    site = actor.site if args.this_site_only else "*"
    actor.subscribe_raw(keys.everything(site), record, queue_size=100_000, history=True)
    actor.log("info", f"recording {keys.everything(site)} to {path}")

    def tick() -> None:  # close chunks in quiet periods too, so that a crash loses at most a second
        while actor.sleep(0.5):
            recorder.tick()

    threading.Thread(target=tick, name="recorder-tick", daemon=True).start()
    try:
        actor.run_until_stopped()
    finally:
        recorder.close()
        names = ", ".join(str(p) for p in recorder.paths)
        print(f"recorder: wrote {recorder.count} messages to {names}", flush=True)
