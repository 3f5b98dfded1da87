"""Writing bus messages to MCAP that Foxglove opens, and reading them back.

Every key gets a raw channel, named by the key and carrying it as ``key_expr`` metadata, with the
message type's JSON schema inlined and the message as JSON. JSON decodes back into the same
msgspec Struct, which encodes to the same msgpack bytes that were on the wire, so replay is byte
faithful. Camera frames are the exception: each is stored once, as a protobuf
``foxglove.CompressedImage`` on a channel per camera that reads back into the same Frame
(images.py). Beside these are derived Foxglove views (foxglove.py), marked ``derived``.

The writer closes a chunk at least every second, so a recorder killed with SIGKILL leaves a file
that is readable up to its last complete chunk; recover() rewrites such a file into a valid one.
"""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata as package_metadata
from pathlib import Path
from typing import IO

from foxglove import Schema as FoxgloveSchema
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

from llmdrone.base.errors import LlmDroneError
from llmdrone.recorder import images
from llmdrone.recorder.foxglove import FoxgloveViews, bus_schema, message_encoding
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout

FLUSH_EVERY_S = 1.0
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class RecordingError(LlmDroneError):
    """A file that is not a readable MCAP recording of ours."""


def environment() -> dict[str, str]:
    """What a recording says about where it was made."""
    versions = {}
    for name in (
        "llmdrone",
        "eclipse-zenoh",
        "msgspec",
        "mcap",
        "foxglove-sdk",
        "protobuf",
        "pybullet",
        "opencv-python-headless",
        "pupil-apriltags",
        "anthropic",
        "openai",
        "cflib",
        "numpy",
    ):
        try:
            versions[name] = package_metadata.version(name)
        except package_metadata.PackageNotFoundError:
            continue
    try:
        revision = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        revision = ""
    return {
        "versions": json.dumps(versions),
        "git_revision": revision or "unknown",
        "host": socket.gethostname(),
    }


@dataclass(frozen=True)
class Split:
    max_bytes: int = 0
    """Start a new file once this many bytes are written; 0 never."""
    max_seconds: float = 0.0
    """Start a new file after this long; 0 never."""


class McapRecorder:
    """A thread-safe MCAP writer of bus messages: raw channels plus Foxglove views."""

    def __init__(
        self,
        path: Path,
        *,
        layout: PadLayout | None = None,
        compression: str = "zstd",
        split: Split = Split(),
        config: dict[str, str] | None = None,
        chunk_size: int = 256 * 1024,
    ) -> None:
        self.base = path
        self.compression = COMPRESSIONS[compression]
        self.split = split
        self.chunk_size = chunk_size
        self.paths: list[Path] = []
        self.count = 0
        self._views = FoxgloveViews(layout or PadLayout())
        self._session_info = {**environment(), "config": json.dumps(config or {})}
        self._requests: list[str] = []
        """The design requests whose builds ended in the current file."""
        self._lock = threading.Lock()
        self._closed = False
        self._open_next()

    # --- files -----------------------------------------------------------------------------------

    def _part_path(self, part: int) -> Path:
        return self.base.with_name(f"{self.base.stem}_{part}{self.base.suffix}")

    def _open_next(self) -> None:
        """Open the next part. A file is never overwritten: a recorder that restarts, or finds an
        earlier recording at its path, goes on in the next free part, FILE_<n>.mcap."""
        splitting = bool(self.split.max_bytes or self.split.max_seconds)
        if not splitting and not self.base.exists():
            part, path = 0, self.base
        else:
            part = 0 if splitting else 1
            while self._part_path(part).exists():
                part += 1
            path = self._part_path(part)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.paths.append(path)
        self._file: IO[bytes] = path.open("xb")
        self._writer = Writer(self._file, compression=self.compression, chunk_size=self.chunk_size)
        self._writer.start(profile="", library="llmdrone")
        self._writer.add_metadata("llmdrone", {**self._session_info, "part": str(part)})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._image_channels: dict[images.ImageChannel, int] = {}
        self._opened = time.monotonic()
        self._flushed = time.monotonic()
        self._pending = 0
        self._requests = []

    def _finish_file(self) -> None:
        if self._requests:
            self._writer.add_metadata("build", {"requests": json.dumps(self._requests)})
        self._writer.finish()
        self._file.close()

    def _maybe_split(self) -> None:
        # The writer holds chunks in memory until it flushes, so count what it holds at full size.
        too_big = self.split.max_bytes and self._file.tell() + self._pending >= self.split.max_bytes
        too_old = self.split.max_seconds and time.monotonic() - self._opened >= self.split.max_seconds
        if too_big or too_old:
            self._finish_file()
            self._open_next()

    # --- writing ---------------------------------------------------------------------------------

    def write(self, key: str, msg: m.Message, log_time_ns: int) -> None:
        with self._lock:
            if self._closed:
                return
            self._maybe_split()
            stamp = getattr(msg, "stamp_ns", log_time_ns)
            if isinstance(msg, m.Frame) and images.storable(msg):
                self._add(self._image_channel(key, msg), log_time_ns, images.encode(msg), stamp, msg.seq)
            else:
                channel = self._channel(key, bus_schema(type(msg)), {"key_expr": key})
                self._add(channel, log_time_ns, codec.to_json(msg), stamp, self.count)
            self.count += 1
            site = key.split("/")[1]  # llmdrone/<site>/...: only declared keys reach the recorder
            for view in self._views.views(site, msg, log_time_ns):
                channel = self._channel(view.topic, view.schema, {"key_expr": key, "derived": "true"})
                self._add(channel, log_time_ns, view.data, stamp, self.count)
            if isinstance(msg, m.BuildResult):
                self._requests.append(msg.request)
            self._flush_if_due()

    def _add(self, channel: int, log_time_ns: int, data: bytes, publish_time_ns: int, sequence: int) -> None:
        self._writer.add_message(channel, log_time_ns, data, publish_time_ns, sequence)
        self._pending += len(data)

    def tick(self) -> None:
        """Close the chunk in progress if it is older than a second; call this when idle too."""
        with self._lock:
            if not self._closed:
                self._flush_if_due()

    def _flush_if_due(self) -> None:
        if time.monotonic() - self._flushed >= FLUSH_EVERY_S:
            self._writer.flush()
            self._flushed = time.monotonic()
            self._pending = 0

    def _channel(self, topic: str, schema: FoxgloveSchema, metadata: dict[str, str]) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._writer.register_channel(
                topic=topic,
                message_encoding=message_encoding(schema),
                schema_id=self._schema(schema),
                metadata=metadata,
            )
        return channel

    def _image_channel(self, key: str, frame: m.Frame) -> int:
        wanted = images.ImageChannel.of(key, frame)
        channel = self._image_channels.get(wanted)
        if channel is None:
            channel = self._image_channels[wanted] = self._writer.register_channel(
                topic=wanted.topic,
                message_encoding=images.ENCODING,
                schema_id=self._schema(images.SCHEMA),
                metadata=wanted.metadata(),
            )
        return channel

    def _schema(self, schema: FoxgloveSchema) -> int:
        schema_id = self._schemas.get(schema.name)
        if schema_id is None:
            schema_id = self._schemas[schema.name] = self._writer.register_schema(
                name=schema.name, encoding=schema.encoding, data=schema.data
            )
        return schema_id

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._finish_file()


# --- reading ---------------------------------------------------------------------------------------


def _derived(channel: Channel) -> bool:
    return channel.metadata.get("derived") == "true"


def _bus_key(channel: Channel) -> str:
    """The bus key whose messages a channel holds: a raw channel is named by it."""
    return channel.metadata.get("key_expr", channel.topic)


def iter_raw(path: Path, only: keys.Topic | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """The records of the channels that hold bus messages (raw channels and camera images), in
    log-time order; only one topic's if given."""
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            topics = None
            if only is not None:
                summary = reader.get_summary()
                channels = summary.channels.values() if summary else []
                topics = [c.topic for c in channels if not _derived(c) and keys.topic_of(_bus_key(c)) is only]
            for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                if not _derived(channel):
                    yield schema, channel, message
    except (McapError, struct.error, EOFError) as exc:
        raise RecordingError(
            f"{path} is not a readable recording: {exc}. If it was cut short, try `llmdrone record recover`."
        ) from exc


def read_messages(path: Path, only: keys.Topic | None = None) -> Iterator[tuple[str, m.Message, int]]:
    """Every bus message of a recording (or of one topic) as ``(key, message, log_time_ns)``, in
    log-time order. Channels whose key is not one of ours are skipped."""
    frames = images.ImageReader()
    for schema, channel, message in iter_raw(path, only):
        key = _bus_key(channel)
        topic = keys.topic_of(key)
        if topic is None:
            continue
        try:
            if images.holds_images(channel):
                msg: m.Message = frames.frame(schema, channel, message)
            else:
                msg = codec.from_json(message.data, topic.message)
        except codec.DecodeError as exc:
            raise RecordingError(f"{path}: a message on {channel.topic} does not decode: {exc}") from exc
        yield key, msg, message.log_time


def summary(path: Path) -> dict[str, int]:
    """Message counts per topic, from the file's summary section."""
    try:
        with path.open("rb") as f:
            info = make_reader(f).get_summary()
    except (McapError, struct.error, EOFError) as exc:
        raise RecordingError(f"{path} is not a readable recording: {exc}") from exc
    if info is None or info.statistics is None:
        return {}
    counts: dict[str, int] = {}
    for channel_id, count in info.statistics.channel_message_counts.items():
        topic = info.channels[channel_id].topic  # a camera whose size changed has two channels
        counts[topic] = counts.get(topic, 0) + count
    return counts
