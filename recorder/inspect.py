"""`llmdrone inspect`: what a recording holds, like `mcap info`."""

from __future__ import annotations

import struct
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from llmdrone.recorder.mcapfile import RecordingError


def describe(path: Path) -> str:
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            info = reader.get_summary()
            metadata = list(reader.iter_metadata())
    except (McapError, struct.error, EOFError) as exc:
        raise RecordingError(
            f"{path} is not a readable recording: {exc}. If it was cut short, try `llmdrone record recover`."
        ) from exc
    if info is None or info.statistics is None:
        raise RecordingError(f"{path} has no summary section; `llmdrone record recover` can rebuild one")
    stats = info.statistics
    duration_s = max(0, stats.message_end_time - stats.message_start_time) / 1e9
    compressions = sorted({c.compression or "none" for c in info.chunk_indexes})
    lines = [
        f"file:        {path} ({path.stat().st_size / 1e6:.2f} MB)",
        f"library:     {header.library}",
        f"messages:    {stats.message_count}",
        f"duration:    {duration_s:.2f} s",
        f"chunks:      {stats.chunk_count} ({', '.join(compressions) or 'none'})",
        f"channels:    {stats.channel_count}",
        f"metadata:    {', '.join(r.name for r in metadata) or 'none'}",
        "",
        f"{'count':>7} {'Hz':>7}  {'schema':<26} topic",
    ]
    for channel_id, channel in sorted(info.channels.items(), key=lambda c: c[1].topic):
        count = stats.channel_message_counts.get(channel_id, 0)
        schema = info.schemas.get(channel.schema_id)
        rate = count / duration_s if duration_s else 0.0
        derived = "  (derived)" if channel.metadata.get("derived") == "true" else ""
        lines.append(
            f"{count:>7} {rate:>7.2f}  {schema.name if schema else '-':<26} {channel.topic}{derived}"
        )
    return "\n".join(lines)
