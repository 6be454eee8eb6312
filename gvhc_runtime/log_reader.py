"""Read a GVHC MCAP log (see ``log_writer``) back into numpy arrays, also when it was cut short.

A writer that was killed leaves a file without its summary section and footer, possibly cut in the
middle of a record. The reader streams records from the start and stops at the first record that is
incomplete (or damaged), keeping every complete chunk before it; ``LogData.truncated`` tells.

Per-tick channels are protobuf (format version 2) or JSON (version 1 files); each channel is decoded
by its MCAP message encoding: protobuf by ``proto_decode`` (numpy, many messages at a time), the records
streamed by ``mcap_records``. The arrays' names, dtypes and widths are ``log_schema``'s.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Message, Metadata, Schema

from gvhc.runtime.errors import LogFormatError
from gvhc.runtime.log_schema import FIELDS, NAN_WHEN_ABSENT, OPTIONAL_FIELDS, RESERVED_METADATA, TOPICS
from gvhc.runtime.mcap_records import ChunkMessages, RecordStream
from gvhc.runtime.proto_decode import decode_protobuf, proto_fields


@dataclass
class LogData:
    """A whole log. Per-tick channels are dicts field -> array with one row per message, in log order.

    state: "t" (T,) [s], "tick" (T,) int64, "q"/"dq"/"tau_est" (T, n_motor), "quat_wxyz" (T, 4),
        "gyro"/"acc" (T, 3), "remote" (T, 40) uint8, "base_height_m" (T,) [m] (NaN where the bridge
        had no estimate); "motor_temp" (T, n_motor) float and "motor_fault" (T, n_motor) int64 only if
        some tick had them (float with NaN rows if only some did).
    command: "t", "tick", "q"/"dq"/"tau"/"kp"/"kd" (T, n_motor).
    policy: "t", "tick" (P,), "obs" (P, n_obs), "action" (P, n_action): ticks where the policy ran;
        "recurrent" (P, n_recurrent): the recurrent state given to the policy, only if some tick had it.
    timing: "t", "tick", "lateness_s", "compute_s" (T,) [s], "overrun" (T,) bool.
    mode: "t", "tick", "mode" (T,) int64, "mode_name" (T,) str, "safety_level" (T,) int64.
    ground_truth: "t", "tick", "pos_w" (G, 3) [m], "quat_wxyz" (G, 4), "lin_vel_b" (G, 3) [m/s].
    events: [{"t", "kind", "data"}]; metadata: name -> JSON text as given to the writer;
    summary: the dict given to ``close`` (None if the run did not close the log);
    truncated: the file ended before its footer (writer killed): everything up to the last complete
    chunk is here.
    """

    metadata: dict[str, str]
    state: dict[str, np.ndarray]
    command: dict[str, np.ndarray]
    policy: dict[str, np.ndarray]
    timing: dict[str, np.ndarray]
    mode: dict[str, np.ndarray]
    ground_truth: dict[str, np.ndarray]
    events: list[dict]
    summary: dict | None
    truncated: bool


def _json_list(blobs: list[bytes]) -> list[Any]:
    """Decode many JSON messages in one parser call (much faster than one json.loads each)."""
    if not blobs:
        return []
    return json.loads(b"[" + b",".join(blobs) + b"]")


def _width(w: int | str | None, dims: dict[str, int]) -> tuple[int, ...]:
    if w is None:
        return ()
    if isinstance(w, int):
        return (w,)
    return (dims[w],) if w in dims else (0,)


def _json_columns(name: str, msgs: list[dict[str, Any]]) -> tuple[dict[str, np.ndarray], set[str]]:
    """JSON messages of one channel (format version 1) -> field -> array, names only some had."""
    spec = FIELDS.get(name, {})
    optional = OPTIONAL_FIELDS.get(name, {})
    keys: dict[str, None] = {}
    for m in msgs[:1]:
        keys.update(dict.fromkeys(m))
    for key in (*spec, *optional):
        if any(key in m for m in msgs):
            keys[key] = None
    out: dict[str, np.ndarray] = {}
    partial: set[str] = set()
    for key in keys:
        values = [m.get(key) for m in msgs]
        if any(v is None for v in values):
            # An optional field that only some ticks had: float rows, NaN where it was missing.
            shape = np.shape(next(v for v in values if v is not None))
            nan_row = np.full(shape, np.nan)
            out[key] = np.array([nan_row if v is None else v for v in values], dtype=np.float64)
            partial.add(key)
        else:
            dtype = (spec.get(key) or optional.get(key) or (None, None))[0]
            out[key] = np.array(values, dtype=dtype)  # "NaN"/"Infinity" strings become floats here
    return out, partial


def _channel_columns(
    name: str, n: int, got: dict[str, np.ndarray], partial: set[str], dims: dict[str, int]
) -> dict[str, np.ndarray]:
    """Decoded fields -> the LogData channel: spec fields first with spec dtypes, missing ones filled."""
    spec = FIELDS.get(name, {})
    optional = OPTIONAL_FIELDS.get(name, {})
    out: dict[str, np.ndarray] = {}
    for key, (dtype, width) in spec.items():
        if key in got:
            continue
        if key in NAN_WHEN_ABSENT.get(name, ()):
            out[key] = np.full((n, *_width(width, dims)), np.nan)
        elif n == 0:
            out[key] = np.zeros((0, *_width(width, dims)), dtype=dtype)
        else:  # absent from every message: protobuf's default (0, "", an empty list)
            out[key] = np.zeros((n, 0) if width is not None else (n,), dtype=dtype)
    for key, value in got.items():
        dtype = (spec.get(key) or optional.get(key) or (None, None))[0]
        if dtype is not None and key not in partial and value.dtype != dtype:
            value = value.astype(dtype)  # e.g. tick: uint64 on the wire -> int64 (2^64 - 1 -> -1)
        out[key] = value
    return {key: out[key] for key in (*[k for k in spec if k in out], *[k for k in out if k not in spec])}


def decode_messages(
    blobs: list[bytes], channel: Channel, schema: Schema | None
) -> tuple[dict[str, np.ndarray], set[str]]:
    """Messages of one channel -> (field -> array, fields only some messages had), by its encoding."""
    if channel.message_encoding == "protobuf":
        if schema is None or schema.encoding != "protobuf":
            raise ValueError(f"channel {channel.topic} is protobuf without a protobuf schema")
        return decode_protobuf(blobs, proto_fields(schema))
    if channel.message_encoding == "json":
        return _json_columns(TOPICS.get(channel.topic, ""), _json_list(blobs))
    raise ValueError(f"channel {channel.topic} has message encoding {channel.message_encoding!r}")


def _layout_dims(meta: dict[str, dict[str, str]]) -> dict[str, int]:
    raw = meta.get("gvhc_log", {})
    dims: dict[str, int] = {}
    for key in ("n_motor", "n_obs", "n_action", "n_recurrent"):
        try:
            dims[key] = int(raw[key])
        except (KeyError, ValueError):
            pass
    return dims


def read_log(path: str | Path) -> LogData:
    """Read every message of a GVHC log; a truncated file gives its complete chunks, truncated=True.

    Raises LogFormatError (naming the path) if the file cannot be read or is not MCAP.
    """
    stream = RecordStream(Path(path), chunk_messages=True)
    blobs: dict[int, list[bytes]] = {}
    meta: dict[str, dict[str, str]] = {}
    for rec in stream.records():
        if isinstance(rec, ChunkMessages):
            for cid in set(rec.channel_ids) - blobs.keys():
                blobs[cid] = []
            for cid, data in zip(rec.channel_ids, rec.data, strict=True):
                blobs[cid].append(data)
        elif isinstance(rec, Message):  # a message outside any chunk (not what the writer makes)
            blobs.setdefault(rec.channel_id, []).append(rec.data)
        elif isinstance(rec, Metadata):
            meta[rec.name] = rec.metadata
    dims = _layout_dims(meta)
    by_topic: dict[str, list[bytes]] = {}
    channel_of: dict[str, Channel] = {}
    for cid, data in blobs.items():
        channel = stream.channels.get(cid)
        if channel is not None:  # a message of an unknown channel is not part of the log
            by_topic.setdefault(channel.topic, []).extend(data)
            channel_of[channel.topic] = channel
    del blobs
    channels: dict[str, dict[str, np.ndarray]] = {}
    try:
        for topic, name in TOPICS.items():
            data = by_topic.pop(topic, [])
            got: dict[str, np.ndarray] = {}
            partial: set[str] = set()
            if data:
                channel = channel_of[topic]
                got, partial = decode_messages(data, channel, stream.schemas.get(channel.schema_id))
            channels[name] = _channel_columns(name, len(data), got, partial, dims)
        events = _json_list(by_topic.get("/events", []))
        summaries = _json_list(by_topic.get("/summary", []))
    except (ValueError, TypeError) as e:
        raise LogFormatError(f"{stream.path}: a message is not what a GVHC log holds: {e}") from e
    summary = summaries[-1] if summaries else None
    if summary is None and "summary" in meta:
        summary = json.loads(meta["summary"].get("json", "null"))
    user_meta = {
        name: rec["json"] if set(rec) == {"json"} else json.dumps(rec)
        for name, rec in meta.items()
        if name not in RESERVED_METADATA
    }
    return LogData(
        metadata=user_meta,
        events=events,
        summary=summary,
        truncated=stream.truncated,
        **channels,
    )


__all__ = ["LogData", "decode_messages", "read_log"]
