"""Read a GVHC MCAP log (see ``log_writer``) back into numpy arrays, also when it was cut short.

A writer that was killed leaves a file without its summary section and footer, possibly cut in the
middle of a record. The reader streams records from the start and stops at the first record that is
incomplete (or damaged), keeping every complete chunk before it; ``LogData.truncated`` tells.

Per-tick channels are protobuf (format version 2) or JSON (version 1 files); each channel is decoded
by its MCAP message encoding. Protobuf messages are decoded with numpy, many at a time, from the
field table in the channel's own schema (a FileDescriptorSet): messages of the same length are one
byte matrix, the first one is parsed field by field and every other row that has the same field keys,
length prefixes and varint extents at the same places decodes with the same column slices (a row
that differs starts a group of its own). Any valid protobuf decodes (fields in any order, unknown
fields skipped, unpacked repeated fields); only what a GVHC writer writes is fast.
"""

from __future__ import annotations

import functools
import json
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, McapRecord, Message,
    Metadata, MetadataIndex, Schema, Statistics, SummaryOffset,
)  # fmt: skip

from gvhc.runtime.errors import LogFormatError
from gvhc.runtime.log_schema import FIELDS, NAN_WHEN_ABSENT, OPTIONAL_FIELDS, RESERVED_METADATA, TOPICS

MCAP_MAGIC = b"\x89MCAP0\r\n"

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


class _Cut(Exception):
    """The file ends inside a record."""


class _ExactReader:
    """read(n) returns exactly n bytes or raises _Cut.

    The mcap stream reader accepts short reads silently (a cut chunk would then fail later, or not at
    all for uncompressed data); this makes every cut a clean, recognisable stop.
    """

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f = f
        self._left = size

    def read(self, n: int) -> bytes:
        if n > self._left:  # don't even allocate a record the file cannot hold
            raise _Cut()
        data = self._f.read(n)
        if len(data) != n:
            raise _Cut()
        self._left -= n
        return data


@dataclass
class ChunkMessages:
    """The messages of one chunk, in file order (``RecordStream(chunk_messages=True)``): parallel lists,
    much cheaper than one ``Message`` object each."""

    channel_ids: list[int]
    log_times: list[int]
    data: list[bytes]


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_HEAD_AND_MESSAGE = struct.Struct("<BQHIQ")  # record head + the message head up to its log time


@functools.cache
def _zstd() -> Any:
    """One zstd decompression context for the process (making one per chunk costs ~0.4 ms)."""
    import zstandard

    return zstandard.ZstdDecompressor()


def _chunk_bytes(chunk: Chunk) -> bytes:
    """The uncompressed records of a chunk, CRC checked."""
    if chunk.compression == "zstd":
        data: bytes = _zstd().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f"chunk holds {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return data


def _chunk_records(chunk: Chunk, chunk_messages: bool) -> list[McapRecord | ChunkMessages]:
    """The records inside a chunk: schemas and channels, then the messages (one ChunkMessages, or
    ``Message`` records in file order)."""
    data = _chunk_bytes(chunk)
    out: list[McapRecord | ChunkMessages] = []
    cids: list[int] = []
    times: list[int] = []
    blobs: list[bytes] = []
    head, message_head = _HEAD_AND_MESSAGE.unpack_from, _MESSAGE_HEAD.unpack_from
    message, short = int(Opcode.MESSAGE), _HEAD_AND_MESSAGE.size
    at, end_of_chunk = 0, len(data)
    while at < end_of_chunk:
        # This loop runs once per message of the log: one unpack for the record and message heads.
        if at + short <= end_of_chunk:
            opcode, length, cid, _, log_time = head(data, at)
        elif at + 9 <= end_of_chunk:
            (opcode, length), cid, log_time = _RECORD_HEAD.unpack_from(data, at), -1, -1
        else:
            raise ValueError("chunk ends inside a record header")
        end = at + 9 + length
        if end > end_of_chunk:
            raise ValueError("chunk ends inside a record")
        if opcode == message:
            if length < 22:
                raise ValueError("message record too short")
            if chunk_messages:
                cids.append(cid)
                times.append(log_time)
                blobs.append(data[at + 31 : end])
            else:
                cid, sequence, log_time, publish_time = message_head(data, at + 9)
                out.append(Message(channel_id=cid, log_time=log_time, data=data[at + 31 : end],
                                   publish_time=publish_time, sequence=sequence))  # fmt: skip
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            stream = ReadDataStream(BytesIO(data[at + 9 : end]))
            out.append(Channel.read(stream) if opcode == Opcode.CHANNEL else Schema.read(stream))
        at = end  # other record types in a chunk: skipped, as the spec says
    if chunk_messages and cids:
        out.append(ChunkMessages(cids, times, blobs))
    return out


# Top-level records RecordStream parses (with mcap's record classes); others are skipped, message
# indexes too: they only repeat, entry by entry, what the chunk holds (and cost more to parse than it).
_RECORD_TYPES: dict[int, Any] = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.CHUNK: Chunk, Opcode.METADATA: Metadata, Opcode.DATA_END: DataEnd,
    Opcode.ATTACHMENT: Attachment, Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.STATISTICS: Statistics, Opcode.METADATA_INDEX: MetadataIndex, Opcode.SUMMARY_OFFSET: SummaryOffset,
}  # fmt: skip


def _read_record(opcode: int, body: bytes) -> McapRecord | None:
    kind = _RECORD_TYPES.get(opcode)
    if opcode == Opcode.MESSAGE:
        return Message.read(ReadDataStream(BytesIO(body)), len(body))
    return None if kind is None else kind.read(ReadDataStream(BytesIO(body)))


@dataclass
class RecordStream:
    """Records of an MCAP file in file order; ``truncated``/``damage`` are set once iteration ends.

    A chunk's records come only once the whole chunk has been read and its CRC checked (and the data
    section CRC is checked at DataEnd, when the writer wrote one). With ``chunk_messages`` a chunk's
    messages come as one ``ChunkMessages`` instead of ``Message`` records. Message index records are
    skipped."""

    path: Path
    chunk_messages: bool = False
    truncated: bool = False
    damage: str = ""
    topics: dict[int, str] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)

    def records(self) -> Iterator[McapRecord | ChunkMessages]:
        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed below, in the generator
        except OSError as e:
            raise LogFormatError(f"cannot read log {self.path}: {e.strerror}") from e
        with f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC[: len(head)]:
                raise LogFormatError(
                    f"{self.path} is not an MCAP file (it does not start with the MCAP magic)"
                )
            if len(head) < len(MCAP_MAGIC):  # empty or cut inside the magic: a writer killed at once
                self.truncated = True
                return
            source = _ExactReader(f, size - len(MCAP_MAGIC))
            crc = zlib.crc32(MCAP_MAGIC)
            ended = False
            while True:
                try:
                    record_head = source.read(9)
                    opcode, length = _RECORD_HEAD.unpack(record_head)
                    body = source.read(length)
                    if opcode == Opcode.MESSAGE_INDEX:
                        crc = zlib.crc32(body, zlib.crc32(record_head, crc))
                        continue
                    rec = _read_record(opcode, body)
                    if isinstance(rec, DataEnd) and rec.data_section_crc and rec.data_section_crc != crc:
                        raise ValueError("data section CRC mismatch")
                    crc = zlib.crc32(body, zlib.crc32(record_head, crc))
                    if isinstance(rec, Footer):
                        if source.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                            raise ValueError("no MCAP magic after the footer")
                        ended = True
                    recs = _chunk_records(rec, self.chunk_messages) if isinstance(rec, Chunk) else [rec]
                except _Cut:
                    break
                except Exception as e:  # noqa: BLE001 - any damage past the header ends the readable part
                    self.damage = f"{type(e).__name__}: {e}"
                    break
                for r in recs:
                    if isinstance(r, Channel):
                        self.topics[r.id] = r.topic
                        self.channels[r.id] = r
                    elif isinstance(r, Schema):
                        self.schemas[r.id] = r
                    if r is not None:
                        yield r
                if ended:
                    break
            self.truncated = not ended


# ---------------------------------------------------------------------------------- protobuf

# google.protobuf.FieldDescriptorProto.Type numbers
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = 1, 2, 3, 4, 5, 6, 7, 8, 9
_BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64, _SINT32, _SINT64 = 12, 13, 14, 15, 16, 17, 18
_FIXED_DTYPE = {_DOUBLE: "<f8", _FIXED64: "<u8", _SFIXED64: "<i8", _FLOAT: "<f4", _FIXED32: "<u4",
                _SFIXED32: "<i4"}  # fmt: skip
_VARINT_TYPES = {_INT64, _UINT64, _INT32, _BOOL, _UINT32, _ENUM, _SINT32, _SINT64}


@dataclass(frozen=True)
class ProtoField:
    name: str
    type: int  # FieldDescriptorProto.Type
    repeated: bool
    presence: bool  # proto3 ``optional`` / proto2 optional: absent differs from the default


def proto_fields(schema: Schema) -> dict[int, ProtoField]:
    """field number -> ProtoField of the message ``schema.name`` in the schema's FileDescriptorSet."""
    from google.protobuf import descriptor_pb2

    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    except Exception as e:  # google.protobuf.message.DecodeError
        raise ValueError(f"schema {schema.name!r} is not a FileDescriptorSet: {e}") from e
    want = schema.name.lstrip(".")
    for file in fds.file:
        for msg in file.message_type:
            if (f"{file.package}.{msg.name}" if file.package else msg.name) != want:
                continue
            proto2 = file.syntax in ("", "proto2")
            return {
                f.number: ProtoField(
                    name=f.name,
                    type=f.type,
                    repeated=f.label == f.LABEL_REPEATED,
                    presence=f.label != f.LABEL_REPEATED and (f.proto3_optional or proto2),
                )
                for f in msg.field
            }
    raise ValueError(f"schema {schema.name!r} does not define message {want!r}")


def _varint(b: bytes, at: int) -> tuple[int, int]:
    """(value, end) of the varint at b[at]."""
    value = shift = 0
    for i in range(at, min(at + 10, len(b))):
        byte = b[i]
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value & 0xFFFFFFFFFFFFFFFF, i + 1
        shift += 7
    raise ValueError("cut or overlong varint")


def _wire_layout(b: bytes) -> tuple[list[tuple[int, int, int, int]], list[int], list[int]]:
    """Parse one message: fields (number, wire type, value start, value end), positions of its key and
    length bytes, positions of its varint value bytes."""
    fields, structure, varints = [], [], []
    at, n = 0, len(b)
    while at < n:
        key, start = _varint(b, at)
        structure.extend(range(at, start))
        number, wire = key >> 3, key & 7
        if number == 0:
            raise ValueError("field number 0")
        if wire == 0:
            _, end = _varint(b, start)
            varints.extend(range(start, end))
        elif wire == 1:
            end = start + 8
        elif wire == 5:
            end = start + 4
        elif wire == 2:
            length, value_at = _varint(b, start)
            structure.extend(range(start, value_at))
            start, end = value_at, value_at + length
        else:
            raise ValueError(f"wire type {wire} (groups are not supported)")
        if end > n:
            raise ValueError("message ends inside a field")
        fields.append((number, wire, start, end))
        at = end
    return fields, structure, varints


def _varint_column(block: np.ndarray) -> np.ndarray:
    """(k, m) bytes of one varint per row -> (k,) uint64."""
    out = np.zeros(len(block), np.uint64)
    for j in range(block.shape[1]):
        out |= (block[:, j] & 0x7F).astype(np.uint64) << np.uint64(7 * j)
    return out


def _from_varint(u: np.ndarray, type_: int) -> np.ndarray:
    if type_ == _BOOL:
        return u != 0
    if type_ in (_UINT64, _UINT32):
        return u if type_ == _UINT64 else u & np.uint64(0xFFFFFFFF)
    if type_ in (_SINT32, _SINT64):
        return (u >> np.uint64(1)).astype(np.int64) ^ -(u & np.uint64(1)).astype(np.int64)
    return u.view(np.int64)  # int32/int64/enum: a negative int32 is sign-extended to 64 bits


def _strings(block: np.ndarray) -> np.ndarray:
    """(k, m) UTF-8 bytes -> (k,) str (few distinct values: decoded once each)."""
    k, m = block.shape
    if m == 0:
        return np.full(k, "", dtype=np.str_)
    uniq, inverse = np.unique(np.ascontiguousarray(block).view(f"V{m}").ravel(), return_inverse=True)
    names = np.array([bytes(u).decode("utf-8", errors="replace") for u in uniq], dtype=np.str_)
    return names[inverse.ravel()]


def _view(block: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """(k, m) bytes -> (k, m / itemsize) numbers, without a copy where numpy can (rows of a matrix)."""
    try:
        return block.view(dtype)
    except ValueError:
        return np.ascontiguousarray(block).view(dtype)


def _group_values(
    mat: np.ndarray, layout: list[tuple[int, int, int, int]], fields: dict[int, ProtoField]
) -> dict[str, np.ndarray]:
    """Decode rows of identical wire layout: field name -> (k, ...) array."""
    k = len(mat)
    values: dict[str, np.ndarray] = {}
    pieces: dict[str, list[np.ndarray]] = {}
    for number, wire, start, end in layout:
        f = fields.get(number)
        if f is None:
            continue  # unknown field: skipped, as protobuf does
        block = mat[:, start:end]
        t = f.type
        if wire == 2 and t == _STRING:
            value = _strings(block)
        elif wire == 2 and t == _BYTES:
            value = block.copy()
        elif wire == 2 and t in _FIXED_DTYPE and f.repeated:  # packed fixed-size numbers
            dtype = np.dtype(_FIXED_DTYPE[t])
            if (end - start) % dtype.itemsize:
                raise ValueError(f"packed field {f.name} of {end - start} bytes")
            value = _view(block, dtype).reshape(k, -1)
        elif wire == 2 and t in _VARINT_TYPES and f.repeated:  # packed varints: rare, row by row
            rows = []
            for row in block:
                b, at, row_values = row.tobytes(), 0, []
                while at < len(b):
                    v, at = _varint(b, at)
                    row_values.append(v)
                rows.append(row_values)
            if len({len(r) for r in rows}) > 1:
                raise ValueError(f"packed field {f.name} has different lengths in one group")
            value = _from_varint(np.array(rows, dtype=np.uint64).reshape(k, -1), t)
        elif (wire == 1 and _FIXED_DTYPE.get(t, "")[-1:] == "8") or (
            wire == 5 and _FIXED_DTYPE.get(t, "")[-1:] == "4"
        ):
            value = _view(block, np.dtype(_FIXED_DTYPE[t]))[:, 0]
        elif wire == 0 and t in _VARINT_TYPES:
            value = _from_varint(_varint_column(block), t)
        else:  # a sub-message, or a wire type that does not fit the field: unknown, as protobuf has it
            continue
        if f.repeated and t not in (_STRING, _BYTES):
            pieces.setdefault(f.name, []).append(value.reshape(k, -1))
        else:
            values[f.name] = value  # a singular field given twice: the last one counts
    for name, parts in pieces.items():
        values[name] = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
    return values


_BATCH = 16384  # messages decoded as one byte matrix at most (bounds the temporary copies)


def decode_protobuf(
    blobs: list[bytes], fields: dict[int, ProtoField]
) -> tuple[dict[str, np.ndarray], set[str]]:
    """Messages -> (field name -> array with one row per message, names that only some messages had).

    A field no message has is left out. One that only some have: NaN (float) on the others if it is
    repeated or has presence, else its default (0, False, ""), as protobuf reads an absent field."""
    n = len(blobs)
    groups: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    lengths = np.fromiter(map(len, blobs), dtype=np.int64, count=n)
    order = np.argsort(lengths, kind="stable")
    cuts = np.flatnonzero(np.diff(lengths[order])) + 1
    batches = (part[i : i + _BATCH] for part in np.split(order, cuts) for i in range(0, len(part), _BATCH))
    for same in batches if n else ():
        size = int(lengths[same[0]])
        mat = np.frombuffer(b"".join([blobs[i] for i in same.tolist()]), np.uint8).reshape(len(same), size)
        left = np.arange(len(same))
        while len(left):
            layout, structure, varints = _wire_layout(mat[left[0]].tobytes())
            sub = mat if len(left) == len(mat) else mat[left]
            ok = np.ones(len(left), bool)
            if structure:
                ok &= (sub[:, structure] == sub[0, structure]).all(axis=1)
            if varints:
                ok &= ((sub[:, varints] ^ sub[0, varints]) & 0x80 == 0).all(axis=1)
            every = bool(ok.all())
            groups.append((same[left[ok]], _group_values(sub if every else sub[ok], layout, fields)))
            left = left[~ok]
    by_name = {f.name: f for f in fields.values()}
    out: dict[str, np.ndarray] = {}
    partial: set[str] = set()
    for number in sorted(fields):
        name = fields[number].name
        parts = [(rows, values[name]) for rows, values in groups if name in values]
        if not parts:
            continue
        shapes = {v.shape[1:] for _, v in parts}
        if len(shapes) > 1:
            raise ValueError(f"field {name} has different lengths: {sorted(s[0] for s in shapes if s)}")
        covered = sum(len(rows) for rows, _ in parts)
        f = by_name[name]
        if covered == n:
            arr = np.empty((n, *shapes.pop()), dtype=np.result_type(*(v for _, v in parts)))
        elif f.repeated or f.presence:
            arr = np.full((n, *shapes.pop()), np.nan)
            partial.add(name)
        else:
            arr = np.zeros((n, *shapes.pop()), dtype=np.result_type(*(v for _, v in parts)))
        for rows, v in parts:
            first = int(rows[0])
            if int(rows[-1]) - first + 1 == len(rows):  # consecutive messages (ascending: stable sort)
                arr[first : first + len(rows)] = v
            else:
                arr[rows] = v
        out[name] = arr
    return out, partial


# ---------------------------------------------------------------------------------- channels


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


__all__ = [
    "ChunkMessages", "LogData", "MCAP_MAGIC", "RecordStream", "decode_messages",
    "decode_protobuf", "proto_fields", "read_log",
]  # fmt: skip
