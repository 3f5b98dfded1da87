"""Writing bus messages to MCAP and reading them back.

Each key gets its own channel, named by the key, with the message type's JSON schema; messages are
stored as JSON so that any MCAP tool can show them.
"""

from __future__ import annotations

import json
import struct
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m

SCHEMA_PREFIX = "llmdrone."


class McapRecorder:
    """A thread-safe MCAP writer of bus messages, one channel per key."""

    def __init__(self, path: Path, compression: CompressionType = CompressionType.ZSTD) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: IO[bytes] = path.open("wb")
        self._writer = Writer(self._file, compression=compression)
        self._writer.start(profile="", library="llmdrone")
        self._schemas: dict[type[m.Message], int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self.count = 0
        self._closed = False

    def write(self, key: str, msg: m.Message, log_time_ns: int) -> None:
        with self._lock:
            if self._closed:
                return
            channel = self._channels.get(key)
            if channel is None:
                channel = self._channels[key] = self._writer.register_channel(
                    topic=key,
                    message_encoding="json",
                    schema_id=self._schema(type(msg)),
                    metadata={"key_expr": key},
                )
            stamp = getattr(msg, "stamp_ns", log_time_ns)
            self._writer.add_message(channel, log_time_ns, codec.to_json(msg), stamp, self.count)
            self.count += 1

    def _schema(self, type_: type[m.Message]) -> int:
        schema = self._schemas.get(type_)
        if schema is None:
            schema = self._schemas[type_] = self._writer.register_schema(
                name=SCHEMA_PREFIX + type_.__name__,
                encoding="jsonschema",
                data=json.dumps(codec.json_schema(type_)).encode(),
            )
        return schema

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._writer.finish()
                self._file.close()


class RecordingError(ValueError):
    """A file that is not a readable MCAP recording of ours."""


def read_messages(path: Path) -> Iterator[tuple[str, m.Message, int]]:
    """Every message of a recording as ``(key, message, log_time_ns)``, in log-time order.
    Channels whose key is not one of ours are skipped."""
    with path.open("rb") as f:
        try:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                topic = keys.topic_of(channel.topic)
                if topic is not None:
                    yield channel.topic, codec.from_json(message.data, topic.type), message.log_time
        except (McapError, codec.DecodeError, struct.error, EOFError) as exc:
            raise RecordingError(f"{path} is not a readable recording: {exc}") from exc


def summary(path: Path) -> dict[str, Any]:
    """Message counts per channel, from the file's summary section."""
    with path.open("rb") as f:
        info = make_reader(f).get_summary()
    if info is None or info.statistics is None:
        return {}
    return {info.channels[cid].topic: count for cid, count in info.statistics.channel_message_counts.items()}
