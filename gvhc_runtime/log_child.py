"""The log writer's child process: reads the slots the parent's ``McapLogWriter`` finishes in the shared
ring, encodes each tick row as the protobuf messages of ``log_schema.PROTO_CHANNELS`` with a hand-written
encoder (``_Encoder``: 10x the protobuf runtime's speed, bench/bench_log.py), and writes them to the MCAP
file in small zstd chunks (``_McapSink``). Started by the parent as ``python -m gvhc.runtime.log_child``;
the frame protocol and the ring's layout are the parent's (gvhc_runtime/log_writer.py)."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import mmap
import os
import signal
import struct
import sys
import time
import types
from collections.abc import Iterator
from typing import Any, BinaryIO

import numpy as np

from gvhc.runtime.log_schema import (CHANNEL_FLAGS, F_BASE, F_FAULT, F_POLICY, FORMAT_NAME, FORMAT_VERSION,
                                     PROTO_CHANNELS, REMOTE_ENCODING, TICK_FIELD, Layout, ProtoField,
                                     proto_schema)
from gvhc.runtime.log_writer import (FRAME, MCAP_CHUNK_BYTES, MCAP_CHUNK_S, MCAP_ZSTD_LEVEL, SLOT, map_ring,
                                     ring_bytes, to_json, uvarint)
from gvhc.runtime.records import REMOTE_BYTES, Mode

_MAX_NS = (1 << 64) - 1
_U64 = (1 << 64) - 1
_MODE_NAMES = {m.value: m.name for m in Mode}
_MSG_HEAD = struct.Struct("<BQHIQQ")  # MCAP message record: opcode, length, channel, sequence, 2 times
_OP_MESSAGE = 0x05
_MSG_FIXED = _MSG_HEAD.size - 9  # record length = this + len(data)
_TICK_KEY = bytes([TICK_FIELD.number << 3])  # varint field


def _json_schema(fields: dict[str, Any], title: str) -> bytes:
    return to_json({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
                    "type": "object", "properties": fields}).encode()  # fmt: skip


JSON_SCHEMAS = {
    "/events": ("gvhc.Event", _json_schema(
        {"t": {"type": "number"}, "kind": {"type": "string"}, "data": {"type": "object"}},
        "Rare runtime event")),
    "/summary": ("gvhc.Summary", _json_schema({}, "Run summary")),
}  # fmt: skip


def _key(number: int, wire_type: int) -> bytes:
    return uvarint(number << 3 | wire_type)


class _Encoder:
    """Hand-written protobuf encoder of tick rows, a whole slot at a time.

    Each row is laid out as one byte row of ``ext``: the row's float64 bytes, then bytes derived from
    it (motor_fault as int64, overrun as 0/1), then a pool of every constant a message holds (field
    keys and length prefixes). The fixed-size part of a channel's message is then one index array
    into ``ext`` (per combination of the optional fields present), and the messages of a slot are one
    ``np.take``; only the varint fields (tick, and the ints of /mode) are added per row.
    """

    def __init__(self, layout: Layout) -> None:
        cols = layout.cols
        self._cols = cols
        self._fault = cols["motor_fault"]
        w8 = layout.width * 8
        self._fault_at = w8  # int64 motor_fault
        self._overrun_at = w8 + 8 * layout.n_motor  # 1 byte
        self._pool_at = self._overrun_at + 1
        pool = bytearray()
        # topic -> [(field, constant prefix span in ext, source span in ext)] of its fixed-size fields
        self._segments: dict[str, list[tuple[ProtoField, tuple[int, int], tuple[int, int]]]] = {}
        self._masks: dict[str, int] = {}
        for topic, (_, fields) in PROTO_CHANNELS.items():
            segs = []
            for f in fields:
                if not f.column:  # tick, mode, mode_name, safety_level: per-row varints, see write_rows
                    continue
                if f.column == "motor_fault":
                    src, nbytes = self._fault_at, 8 * layout.n_motor
                elif f.column == "overrun":
                    src, nbytes = self._overrun_at, 1
                elif f.column == "remote":
                    src, nbytes = cols["remote"].start * 8, REMOTE_BYTES
                else:
                    c = cols[f.column]
                    src, nbytes = c.start * 8, (c.stop - c.start) * 8
                if f.type == "bool":
                    prefix = _key(f.number, 0)
                elif f.repeated or f.type == "bytes":
                    prefix = _key(f.number, 2) + uvarint(nbytes)
                else:
                    assert f.type == "double" and nbytes == 8, f
                    prefix = _key(f.number, 1)
                segs.append((f, (self._pool_at + len(pool), len(prefix)), (src, nbytes)))
                pool += prefix
            self._segments[topic] = segs
            self._masks[topic] = CHANNEL_FLAGS.get(topic, 0) | sum({f.flag for f in fields})
        self._pool = np.frombuffer(bytes(pool), np.uint8)
        self.width = self._pool_at + len(pool)
        self._index: dict[tuple[str, int], np.ndarray] = {}

    def _index_of(self, topic: str, flags: int) -> np.ndarray:
        """Byte indices into ``ext`` of the fixed part of a ``topic`` message, for rows with ``flags``."""
        key = (topic, flags)
        idx = self._index.get(key)
        if idx is None:
            parts = [
                np.arange(at, at + n)
                for f, prefix, src in self._segments[topic]
                if not f.flag or flags & f.flag
                for at, n in (prefix, src)
            ]
            idx = self._index[key] = np.concatenate(parts) if parts else np.zeros(0, np.intp)
        return idx

    def ext(self, rows: np.ndarray, flags: np.ndarray) -> np.ndarray:
        """(n, width) uint8: the bytes every message of these rows is gathered from."""
        n = len(rows)
        ext = np.empty((n, self.width), np.uint8)
        ext[:, : self._fault_at] = np.ascontiguousarray(rows).view(np.uint8)
        if (flags & F_FAULT).any():
            fault = np.nan_to_num(rows[:, self._fault], nan=0.0)
            fault = np.clip(fault, -9.2e18, 9.2e18).astype("<i8")
            ext[:, self._fault_at : self._overrun_at] = fault.view(np.uint8)
        else:
            ext[:, self._fault_at : self._overrun_at] = 0
        ext[:, self._overrun_at] = rows[:, self._cols["overrun"].start] != 0  # NaN counts as an overrun
        ext[:, self._pool_at :] = self._pool
        return ext

    def fixed(self, topic: str, ext: np.ndarray, flags: np.ndarray) -> list[bytes | None]:
        """Per row, the fixed-size part of its ``topic`` message (None on rows without the channel)."""
        n = len(ext)
        mask = self._masks[topic]
        need = CHANNEL_FLAGS.get(topic, 0)
        keys = flags & mask
        first = int(keys[0])
        if (keys == first).all():  # the usual case: every row of the slot has the same optional inputs
            groups = [(first, None)]
        else:
            groups = [(int(k), np.flatnonzero(keys == k)) for k in np.unique(keys)]
        out: list[bytes | None] = [None] * n
        for k, sel in groups:
            if need and not k & need:
                continue
            idx = self._index_of(topic, k)
            size = len(idx)
            block = np.take(ext if sel is None else ext[sel], idx, axis=1)
            buf = block.tobytes()
            parts = [buf[at : at + size] for at in range(0, len(buf), size)] if size else [b""] * len(block)
            if sel is None:
                out = parts  # type: ignore[assignment]
            else:
                for i, part in zip(sel.tolist(), parts, strict=True):
                    out[i] = part
        return out


def _fast_writer_internals(w: Any) -> tuple[Any, Any, Any, type] | None:
    """(statistics, chunk builder, maybe-finalize, message index class) of an mcap ``Writer``, or None
    if this mcap version does not have them: then every message goes through ``Writer.add_message``
    (correct, ~5 us a message).

    ``add_message`` builds a ``Message`` object and seeks in a BytesIO twice per message, which alone
    would cap the child near 40k messages/s; ``_McapSink._emit`` instead writes a slot's records in
    one go and keeps the same books (tests check that both ways give byte-identical files)."""
    try:
        stats = w._Writer__statistics
        cb = w._Writer__chunk_builder
        finalize = w._Writer__maybe_finalize_chunk
        ok = (
            cb is not None
            and isinstance(cb.message_indices, dict)
            and all(hasattr(cb, a) for a in ("num_messages", "message_start_time", "message_end_time"))
            and hasattr(cb.record_writer, "count")
            and hasattr(cb.record_writer, "write")
            and all(hasattr(stats, a) for a in ("message_count", "message_start_time", "message_end_time"))
            and isinstance(stats.channel_message_counts, dict)
        )
    except AttributeError:
        return None
    return (stats, cb, finalize, _message_index_class()) if ok else None


def _message_index_class() -> type:
    """``mcap.records.MessageIndex`` whose ``write`` packs its entries with one numpy call instead of
    two ``struct.pack`` calls each (the same bytes): written once per channel per chunk, it cost the
    child ~10 us a tick."""
    from mcap.opcode import Opcode
    from mcap.records import MessageIndex

    class FastMessageIndex(MessageIndex):
        def write(self, stream: Any) -> None:
            stream.start_record(Opcode.MESSAGE_INDEX)
            stream.write2(self.channel_id)
            stream.write4(len(self.records) * 16)
            stream.write(np.array(self.records, dtype="<u8").tobytes())
            stream.finish_record()

    return FastMessageIndex


class _McapSink:
    """Turns tick rows and events into MCAP messages; closes a chunk every ~MCAP_CHUNK_S."""

    def __init__(
        self,
        out: BinaryIO,
        layout: Layout,
        metadata: dict[str, str],
        *,
        fast: bool = True,
        zstd_level: int | None = MCAP_ZSTD_LEVEL,
    ) -> None:
        from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

        self._out = out
        self._layout = layout
        self._cols = layout.cols
        self._enc = _Encoder(layout)
        # chunk_size is only a backstop: maybe_flush closes chunks sooner, by time.
        self._w = Writer(out, chunk_size=2 * MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._fast = _fast_writer_internals(self._w) if fast else None
        self._zstd: Any = None
        if zstd_level is not None:
            import zstandard

            self._zstd = types.SimpleNamespace(compress=zstandard.ZstdCompressor(level=zstd_level).compress)
        self._w.start(profile="", library=f"{FORMAT_NAME}/{FORMAT_VERSION}; {LIBRARY_IDENTIFIER}")
        self._w.add_metadata("gvhc_log", {
            "format": FORMAT_NAME, "version": str(FORMAT_VERSION), "n_motor": str(layout.n_motor),
            "n_obs": str(layout.n_obs), "n_action": str(layout.n_action),
            "n_recurrent": str(layout.n_recurrent), "remote_encoding": REMOTE_ENCODING,
        })  # fmt: skip
        for name, text in metadata.items():
            self._w.add_metadata(name, {"json": text})
        self._w.flush()  # header and metadata are on disk before the first tick
        self._channels: dict[str, int] = {}
        self._mode_tails: dict[tuple[int, int], bytes] = {}
        self._last_ns = 0
        self._event_seq = 0
        self._pending = 0  # messages in the open MCAP chunk
        self._pending_bytes = 0
        self._chunk_first_ns = 0
        self._chunk_wall = time.monotonic()
        self.messages = 0

    def _cid(self, topic: str) -> int:
        """Channel id, registered on first use so a log has no empty /policy or /ground_truth channel."""
        cid = self._channels.get(topic)
        if cid is None:
            if topic in PROTO_CHANNELS:
                name, schema = proto_schema(topic)
                sid = self._w.register_schema(name=name, encoding="protobuf", data=schema)
                cid = self._w.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            else:
                name, schema = JSON_SCHEMAS[topic]
                sid = self._w.register_schema(name=name, encoding="jsonschema", data=schema)
                cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return cid

    def _ns(self, t: float) -> int:
        """log_time [ns] of a message at t [s]: non-decreasing even if the clock steps back or is NaN."""
        try:
            ns = round(t * 1e9)
        except (ValueError, OverflowError):
            ns = self._last_ns
        if ns < self._last_ns:
            ns = self._last_ns
        elif ns > _MAX_NS:
            ns = _MAX_NS
        self._last_ns = ns
        return ns

    def _ns_many(self, t: np.ndarray) -> list[int]:
        """``_ns`` of every element of t, in order (the same rounding: half to even)."""
        f = np.rint(t * 1e9)
        ok = np.isfinite(f) & (f >= 0)  # NaN, infinite, negative: the previous time (as in _ns)
        big = ok & (f >= 2.0**64)
        ns = np.zeros(len(f), np.uint64)
        small = ok & ~big
        ns[small] = f[small].astype(np.uint64)
        ns[big] = _MAX_NS
        ns = np.maximum.accumulate(np.concatenate((np.array([self._last_ns], np.uint64), ns)))[1:]
        out = ns.tolist()
        if out:
            self._last_ns = out[-1]
        return out

    def _mode_tail(self, mode: int, safety_level: int) -> bytes:
        """The varint and string fields of a /mode message (few distinct values: cached)."""
        key = (mode, safety_level)
        tail = self._mode_tails.get(key)
        if tail is None:
            name = _MODE_NAMES.get(mode, str(mode)).encode()
            tail = self._mode_tails[key] = (
                b"\x18" + uvarint(mode & _U64) + b"\x22" + uvarint(len(name)) + name
                + b"\x28" + uvarint(safety_level & _U64)
            )  # fmt: skip
        return tail

    def write_rows(self, rows: np.ndarray) -> None:
        """rows: (n, layout.width) float64 tick rows -> the per-tick channels, in tick order."""
        if not len(rows):
            return
        c, enc = self._cols, self._enc
        flags = np.nan_to_num(rows[:, c["flags"].start]).astype(np.int64)
        ext = enc.ext(rows, flags)
        # Integer columns converted in one go (and a NaN from a caller's bug cannot kill the writer).
        int_cols = rows[:, [c["tick"].start, c["mode"].start, c["safety_level"].start]]
        ints = np.nan_to_num(int_cols, nan=-1.0, posinf=-1.0, neginf=-1.0).astype(np.int64)
        ticks = (ints[:, 0].astype(np.uint64)).tolist()
        seqs = (ints[:, 0] & 0xFFFFFFFF).tolist()
        modes, levels = ints[:, 1].tolist(), ints[:, 2].tolist()
        times = self._ns_many(rows[:, c["t"].start])
        state, command, timing, mode = (enc.fixed(t, ext, flags) for t in ("/state", "/command", "/timing",
                                                                             "/mode"))  # fmt: skip
        ch_state, ch_cmd, ch_timing, ch_mode = map(self._cid, ("/state", "/command", "/timing", "/mode"))
        any_flags = int(np.bitwise_or.reduce(flags))
        policy = enc.fixed("/policy", ext, flags) if any_flags & F_POLICY else None
        truth = enc.fixed("/ground_truth", ext, flags) if any_flags & F_BASE else None
        ch_policy = self._cid("/policy") if policy is not None else 0
        ch_truth = self._cid("/ground_truth") if truth is not None else 0
        mode_tail = self._mode_tail
        msgs: list[tuple[int, int, int, bytes]] = []
        put = msgs.append
        for i, ns in enumerate(times):
            seq = seqs[i]
            tick = _TICK_KEY + uvarint(ticks[i])
            put((ch_state, ns, seq, state[i] + tick))  # type: ignore[operator]
            put((ch_cmd, ns, seq, command[i] + tick))  # type: ignore[operator]
            if policy is not None and (p := policy[i]) is not None:
                put((ch_policy, ns, seq, p + tick))
            put((ch_timing, ns, seq, timing[i] + tick))  # type: ignore[operator]
            put((ch_mode, ns, seq, mode[i] + tick + mode_tail(modes[i], levels[i])))  # type: ignore[operator]
            if truth is not None and (g := truth[i]) is not None:
                put((ch_truth, ns, seq, g + tick))
        self._emit(msgs)

    def _emit(self, msgs: list[tuple[int, int, int, bytes]]) -> None:
        """Add messages (channel id, log time = publish time [ns], sequence, data) to the open chunk."""
        if not msgs:
            return
        if not self._pending:
            self._chunk_first_ns = msgs[0][1]
        nbytes = 0
        if self._fast is None:
            add = self._w.add_message
            for cid, ns, seq, data in msgs:
                add(channel_id=cid, log_time=ns, data=data, publish_time=ns, sequence=seq)
                nbytes += len(data)
        else:
            stats, cb, maybe_finalize, message_index = self._fast
            rw = cb.record_writer
            offset = rw.count
            indices = cb.message_indices
            lists: dict[int, list[tuple[int, int]]] = {}
            start_len: dict[int, int] = {}
            parts: list[bytes] = []
            add, pack = parts.append, _MSG_HEAD.pack
            for cid, ns, seq, data in msgs:
                recs = lists.get(cid)
                if recs is None:
                    index = indices.get(cid)
                    if index is None:
                        index = indices[cid] = message_index(channel_id=cid, records=[])
                    recs = lists[cid] = index.records
                    start_len[cid] = len(recs)
                recs.append((ns, offset))
                size = len(data)
                add(pack(_OP_MESSAGE, _MSG_FIXED + size, cid, seq, ns, ns))
                add(data)
                offset += _MSG_HEAD.size + size
                nbytes += size
            rw.write(b"".join(parts))
            first, last, n = msgs[0][1], msgs[-1][1], len(msgs)  # times are non-decreasing (_ns)
            cb.message_start_time = first if cb.num_messages == 0 else min(cb.message_start_time, first)
            cb.message_end_time = max(cb.message_end_time, last)
            cb.num_messages += n
            if stats.message_count == 0:
                stats.message_start_time = first
            else:
                stats.message_start_time = min(first, stats.message_start_time)
            stats.message_end_time = max(last, stats.message_end_time)
            counts = stats.channel_message_counts
            for cid, recs in lists.items():
                counts[cid] = counts.get(cid, 0) + len(recs) - start_len[cid]
            stats.message_count += n
            maybe_finalize()  # the chunk_size backstop, as add_message does
        self._pending += len(msgs)
        self._pending_bytes += nbytes
        self.messages += len(msgs)

    def write_event(self, payload: bytes) -> None:
        """payload: the JSON event as the parent encoded it (written as is)."""
        self._event_seq += 1
        t = json.loads(payload)["t"]
        self._emit([(self._cid("/events"), self._ns(t if isinstance(t, float) else math.nan), self._event_seq,
                     payload)])  # fmt: skip

    @contextlib.contextmanager
    def _zstd_level(self) -> Iterator[None]:
        """Let the mcap writer compress the chunks it closes meanwhile at ``MCAP_ZSTD_LEVEL``.

        ``Writer`` calls ``zstandard.compress(data)`` (level 3) through its module's ``zstandard``
        name and has no option for the level; for the span of a flush that name is our compressor.
        (Single-threaded: nothing else in the process writes MCAP meanwhile.) A chunk the writer
        closes by itself (the ``chunk_size`` backstop) gets level 3: as readable, just slower."""
        module = sys.modules.get("mcap.writer")
        real = getattr(module, "zstandard", None)
        if self._zstd is None or real is None or not hasattr(real, "compress"):
            yield
            return
        module.zstandard = self._zstd  # type: ignore[union-attr]
        try:
            yield
        finally:
            module.zstandard = real  # type: ignore[union-attr]

    def maybe_flush(self, idle: bool = False) -> None:
        """Close the open MCAP chunk when it spans MCAP_CHUNK_S (log or wall time) or is large."""
        if not self._pending:
            self._chunk_wall = time.monotonic()
            return
        if (
            idle
            or self._pending_bytes >= MCAP_CHUNK_BYTES
            or self._last_ns - self._chunk_first_ns >= MCAP_CHUNK_S * 1e9
            or time.monotonic() - self._chunk_wall >= MCAP_CHUNK_S
        ):
            with self._zstd_level():
                self._w.flush()  # finishes the chunk and pushes it to the OS: a kill keeps it
            self._pending = self._pending_bytes = 0
            self._chunk_wall = time.monotonic()

    def finish(self, summary: bytes | None) -> None:
        """Write the summary (JSON text from the parent, if it sent one), the MCAP summary section and
        footer; fsync."""
        if summary is not None:
            self._emit([(self._cid("/summary"), self._last_ns, 1, summary)])
            with self._zstd_level():
                self._w.flush()  # file order: the last chunk (with /summary), then the summary metadata
            self._w.add_metadata("summary", {"json": summary.decode()})
        with self._zstd_level():
            self._w.finish()
        self._out.flush()
        try:
            fd = self._out.fileno()
        except (AttributeError, OSError):  # io.UnsupportedOperation is an OSError: not a file (tests)
            return
        os.fsync(fd)


class _FrameReader:
    """Reads ``kind, length, payload`` frames from a pipe; calls ``on_idle`` when none came for a while."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._buf = bytearray()
        self._eof = False

    def next(self, idle_s: float, on_idle: Any) -> tuple[bytes, bytes] | None:
        """The next complete frame, or None at EOF (a partial frame from a killed parent is dropped)."""
        import select

        buf = self._buf
        while True:
            if len(buf) >= FRAME.size:
                kind, n = FRAME.unpack_from(buf)
                end = FRAME.size + n
                if len(buf) >= end:
                    payload = bytes(buf[FRAME.size : end])
                    del buf[:end]
                    return kind, payload
            if self._eof:
                return None
            ready, _, _ = select.select([self._fd], [], [], idle_s)
            if not ready:
                on_idle()
                continue
            data = os.read(self._fd, 1 << 20)
            if data:
                buf += data
            else:
                self._eof = True


def _child_main(argv: list[str]) -> int:
    """Entry point of the writer process: stdin frames + shared ring -> MCAP file."""
    # Ctrl-C, SIGTERM and hang-up go to the whole process group; the parent decides when the log ends
    # (close() or its own death = EOF), so the child never dies with half a chunk in its hands.
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    from gvhc.runtime.realtime import leave_realtime

    leave_realtime()  # a real-time parent's CPU and priority are the tick's, not the writer's
    p = argparse.ArgumentParser(prog="gvhc.runtime.log_child", description="GVHC log writer (child process)")
    for name in ("out-fd", "ring-fd", "ack-fd", "n-motor", "n-obs", "n-action", "chunk-ticks", "ring-chunks"):
        p.add_argument(f"--{name}", type=int, required=True)
    p.add_argument("--n-recurrent", type=int, default=0)
    a = p.parse_args(argv)
    layout = Layout(a.n_motor, a.n_obs, a.n_action, a.n_recurrent)
    _, size = ring_bytes(layout, a.chunk_ticks, a.ring_chunks)
    mm = mmap.mmap(a.ring_fd, size)
    counts, ring = map_ring(mm, layout, a.chunk_ticks, a.ring_chunks)
    out = open(a.out_fd, "wb", buffering=1 << 20)  # noqa: SIM115 - closed after finish()
    frames = _FrameReader(sys.stdin.fileno())
    ack_ok = True

    first = frames.next(3600.0, lambda: None)
    metadata: dict[str, str] = {}
    if first is not None and first[0] == b"H":
        metadata = json.loads(first[1])["metadata"]
    sink = _McapSink(out, layout, metadata)
    next_slot = 0
    summary: bytes | None = None
    closed = False
    on_idle = lambda: sink.maybe_flush(idle=True)  # noqa: E731
    try:
        while (frame := frames.next(MCAP_CHUNK_S, on_idle)) is not None:
            kind, payload = frame
            if kind == b"C":
                slot, n_rows = SLOT.unpack(payload)
                rows = ring[slot, :n_rows].copy()
                counts[slot] = 0  # before the ack: the parent reuses the slot from row 0
                if ack_ok:
                    try:
                        os.write(a.ack_fd, b"\x01")
                    except BrokenPipeError:
                        ack_ok = False  # the parent is gone; keep draining what it sent
                next_slot = (slot + 1) % a.ring_chunks
                sink.write_rows(rows)
            elif kind == b"E":
                sink.write_event(payload)
            elif kind == b"S":
                summary = payload if json.loads(payload) is not None else None
                closed = True
            sink.maybe_flush()
        if not closed:
            # The parent died: the slot it was filling holds counts[slot] complete rows.
            n_rows = int(counts[next_slot])
            if 0 < n_rows <= a.chunk_ticks:
                sink.write_rows(ring[next_slot, :n_rows].copy())
    except BaseException:
        # A bug or a full disk: still try to leave a complete file of what was written so far.
        try:
            sink.finish(summary)
        except Exception:  # noqa: BLE001 - the original error is the one to report
            pass
        raise
    sink.finish(summary)
    out.close()
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
