"""``gvhc log info FILE``: what a GVHC MCAP log holds, without decoding every message."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema

from gvhc.runtime.errors import LogFormatError
from gvhc.runtime.log_reader import decode_messages
from gvhc.runtime.mcap_records import MCAP_MAGIC, ChunkMessages, RecordStream
from gvhc.runtime.log_schema import RESERVED_METADATA


@dataclass
class _Info:
    truncated: bool
    damage: str = ""
    counts: dict[str, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int = 0
    first_state: bytes | None = None
    last_state: bytes | None = None
    state_channel: Channel | None = None
    state_schema: Schema | None = None
    summary_blob: bytes | None = None
    meta: dict[str, dict[str, str]] = field(default_factory=dict)


def _from_summary_section(path: Path) -> _Info | None:
    """A complete file: counts, times and metadata from its summary section, reading two chunks at most.

    None when the file has no usable footer/summary (then the caller streams the whole file)."""
    try:
        with open(path, "rb") as f:
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
            if f.read() != MCAP_MAGIC:
                return None
            f.seek(0)
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            stats = summary.statistics
            info = _Info(truncated=False)
            for cid, channel in summary.channels.items():
                info.counts[channel.topic] = stats.channel_message_counts.get(cid, 0)
            if stats.message_count:
                info.first_ns, info.last_ns = stats.message_start_time, stats.message_end_time
            info.meta = {m.name: m.metadata for m in reader.iter_metadata()}
            if info.counts.get("/state"):
                info.state_schema, info.state_channel, first = next(reader.iter_messages(topics=["/state"]))
                info.first_state = first.data
                info.last_state = next(reader.iter_messages(topics=["/state"], reverse=True))[2].data
            if info.counts.get("/summary"):
                info.summary_blob = next(reader.iter_messages(topics=["/summary"], reverse=True))[2].data
            return info
    except Exception:  # noqa: BLE001 - any trouble with the index: fall back to reading the stream
        return None


def _from_stream(path: Path) -> _Info:
    """Any file, also a truncated one: count every record in file order."""
    stream = RecordStream(path, chunk_messages=True)
    info = _Info(truncated=False)
    counts = info.counts
    for rec in stream.records():
        if isinstance(rec, ChunkMessages):
            messages = zip(rec.channel_ids, rec.log_times, rec.data, strict=True)
        elif isinstance(rec, Message):  # outside any chunk (not what the writer makes)
            messages = zip((rec.channel_id,), (rec.log_time,), (rec.data,), strict=True)
        elif isinstance(rec, Metadata):
            info.meta[rec.name] = rec.metadata
            continue
        else:
            continue
        for cid, ns, data in messages:
            topic = stream.topics.get(cid, f"<channel {cid}>")
            counts[topic] = counts.get(topic, 0) + 1
            info.first_ns = ns if info.first_ns is None else min(info.first_ns, ns)
            info.last_ns = max(info.last_ns, ns)
            if topic == "/state":
                if info.first_state is None:
                    info.first_state = data
                    info.state_channel = stream.channels.get(cid)
                    if info.state_channel is not None:
                        info.state_schema = stream.schemas.get(info.state_channel.schema_id)
                info.last_state = data
            elif topic == "/summary":
                info.summary_blob = data
    info.truncated, info.damage = stream.truncated, stream.damage
    return info


def _ticks(info: _Info, first: bytes | None, last: bytes | None) -> tuple[int, int] | None:
    """The tick of the first and the last /state message, if they can be decoded."""
    if first is None or last is None or info.state_channel is None:
        return None
    try:
        got, _ = decode_messages([first, last], info.state_channel, info.state_schema)
        t0, t1 = got["tick"].astype(np.int64).tolist()  # uint64 on the wire: 2^64 - 1 (a NaN tick) is -1
    except (KeyError, ValueError, TypeError):
        return None
    return t0, t1


def format_log_info(path: str | Path) -> str:
    """Channels with message counts, duration [s], tick count and range, truncation, metadata keys and
    the run summary (indented JSON), as text for a terminal. Raises LogFormatError for a non-MCAP file.

    A complete file is described from its summary section (instant even for hours of log); a
    truncated one is read through to its last complete chunk."""
    path = Path(path)
    if path.is_file() and path.stat().st_size == 0:
        raise LogFormatError(f"{path}: empty (0 bytes): not a log (the run that was to write it never started it)")
    info = _from_summary_section(path) if path.is_file() else None
    if info is None:
        info = _from_stream(path)
    counts, meta = info.counts, info.meta
    first_ns, last_ns = info.first_ns, info.last_ns
    first_state, last_state, summary_blob = info.first_state, info.last_state, info.summary_blob

    size = path.stat().st_size
    lines = [f"file:      {path} ({size / 1e6:.2f} MB)"]
    if info.truncated:
        why = f"; stopped at damage: {info.damage}" if info.damage else ""
        lines.append(
            "status:    TRUNCATED (no footer: the writer was killed; "
            f"read up to its last complete chunk{why})"
        )
    elif not counts.get("/state"):
        lines.append("status:    complete, but no ticks: the run ended before its first tick")
    else:
        lines.append("status:    complete")
    layout = meta.get("gvhc_log")
    if layout:
        lines.append(
            f"layout:    n_motor {layout.get('n_motor')}, n_obs {layout.get('n_obs')}, "
            f"n_action {layout.get('n_action')} (format {layout.get('format')} v{layout.get('version')})"
        )
    if first_ns is None:
        lines.append("duration:  no messages")
    else:
        span = f"log time {first_ns / 1e9:.3f} .. {last_ns / 1e9:.3f} s"
        lines.append(f"duration:  {(last_ns - first_ns) / 1e9:.3f} s ({span})")
    n_ticks = counts.get("/state", 0)
    ticks = _ticks(info, first_state, last_state)
    if ticks is not None:
        lines.append(f"ticks:     {n_ticks} (tick {ticks[0]} .. {ticks[1]})")
    else:
        lines.append(f"ticks:     {n_ticks}")
    lines.append("channels:")
    width = max((len(t) for t in counts), default=0)
    lines += [f"  {topic:<{width}}  {n:>9d}" for topic, n in counts.items()] or ["  (none)"]
    user = [name for name in meta if name not in RESERVED_METADATA]
    lines.append(f"metadata:  {', '.join(user) if user else '(none)'}")
    summary = json.loads(summary_blob) if summary_blob else None
    if summary is None and "summary" in meta:
        summary = json.loads(meta["summary"].get("json", "null"))
    if summary is None:
        lines.append("summary:   (none: the run did not close the log)")
    else:
        lines.append("summary:")
        lines += ["  " + line for line in json.dumps(summary, indent=2, sort_keys=True).splitlines()]
    return "\n".join(lines)


__all__ = ["format_log_info"]
