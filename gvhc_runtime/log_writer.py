"""MCAP log of every runtime tick, written by a separate process so the control loop stays fast.

Why a process and a shared ring instead of a thread: the loop runs at 500 Hz on the robot and as fast
as it can (~10-15k ticks/s) in lockstep simulation, on a 2-core computer; encoding in a thread would
steal the GIL from the loop. Here the loop only copies each tick into a row of a shared-memory ring
(one ``np.concatenate`` into a preallocated row, ~3 us) and, once per ``chunk_ticks`` rows, writes a
13-byte "slot ready" frame to the child's stdin. The child copies the slot out, hands it back (one
byte on an ack pipe), encodes the rows as protobuf messages and writes them to an MCAP file in small
zstd chunks, flushed every ~0.5 s, so a killed process leaves a file that is readable up to its last
complete chunk.

Shared ring (a memfd, passed to the child with ``pass_fds``)::

    counts: int64[ring_chunks]                 rows the parent has finished in each slot
    rows:   float64[ring_chunks, chunk_ticks, width]   one row per tick, columns = ``Layout``

Frames on the child's stdin: ``kind: 1 byte, length: uint32 LE, payload``::

    H  JSON {"metadata": {name: json_text}}     first frame
    C  uint32 slot, uint32 n_rows              slot ``slot`` holds ``n_rows`` finished rows
    E  JSON {"t": s, "kind": str, "data": {}}  rare event, written in call order with the ticks
    S  JSON summary dict (or null)             close(); then stdin is closed

When the parent dies, the child sees EOF on stdin, recovers the rows of the slot in progress from
``counts`` (a row is counted only after it has been copied in full) and still writes the MCAP summary
and footer. Only if both processes die (process group killed) is the file left truncated.

MCAP contents (log_time = publish_time = t in ns, clamped to be non-decreasing; sequence = tick mod
2^32; every per-tick message also carries ``tick`` for joining channels). The per-tick channels are
protobuf (message encoding "protobuf", schema encoding "protobuf", schema data a serialized
``google.protobuf.FileDescriptorSet`` with one proto3 file per channel, package ``gvhc.log``), which
Foxglove decodes natively; field numbers in ``PROTO_CHANNELS``::

    /state         gvhc.log.State: t, tick, q, dq, tau_est, quat_wxyz, gyro, acc, remote (bytes, 40),
                   motor_temp and motor_fault (sfixed64) when the bridge reports them,
                   base_height_m (proto3 optional) when the bridge has a height estimate
    /command       gvhc.log.Command: t, tick, q, dq, tau, kp, kd
    /policy        gvhc.log.Policy: t, tick, obs, action         only on ticks where the policy ran;
                   recurrent: the recurrent state the policy was given on that call (its tensors
                   flattened in config order), when the policy has one
    /timing        gvhc.log.Timing: t, tick, lateness_s, compute_s, overrun (bool)
    /mode          gvhc.log.Mode: t, tick, mode (int32), mode_name, safety_level (int32)   every tick
    /ground_truth  gvhc.log.GroundTruth: t, tick, pos_w, quat_wxyz, lin_vel_b   only from a simulator
    /events        JSON (jsonschema) t, kind, data: rare, human-readable
    /summary       JSON: the run summary, once at close
    metadata       one record per user entry, {"json": text}; "summary" {"json": text};
                   "gvhc_log" {format, version, n_motor, n_obs, n_action, n_recurrent, remote_encoding}

t and every float are ``double`` (float64, exact; NaN and infinities are ordinary values), tick is
``uint64`` (a NaN tick from a caller's bug is logged as 2^64 - 1, read back as -1), arrays are packed
``repeated double``. The child does not use the protobuf runtime: it gathers each message's bytes
for a whole slot at once from the rows (constant field keys and lengths + the rows' raw little-endian
float64 bytes, one numpy ``take`` per channel), appends the tick varint and hands finished MCAP
message records to the mcap writer's open chunk (``_McapSink._emit``); chunks are zstd level 1
(``MCAP_ZSTD_LEVEL``), which costs the child less than the encoding. Fields are written in field
number order except ``tick`` (and the int/string fields of /mode), which come last: any order is
valid protobuf. JSON text (events, summary, metadata) is strict: a NaN or infinite value there is
written as the string ``"NaN"``, ``"Infinity"`` or ``"-Infinity"``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import enum
import fcntl
import json
import math
import mmap
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
import types
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np

from gvhc.runtime.errors import LogFormatError
from gvhc.runtime.log_schema import (CHANNEL_FLAGS, F_BASE, F_FAULT, F_HEIGHT, F_POLICY, F_RECURRENT, F_TEMP,
                                     FORMAT_NAME, FORMAT_VERSION, PROTO_CHANNELS, REMOTE_ENCODING, REMOTE_F64,
                                     RESERVED_METADATA, TICK_FIELD, Layout, ProtoField, proto_schema)
from gvhc.runtime.records import REMOTE_BYTES, BasePose, JointCommand, Mode, RobotState


_CHECKED = 32  # not a column bit (log_schema's F_*): "the mandatory arrays have been checked" in _validated
RING_CHUNKS = 32  # slots in the shared ring: 3200 ticks (6.4 s at 500 Hz) of slack for disk stalls
MCAP_CHUNK_S = 0.5  # close an MCAP chunk after this much log time or wall time ...
MCAP_CHUNK_BYTES = 4 << 20  # ... or this many uncompressed message bytes: bounds what a kill can lose
# zstd level of the MCAP chunks. mcap's Writer uses level 3, ~230 MB/s on float64 tick data (~12 us a
# tick, half the child's time); level 1 is 2.5x as fast for a file 1 % larger.
MCAP_ZSTD_LEVEL = 1
_PIPE_BYTES = 1 << 20  # ask for a 1 MiB stdin pipe so bursts of events never block the loop
_CHILD_EXIT_TIMEOUT_S = 120.0  # close() waits this long for the child to drain the ring


_FRAME = struct.Struct("<cI")
_SLOT = struct.Struct("<II")


def uvarint(value: int) -> bytes:
    """Protobuf base-128 varint of an unsigned integer (< 2^64)."""
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _ring_bytes(layout: Layout, chunk_ticks: int, ring_chunks: int) -> tuple[int, int]:
    """(offset of the rows block, total size) of the shared ring, in bytes; rows 64-byte aligned."""
    rows_at = -(-ring_chunks * 8 // 64) * 64
    return rows_at, rows_at + ring_chunks * chunk_ticks * layout.width * 8


def _map_ring(
    mm: mmap.mmap, layout: Layout, chunk_ticks: int, ring_chunks: int
) -> tuple[np.ndarray, np.ndarray]:
    """Views of the ring: counts (ring_chunks,) int64 and rows (ring_chunks, chunk_ticks, width) float64."""
    rows_at, _ = _ring_bytes(layout, chunk_ticks, ring_chunks)
    counts = np.frombuffer(mm, dtype=np.int64, count=ring_chunks)
    rows = np.frombuffer(mm, dtype=np.float64, offset=rows_at).reshape(ring_chunks, chunk_ticks, layout.width)
    return counts, rows


def _json_default(obj: Any) -> Any:
    """Let events and summaries carry numpy values, paths, bytes, enums and dataclasses."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, enum.Enum):  # IntEnum is already an int; other enums by name
        return obj.name
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _strict(obj: Any) -> Any:
    """obj with every non-finite float replaced by its name as a string ("NaN", "Infinity", "-Infinity")."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else json.dumps(obj)
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if obj is None or isinstance(obj, (str, int)):
        return obj
    return _strict(_json_default(obj))  # numpy, enums, dataclasses...: convert, then look inside


def to_json(obj: Any) -> str:
    """Compact, strict JSON text with exact floats; non-finite floats become strings (see module doc)."""
    try:
        return json.dumps(obj, default=_json_default, separators=(",", ":"), allow_nan=False)
    except ValueError:  # a NaN or infinity somewhere: the slow, rare path
        return json.dumps(_strict(obj), default=_json_default, separators=(",", ":"), allow_nan=False)


class McapLogWriter:
    """Log every tick of the runtime to an MCAP file; encoding and disk I/O run in a child process.

    ``append`` costs a few microseconds in the calling thread. It blocks only when the child is more
    than ``RING_CHUNKS * chunk_ticks`` ticks behind (lockstep simulation faster than the child can
    encode, see bench/bench_log.py): then the loop runs at the child's pace rather than dropping
    ticks. A dead child raises ``LogFormatError`` from the next call that talks to it.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        n_motor: int,
        n_obs: int,
        n_action: int,
        n_recurrent: int = 0,
        metadata: dict[str, str] | None = None,
        chunk_ticks: int = 100,
    ) -> None:
        self.path = Path(path)
        self._closed = True  # until the child runs, close() has nothing to do
        if not self.path.parent.is_dir():
            raise LogFormatError(f"cannot write log {self.path}: directory {self.path.parent} does not exist")
        if chunk_ticks < 1:
            raise LogFormatError(f"log {self.path}: chunk_ticks must be >= 1, got {chunk_ticks}")
        meta = dict(metadata or {})
        for name, text in meta.items():
            if name in RESERVED_METADATA:
                raise LogFormatError(f"log {self.path}: metadata name {name!r} is reserved by the log format")
            if not isinstance(text, str):
                raise LogFormatError(
                    f"log {self.path}: metadata {name!r} must be JSON text (str), got {type(text).__name__}"
                )
        self._layout = layout = Layout(int(n_motor), int(n_obs), int(n_action), int(n_recurrent))
        self._chunk_ticks = chunk_ticks
        self._ring_chunks = RING_CHUNKS

        try:
            out_fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as e:
            raise LogFormatError(f"cannot write log {self.path}: {e.strerror}") from e
        ring_fd = _anonymous_fd()
        ack_r, ack_w = os.pipe()
        try:
            _, size = _ring_bytes(layout, chunk_ticks, self._ring_chunks)
            os.ftruncate(ring_fd, size)
            self._mm = mmap.mmap(ring_fd, size)
            env = dict(os.environ)
            # The child must import this package even when the parent found it through sys.path tweaks.
            root = str(Path(__file__).resolve().parents[1])
            env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
            args = [
                sys.executable, "-m", "gvhc.runtime.log_writer",
                "--out-fd", str(out_fd), "--ring-fd", str(ring_fd), "--ack-fd", str(ack_w),
                "--n-motor", str(layout.n_motor), "--n-obs", str(layout.n_obs),
                "--n-action", str(layout.n_action), "--n-recurrent", str(layout.n_recurrent),
                "--chunk-ticks", str(chunk_ticks), "--ring-chunks", str(self._ring_chunks),
            ]  # fmt: skip
            # stdout: the child never prints, and must not hold the caller's stdout pipe open; stderr
            # is inherited so a failing writer is visible.
            self._proc = subprocess.Popen(
                args,
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                pass_fds=(out_fd, ring_fd, ack_w),
                env=env,
            )
        except BaseException:
            os.close(ack_r)
            raise
        finally:
            for fd in (out_fd, ring_fd, ack_w):
                os.close(fd)
        self._ack_fd = ack_r
        assert self._proc.stdin is not None
        self._stdin_fd = self._proc.stdin.fileno()
        try:
            fcntl.fcntl(self._stdin_fd, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        except OSError:
            pass  # a smaller pipe only means an event burst may block briefly
        self._closed = False

        self._counts, rows = _map_ring(self._mm, layout, chunk_ticks, self._ring_chunks)
        rows.fill(0.0)  # fault every page in now (~10 ms): a first touch in append costs ~30 us a tick
        # One precomputed view per ring row (slot * chunk_ticks + row) so append does no slicing.
        self._rowv = list(rows.reshape(-1, layout.width))
        cols = layout.cols
        self._remote_at = cols["remote"].start * 8  # byte offset of the remote bytes within a row
        self._row_bytes = layout.width * 8
        self._rows_at = _ring_bytes(layout, chunk_ticks, self._ring_chunks)[0]
        self._mv = memoryview(self._mm)
        self._slot = 0
        self._row = 0
        self._free = self._ring_chunks - 1  # slots neither in use here nor waiting in the child
        self._validated = 0  # F_* bits whose inputs have had their shapes checked once
        nan = np.nan
        self._nan_motor = np.full(layout.n_motor, nan)
        self._nan_obs = np.full(layout.n_obs, nan)
        self._nan_action = np.full(layout.n_action, nan)
        self._nan_recurrent = np.full(layout.n_recurrent, nan)
        self._nan_base = BasePose(np.full(3, nan), np.full(4, nan), np.full(3, nan))
        self._remote_pad = np.zeros(REMOTE_F64)
        self._send(b"H", to_json({"metadata": meta}).encode())

    # ------------------------------------------------------------------ hot path

    def append(
        self,
        state: RobotState,
        cmd: JointCommand,
        mode: int,
        *,
        lateness_s: float,
        compute_s: float,
        overrun: bool,
        safety_level: int,
        obs: np.ndarray | None = None,
        action: np.ndarray | None = None,
        base: BasePose | None = None,
        recurrent: np.ndarray | None = None,
    ) -> None:
        """Log one tick: state and command (n_motor,), obs (n_obs,) and action (n_action,) when the
        policy ran, with recurrent (n_recurrent,) when it has a recurrent state, base when the simulator
        reports ground truth. Times in seconds."""
        if self._closed:
            raise LogFormatError(f"log {self.path}: append after close")
        flags = 0
        if obs is None and action is None:
            obs, action = self._nan_obs, self._nan_action
        elif obs is None or action is None:
            raise LogFormatError(
                f"log {self.path}: obs and action must be given together (tick {state.tick})"
            )
        else:
            flags = F_POLICY
        if recurrent is None:
            recurrent = self._nan_recurrent
        elif flags:
            flags |= F_RECURRENT
        else:
            raise LogFormatError(f"log {self.path}: recurrent is logged with obs and action (tick {state.tick})")
        if base is None:
            base = self._nan_base
        else:
            flags |= F_BASE
        temp = state.motor_temp
        if temp is None:
            temp = self._nan_motor
        else:
            flags |= F_TEMP
        fault = state.motor_fault
        if fault is None:
            fault = self._nan_motor
        else:
            flags |= F_FAULT
        height = state.base_height_m
        if height is None:
            height = math.nan
        else:
            flags |= F_HEIGHT
        if (flags | _CHECKED) & ~self._validated:  # shapes are checked once per kind of input
            self._validate(state, cmd, obs, action, base, flags, recurrent)
        slot, row = self._slot, self._row
        idx = slot * self._chunk_ticks + row
        try:
            # One C call fills the whole row (the scalars tuple becomes its first 9 columns); the remote
            # pad is overwritten with the bytes below. Fewer numpy calls matter most with cold caches.
            np.concatenate(
                (
                    (state.t, state.tick, mode, lateness_s, compute_s, overrun, safety_level, flags, height),
                    state.q, state.dq, state.tau_est, state.quat_wxyz, state.gyro, state.acc,
                    self._remote_pad, temp, fault, cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd, obs, action,
                    base.pos_w, base.quat_wxyz, base.lin_vel_b, recurrent,
                ),
                out=self._rowv[idx],
            )  # fmt: skip
        except (ValueError, TypeError) as e:
            self._validate(state, cmd, obs, action, base, flags, recurrent)  # names the bad array, if one is
            raise LogFormatError(
                f"log {self.path}: cannot log tick {state.tick!r}: t, tick, mode, lateness_s, compute_s, "
                f"overrun, safety_level and state.base_height_m must be numbers ({e})"
            ) from e
        at = self._rows_at + idx * self._row_bytes + self._remote_at
        try:
            self._mv[at : at + REMOTE_BYTES] = state.remote
        except (ValueError, TypeError) as e:
            raise LogFormatError(
                f"log {self.path}: state.remote must be {REMOTE_BYTES} bytes, got {len(state.remote)!r}"
            ) from e
        self._counts[slot] = row + 1  # only now is the row complete: the child may recover it after a kill
        self._row = row + 1
        if self._row == self._chunk_ticks:
            self._hand_over()

    def _validate(
        self,
        state: RobotState,
        cmd: JointCommand,
        obs: np.ndarray,
        action: np.ndarray,
        base: BasePose,
        flags: int,
        recurrent: np.ndarray | None = None,
    ) -> None:
        """Check shapes once per kind of input (and again after a failed copy) to name the bad field."""
        lay = self._layout
        n = (lay.n_motor,)
        checks: list[tuple[str, Any, tuple[int, ...]]] = [
            ("state.q", state.q, n), ("state.dq", state.dq, n), ("state.tau_est", state.tau_est, n),
            ("state.quat_wxyz", state.quat_wxyz, (4,)), ("state.gyro", state.gyro, (3,)),
            ("state.acc", state.acc, (3,)), ("cmd.q", cmd.q, n), ("cmd.dq", cmd.dq, n),
            ("cmd.tau", cmd.tau, n), ("cmd.kp", cmd.kp, n), ("cmd.kd", cmd.kd, n),
        ]  # fmt: skip
        if flags & F_TEMP:
            checks.append(("state.motor_temp", state.motor_temp, n))
        if flags & F_FAULT:
            checks.append(("state.motor_fault", state.motor_fault, n))
        if flags & F_POLICY:
            checks += [("obs", obs, (lay.n_obs,)), ("action", action, (lay.n_action,))]
        if flags & F_RECURRENT:
            checks.append(("recurrent", recurrent, (lay.n_recurrent,)))
        if flags & F_BASE:
            checks += [("base.pos_w", base.pos_w, (3,)), ("base.quat_wxyz", base.quat_wxyz, (4,)),
                       ("base.lin_vel_b", base.lin_vel_b, (3,))]  # fmt: skip
        for name, value, shape in checks:
            got = np.shape(value)
            where = f"log {self.path}: {name}"
            if got != shape:
                raise LogFormatError(f"{where} has shape {got}, expected {shape} (tick {state.tick})")
            dtype = np.asarray(value).dtype
            if not np.can_cast(dtype, np.float64, casting="same_kind"):
                raise LogFormatError(f"{where} has dtype {dtype}, expected numbers (tick {state.tick})")
        if len(state.remote) != REMOTE_BYTES:
            raise LogFormatError(
                f"log {self.path}: state.remote must be {REMOTE_BYTES} bytes, got {len(state.remote)}"
            )
        self._validated |= flags | _CHECKED

    # ------------------------------------------------------------------ talking to the child

    def _hand_over(self) -> None:
        """Give the rows of the current slot to the child and move on to a free slot (waiting if none)."""
        if self._row == 0:
            return
        self._send(b"C", _SLOT.pack(self._slot, self._row))
        if self._free == 0:
            self._wait_for_slot()
        self._free -= 1
        self._slot = (self._slot + 1) % self._ring_chunks
        self._row = 0  # the child zeroed counts[slot] before it acked the slot

    def _wait_for_slot(self) -> None:
        """Block until the child acks at least one slot (one byte per slot it has copied out)."""
        while True:
            try:
                got = os.read(self._ack_fd, 4096)
            except InterruptedError:  # pragma: no cover - PEP 475 retries, kept for clarity
                continue
            if not got:
                raise self._child_died()
            self._free += len(got)
            return

    def _send(self, kind: bytes, payload: bytes) -> None:
        data = memoryview(_FRAME.pack(kind, len(payload)) + payload)
        done = 0
        try:
            try:
                while done < len(data):
                    done += os.write(self._stdin_fd, data[done:])
            except BaseException:
                # E.g. Ctrl-C between two partial writes of a long frame: finish the frame, or the
                # child would read the rest of the stream out of step.
                while 0 < done < len(data):
                    done += os.write(self._stdin_fd, data[done:])
                raise
        except BrokenPipeError:
            raise self._child_died() from None

    def _child_died(self) -> LogFormatError:
        rc = self._proc.poll()
        if rc is None:
            try:
                rc = self._proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                rc = None
        return LogFormatError(
            f"log {self.path}: the log writer process stopped (exit status {rc}); see its stderr. "
            "Ticks after its last chunk are lost."
        )

    # ------------------------------------------------------------------ rare calls

    def event(self, t: float, kind: str, data: dict) -> None:
        """Log a rare event (kind e.g. "mode", "safety", "message") at time t [s]; data must be JSON-able.

        Costs a JSON dump and a pipe write, and hands the rows logged so far to the child first (so the
        file keeps call order): fine for mode changes and safety verdicts, not for every tick."""
        if self._closed:
            raise LogFormatError(f"log {self.path}: event after close")
        try:
            payload = to_json({"t": float(t), "kind": str(kind), "data": data}).encode()
        except (TypeError, ValueError) as e:
            raise LogFormatError(f"log {self.path}: event {kind!r} data is not JSON serialisable: {e}") from e
        self._hand_over()  # ticks logged before the event reach the child before it
        self._send(b"E", payload)

    def close(self, summary: dict | None = None) -> None:
        """Hand over the last rows, send the summary and wait until the child has finished the file.

        Idempotent; a second call does nothing (its summary is ignored).
        """
        if self._closed:
            return
        self._closed = True
        error: LogFormatError | None = None
        try:
            try:
                payload = to_json(summary).encode()
            except (TypeError, ValueError) as e:
                error = LogFormatError(f"log {self.path}: summary is not JSON serialisable: {e}")
                payload = b"null"
            self._hand_over()
            self._send(b"S", payload)
        except LogFormatError as e:
            error = e
        finally:
            try:
                assert self._proc.stdin is not None
                self._proc.stdin.close()
            except OSError:
                pass
            try:
                rc = self._proc.wait(timeout=_CHILD_EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                rc = self._proc.wait()
                error = error or LogFormatError(
                    f"log {self.path}: the log writer did not finish within "
                    f"{_CHILD_EXIT_TIMEOUT_S:.0f} s; killed"
                )
            os.close(self._ack_fd)
            self._release_ring()
        if rc != 0 and error is None:
            error = LogFormatError(
                f"log {self.path}: the log writer process exited with status {rc}; see its stderr"
            )
        if error is not None:
            raise error

    def _release_ring(self) -> None:
        self._rowv = []
        del self._counts
        self._mv.release()
        try:
            self._mm.close()
        except BufferError:  # a view is still alive somewhere; the mapping goes with the object
            pass

    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # an exception is on its way out: finish the file, but don't hide that exception
            self.close()
        except LogFormatError as e:
            print(f"gvhc: {e}", file=sys.stderr)


def _anonymous_fd() -> int:
    """A file descriptor for the shared ring that has no name to leak if both processes are killed."""
    if hasattr(os, "memfd_create"):
        return os.memfd_create("gvhc-log-ring", 0)  # not inheritable; pass_fds hands it over
    with tempfile.TemporaryFile() as f:  # pragma: no cover - non-Linux fallback
        return os.dup(f.fileno())


# ====================================================================== child process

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
            if len(buf) >= _FRAME.size:
                kind, n = _FRAME.unpack_from(buf)
                end = _FRAME.size + n
                if len(buf) >= end:
                    payload = bytes(buf[_FRAME.size : end])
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
    p = argparse.ArgumentParser(prog="gvhc.runtime.log_writer", description="GVHC log writer (child process)")
    for name in ("out-fd", "ring-fd", "ack-fd", "n-motor", "n-obs", "n-action", "chunk-ticks", "ring-chunks"):
        p.add_argument(f"--{name}", type=int, required=True)
    p.add_argument("--n-recurrent", type=int, default=0)
    a = p.parse_args(argv)
    layout = Layout(a.n_motor, a.n_obs, a.n_action, a.n_recurrent)
    _, size = _ring_bytes(layout, a.chunk_ticks, a.ring_chunks)
    mm = mmap.mmap(a.ring_fd, size)
    counts, ring = _map_ring(mm, layout, a.chunk_ticks, a.ring_chunks)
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
                slot, n_rows = _SLOT.unpack(payload)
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
