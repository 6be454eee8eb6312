"""MCAP records streamed from the start of a file, also when it was cut short: complete chunks are kept, the
first incomplete or damaged record ends the stream (``RecordStream.truncated``). Used by the log reader."""

from __future__ import annotations

import functools
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, McapRecord, Message,
    Metadata, MetadataIndex, Schema, Statistics, SummaryOffset,
)  # fmt: skip

from gvhc.runtime.errors import LogFormatError

MCAP_MAGIC = b"\x89MCAP0\r\n"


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
