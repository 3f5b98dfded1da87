"""The recorder actor: writes every message under the project's root key to one MCAP file."""

from __future__ import annotations

import argparse
import time
from datetime import datetime
from pathlib import Path

from llmdrone.actors.runtime import Actor
from llmdrone.recorder.mcapfile import McapRecorder
from llmdrone.schemas import keys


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
    parser.add_argument("--all-sites", action="store_true", help="record every site, not only this one")


def run(actor: Actor, args: argparse.Namespace) -> None:
    path = args.output or default_output()
    recorder = McapRecorder(path)
    unknown: set[str] = set()

    def record(sample: tuple[str, bytes]) -> None:
        key, payload = sample
        topic = keys.topic_of(key)
        if topic is None:
            if key not in unknown:
                unknown.add(key)
                actor.log("warning", f"not recording {key}: no message type is declared for it")
            return
        msg = actor.decode_or_drop(key, payload, topic.type)
        if msg is not None:
            recorder.write(key, msg, time.time_ns())

    site = "*" if args.all_sites else actor.site
    actor.subscribe_raw(keys.everything(site), record, queue_size=100_000)
    actor.log("info", f"recording {keys.everything(site)} to {path}")
    try:
        actor.run_until_stopped()
    finally:
        recorder.close()
        print(f"recorder: wrote {recorder.count} messages to {path}", flush=True)
