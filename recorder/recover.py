"""`llmdrone recover`: copy every complete record of a damaged recording into a valid file."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer


@dataclass(frozen=True)
class Recovered:
    messages: int
    lost_bytes: int
    """Bytes after the last complete record: the partial chunk the writer had started."""
    error: str


def recover(source: Path, target: Path) -> Recovered:
    """Copy every complete record of a damaged recording into a valid file."""
    size = source.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    out_schema: dict[int, int] = {}
    out_channel: dict[int, int] = {}
    count, error = 0, ""
    with source.open("rb") as f, target.open("wb") as out:
        writer = Writer(out)
        writer.start(profile="", library="llmdrone recover")
        reader = StreamReader(f, record_size_limit=256 * 2**20)
        good_until = 0
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    if channel.id not in out_channel:
                        schema = schemas.get(channel.schema_id)
                        if schema is not None and schema.id not in out_schema:
                            out_schema[schema.id] = writer.register_schema(
                                schema.name, schema.encoding, schema.data
                            )
                        out_channel[channel.id] = writer.register_channel(
                            channel.topic,
                            channel.message_encoding,
                            out_schema.get(channel.schema_id, 0),
                            channel.metadata,
                        )
                    writer.add_message(
                        out_channel[channel.id],
                        record.log_time,
                        record.data,
                        record.publish_time,
                        record.sequence,
                    )
                    count += 1
                good_until = f.tell()
        except (McapError, struct.error, EOFError, KeyError, ValueError) as exc:
            error = str(exc) or type(exc).__name__
        writer.finish()
    return Recovered(count, max(0, size - good_until) if error else 0, error)
