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
    /policy        gvhc.log.Policy: t, tick, obs, action         only on ticks where the policy ran
    /timing        gvhc.log.Timing: t, tick, lateness_s, compute_s, overrun (bool)
    /mode          gvhc.log.Mode: t, tick, mode (int32), mode_name, safety_level (int32)   every tick
    /ground_truth  gvhc.log.GroundTruth: t, tick, pos_w, quat_wxyz, lin_vel_b   only from a simulator
    /events        JSON (jsonschema) t, kind, data: rare, human-readable
    /summary       JSON: the run summary, once at close
    metadata       one record per user entry, {"json": text}; "summary" {"json": text};
                   "gvhc_log" {format, version, n_motor, n_obs, n_action, remote_encoding}

t and every float are ``double`` (float64, exact; NaN and infinities are ordinary values), tick is
``uint64`` (a NaN tick from a caller's bug is logged as 2^64 - 1, read back as -1), arrays are packed
``repeated double``. The child does not use the protobuf runtime: it gathers each message's bytes
for a whole slot at once from the rows (constant field keys and lengths + the rows' raw little-endian
float64 bytes, one numpy ``take`` per channel), appends the tick varint and hands finished MCAP
message records to the mcap writer's open chunk (``_McapSink._emit``). Fields are written in field
number order except ``tick`` (and the int/string fields of /mode), which come last: any order is
valid protobuf. JSON text (events, summary, metadata) is strict: a NaN or infinite value there is
written as the string ``"NaN"``, ``"Infinity"`` or ``"-Infinity"``.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import fcntl
import json
import math
import mmap
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple

import numpy as np

from gvhc_runtime.errors import LogFormatError
from gvhc_runtime.records import REMOTE_BYTES, BasePose, JointCommand, Mode, RobotState

FORMAT_NAME = "gvhc-log"
FORMAT_VERSION = 2  # 1: every channel JSON (still read by log_reader); 2: per-tick channels protobuf
RESERVED_METADATA = ("gvhc_log", "summary")
REMOTE_ENCODING = "protobuf bytes: the 40 LowState wireless_remote bytes"
PROTO_PACKAGE = "gvhc.log"

RING_CHUNKS = 32  # slots in the shared ring: 3200 ticks (6.4 s at 500 Hz) of slack for disk stalls
MCAP_CHUNK_S = 0.5  # close an MCAP chunk after this much log time or wall time ...
MCAP_CHUNK_BYTES = 4 << 20  # ... or this many uncompressed message bytes: bounds what a kill can lose
_PIPE_BYTES = 1 << 20  # ask for a 1 MiB stdin pipe so bursts of events never block the loop
_CHILD_EXIT_TIMEOUT_S = 120.0  # close() waits this long for the child to drain the ring

# Scalar columns at the start of every row, in this order.
SCALARS = ("t", "tick", "mode", "lateness_s", "compute_s", "overrun", "safety_level", "flags", "base_height_m")
# Bits of the "flags" column: which optional inputs were given on that tick.
F_POLICY, F_BASE, F_TEMP, F_FAULT, F_HEIGHT = 1, 2, 4, 8, 16
_CHECKED = 32  # not a column bit: "the mandatory arrays have been checked" in McapLogWriter._validated
_REMOTE_F64 = REMOTE_BYTES // 8  # the 40 remote bytes ride in 5 float64 columns, bit for bit

_FRAME = struct.Struct("<cI")
_SLOT = struct.Struct("<II")


@dataclass(frozen=True)
class Layout:
    """Column layout of one tick row (float64), shared by the parent and the child.

    ``cols[name]`` is a slice into the row; array fields are in the order ``np.concatenate`` fills them.
    """

    n_motor: int
    n_obs: int
    n_action: int

    @property
    def arrays(self) -> tuple[tuple[str, int], ...]:
        """(column name, width) of the array part of the row, after ``SCALARS``."""
        n = self.n_motor
        return (
            ("q", n), ("dq", n), ("tau_est", n), ("quat_wxyz", 4), ("gyro", 3), ("acc", 3),
            ("remote", _REMOTE_F64), ("motor_temp", n), ("motor_fault", n),
            ("cmd_q", n), ("cmd_dq", n), ("cmd_tau", n), ("cmd_kp", n), ("cmd_kd", n),
            ("obs", self.n_obs), ("action", self.n_action),
            ("base_pos_w", 3), ("base_quat_wxyz", 4), ("base_lin_vel_b", 3),
        )  # fmt: skip

    @property
    def cols(self) -> dict[str, slice]:
        out = {name: slice(i, i + 1) for i, name in enumerate(SCALARS)}
        at = len(SCALARS)
        for name, width in self.arrays:
            out[name] = slice(at, at + width)
            at += width
        return out

    @property
    def width(self) -> int:
        return len(SCALARS) + sum(w for _, w in self.arrays)


class ProtoField(NamedTuple):
    """One field of a per-tick protobuf message (``PROTO_CHANNELS``)."""

    number: int
    name: str
    type: str  # protobuf scalar type: "double", "uint64", "int32", "bool", "string", "bytes", "sfixed64"
    repeated: bool = False  # packed repeated (proto3 default)
    optional: bool = False  # proto3 ``optional``: has presence, written only on ticks that have it
    column: str = ""  # the ``Layout`` column it is encoded from; "" = a per-row value (tick, /mode ints)
    flag: int = 0  # written only on ticks whose row has this F_* bit


def _vec(number: int, name: str, column: str, flag: int = 0) -> ProtoField:
    return ProtoField(number, name, "double", repeated=True, column=column, flag=flag)


_T = ProtoField(1, "t", "double", column="t")
_TICK = ProtoField(2, "tick", "uint64")

# topic -> (message name in PROTO_PACKAGE, fields). Field numbers are the file format: never reuse one.
PROTO_CHANNELS: dict[str, tuple[str, tuple[ProtoField, ...]]] = {
    "/state": ("State", (
        _T, _TICK, _vec(3, "q", "q"), _vec(4, "dq", "dq"), _vec(5, "tau_est", "tau_est"),
        _vec(6, "quat_wxyz", "quat_wxyz"), _vec(7, "gyro", "gyro"), _vec(8, "acc", "acc"),
        ProtoField(9, "remote", "bytes", column="remote"),
        _vec(10, "motor_temp", "motor_temp", F_TEMP),
        ProtoField(11, "motor_fault", "sfixed64", repeated=True, column="motor_fault", flag=F_FAULT),
        ProtoField(12, "base_height_m", "double", optional=True, column="base_height_m", flag=F_HEIGHT),
    )),
    "/command": ("Command", (
        _T, _TICK, _vec(3, "q", "cmd_q"), _vec(4, "dq", "cmd_dq"), _vec(5, "tau", "cmd_tau"),
        _vec(6, "kp", "cmd_kp"), _vec(7, "kd", "cmd_kd"),
    )),
    "/policy": ("Policy", (_T, _TICK, _vec(3, "obs", "obs"), _vec(4, "action", "action"))),
    "/timing": ("Timing", (
        _T, _TICK, ProtoField(3, "lateness_s", "double", column="lateness_s"),
        ProtoField(4, "compute_s", "double", column="compute_s"),
        ProtoField(5, "overrun", "bool", column="overrun"),
    )),
    "/mode": ("Mode", (
        _T, _TICK, ProtoField(3, "mode", "int32"), ProtoField(4, "mode_name", "string"),
        ProtoField(5, "safety_level", "int32"),
    )),
    "/ground_truth": ("GroundTruth", (
        _T, _TICK, _vec(3, "pos_w", "base_pos_w"), _vec(4, "quat_wxyz", "base_quat_wxyz"),
        _vec(5, "lin_vel_b", "base_lin_vel_b"),
    )),
}  # fmt: skip
# Channels written only on ticks whose row has this F_* bit (the others: every tick).
CHANNEL_FLAGS = {"/policy": F_POLICY, "/ground_truth": F_BASE}


def proto_schema(topic: str) -> tuple[str, bytes]:
    """(full message name, serialized FileDescriptorSet) of a per-tick channel: the MCAP schema."""
    from google.protobuf import descriptor_pb2 as pb

    name, fields = PROTO_CHANNELS[topic]
    fdp = pb.FieldDescriptorProto
    types = {"double": fdp.TYPE_DOUBLE, "uint64": fdp.TYPE_UINT64, "int32": fdp.TYPE_INT32,
             "bool": fdp.TYPE_BOOL, "string": fdp.TYPE_STRING, "bytes": fdp.TYPE_BYTES,
             "sfixed64": fdp.TYPE_SFIXED64}  # fmt: skip
    file = pb.FileDescriptorProto(
        name=f"{PROTO_PACKAGE.replace('.', '/')}/{name.lower()}.proto", package=PROTO_PACKAGE, syntax="proto3"
    )
    msg = file.message_type.add(name=name)
    for f in fields:
        field = msg.field.add(
            name=f.name, number=f.number, type=types[f.type], json_name=_camel(f.name),
            label=fdp.LABEL_REPEATED if f.repeated else fdp.LABEL_OPTIONAL,
        )  # fmt: skip
        if f.optional:  # proto3 `optional`: a synthetic oneof named "_<field>", after any real ones
            field.proto3_optional = True
            field.oneof_index = len(msg.oneof_decl)
            msg.oneof_decl.add(name=f"_{f.name}")
    return f"{PROTO_PACKAGE}.{name}", pb.FileDescriptorSet(file=[file]).SerializeToString()


def _camel(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(w.capitalize() for w in rest)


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
        self._layout = layout = Layout(int(n_motor), int(n_obs), int(n_action))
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
                sys.executable, "-m", "gvhc_runtime.log_writer",
                "--out-fd", str(out_fd), "--ring-fd", str(ring_fd), "--ack-fd", str(ack_w),
                "--n-motor", str(layout.n_motor), "--n-obs", str(layout.n_obs),
                "--n-action", str(layout.n_action),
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
        self._nan_base = BasePose(np.full(3, nan), np.full(4, nan), np.full(3, nan))
        self._remote_pad = np.zeros(_REMOTE_F64)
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
    ) -> None:
        """Log one tick: state and command (n_motor,), obs (n_obs,) and action (n_action,) when the
        policy ran, base when the simulator reports ground truth. Times in seconds."""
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
            self._validate(state, cmd, obs, action, base, flags)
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
                    base.pos_w, base.quat_wxyz, base.lin_vel_b,
                ),
                out=self._rowv[idx],
            )  # fmt: skip
        except (ValueError, TypeError) as e:
            self._validate(state, cmd, obs, action, base, flags)  # raises naming the bad array, if one is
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
_NON_FINITE = re.compile(r"-?Infinity|NaN")  # as Python's json writes them; no GVHC string contains them
_MODE_NAMES = {m.value: m.name for m in Mode}


def _schema(fields: dict[str, Any], title: str) -> bytes:
    """JSON schema of an object whose properties are all required-or-optional numbers/arrays."""
    return to_json({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
                    "type": "object", "properties": fields}).encode()  # fmt: skip


def _num() -> dict[str, str]:
    return {"type": "number"}


def _int() -> dict[str, str]:
    return {"type": "integer"}


def _vec(n: int, item: str = "number") -> dict[str, Any]:
    return {"type": "array", "items": {"type": item}, "minItems": n, "maxItems": n}


def channel_schemas(layout: Layout) -> dict[str, tuple[str, bytes]]:
    """topic -> (schema name, JSON schema) of every channel a GVHC log can hold."""
    n = layout.n_motor
    head = {"t": _num(), "tick": _int()}
    return {
        "/state": ("gvhc.State", _schema({
            **head, "q": _vec(n), "dq": _vec(n), "tau_est": _vec(n), "quat_wxyz": _vec(4), "gyro": _vec(3),
            "acc": _vec(3), "remote": _vec(REMOTE_BYTES, "integer"), "motor_temp": _vec(n),
            "motor_fault": _vec(n, "integer")}, "Robot state, SI units, motor order")),
        "/command": ("gvhc.Command", _schema({
            **head, "q": _vec(n), "dq": _vec(n), "tau": _vec(n), "kp": _vec(n), "kd": _vec(n)},
            "Joint command sent to the motors")),
        "/policy": ("gvhc.Policy", _schema({
            **head, "obs": _vec(layout.n_obs), "action": _vec(layout.n_action)}, "Policy input and output")),
        "/timing": ("gvhc.Timing", _schema({
            **head, "lateness_s": _num(), "compute_s": _num(), "overrun": {"type": "boolean"}},
            "Loop timing")),
        "/mode": ("gvhc.Mode", _schema({
            **head, "mode": _int(), "mode_name": {"type": "string"}, "safety_level": _int()},
            "Runtime mode")),
        "/ground_truth": ("gvhc.GroundTruth", _schema({
            **head, "pos_w": _vec(3), "quat_wxyz": _vec(4), "lin_vel_b": _vec(3)}, "Simulator pelvis pose")),
        "/events": ("gvhc.Event", _schema({
            "t": _num(), "kind": {"type": "string"}, "data": {"type": "object"}}, "Rare runtime event")),
        "/summary": ("gvhc.Summary", _schema({}, "Run summary")),
    }  # fmt: skip


def _columns_of(layout: Layout, *names: str) -> np.ndarray:
    """Column indices (int array) of the named fields of a row."""
    cols = layout.cols
    return np.concatenate([np.arange(layout.width)[cols[n]] for n in names])


class _McapSink:
    """Turns tick rows and events into MCAP messages; closes a chunk every ~MCAP_CHUNK_S."""

    def __init__(self, out: BinaryIO, layout: Layout, metadata: dict[str, str]) -> None:
        from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

        self._out = out
        self._layout = layout
        self._cols = c = layout.cols
        self._schemas = channel_schemas(layout)
        # Float columns written on every tick, and per optional input (flag bit) the ones it adds.
        self._always = _columns_of(
            layout, "t", "lateness_s", "compute_s", "q", "dq", "tau_est", "quat_wxyz", "gyro", "acc",
            "cmd_q", "cmd_dq", "cmd_tau", "cmd_kp", "cmd_kd",
        )  # fmt: skip
        self._optional = [
            (F_TEMP, _columns_of(layout, "motor_temp")),
            (F_POLICY, _columns_of(layout, "obs", "action")),
            (F_BASE, _columns_of(layout, "base_pos_w", "base_quat_wxyz", "base_lin_vel_b")),
        ]
        # chunk_size is only a backstop: maybe_flush closes chunks sooner, by time.
        self._w = Writer(out, chunk_size=2 * MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=f"{FORMAT_NAME}/{FORMAT_VERSION}; {LIBRARY_IDENTIFIER}")
        self._w.add_metadata("gvhc_log", {
            "format": FORMAT_NAME, "version": str(FORMAT_VERSION), "n_motor": str(layout.n_motor),
            "n_obs": str(layout.n_obs), "n_action": str(layout.n_action), "remote_encoding": REMOTE_ENCODING,
        })  # fmt: skip
        for name, text in metadata.items():
            self._w.add_metadata(name, {"json": text})
        self._w.flush()  # header and metadata are on disk before the first tick
        self._channels: dict[str, int] = {}
        self._enc = json.JSONEncoder(separators=(",", ":"), default=_json_default).encode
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
            name, schema = self._schemas[topic]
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

    def _put(self, cid: int, ns: int, msg: dict[str, Any], seq: int, fix: bool = False) -> None:
        """Add one message; ``fix``: the message may hold NaN/Infinity, quote them (strict JSON)."""
        text = self._enc(msg)
        if fix:
            text = _NON_FINITE.sub(r'"\g<0>"', text)
        data = text.encode()
        if not self._pending:
            self._chunk_first_ns = ns
        self._w.add_message(channel_id=cid, log_time=ns, data=data, publish_time=ns, sequence=seq)
        self._pending += 1
        self._pending_bytes += len(data)
        self.messages += 1

    def write_rows(self, rows: np.ndarray) -> None:
        """rows: (n, layout.width) float64 tick rows -> the per-tick channels."""
        c = self._cols
        ro = c["remote"].start * 8
        remote = rows.view(np.uint8)[:, ro : ro + REMOTE_BYTES].tolist()
        flags_col = np.nan_to_num(rows[:, c["flags"].start]).astype(np.int64)
        any_flags = int(np.bitwise_or.reduce(flags_col)) if len(flags_col) else 0
        faults: list[list[int]] | None = None
        if any_flags & F_FAULT:
            faults = np.nan_to_num(rows[:, c["motor_fault"]], nan=0.0).astype(np.int64).tolist()
        # Rows whose logged floats are all finite take the fast path; the others get NaN/Infinity quoted.
        finite = np.isfinite(rows)
        ok = finite[:, self._always].all(axis=1)
        for flag, cols in self._optional:
            ok &= finite[:, cols].all(axis=1) | ((flags_col & flag) == 0)
        fix_rows = (~ok).tolist()
        # Slices and channel ids as locals: this loop is the child's whole workload.
        sq, sdq, stau, squat, sgyro, sacc = (c[k] for k in ("q", "dq", "tau_est", "quat_wxyz", "gyro", "acc"))
        stemp = c["motor_temp"]
        cq, cdq, ctau, ckp, ckd = (c[k] for k in ("cmd_q", "cmd_dq", "cmd_tau", "cmd_kp", "cmd_kd"))
        sobs, sact = c["obs"], c["action"]
        bpos, bquat, bvel = (c[k] for k in ("base_pos_w", "base_quat_wxyz", "base_lin_vel_b"))
        ch_state, ch_cmd, ch_timing, ch_mode = map(self._cid, ("/state", "/command", "/timing", "/mode"))
        put, mode_names = self._put, _MODE_NAMES
        # Integer columns converted in one go (and a NaN from a caller's bug cannot kill the writer).
        int_cols = rows[:, [c["tick"].start, c["mode"].start, c["safety_level"].start]]
        ints = np.nan_to_num(int_cols, nan=-1.0, posinf=-1.0, neginf=-1.0).astype(np.int64).tolist()
        flags_list = flags_col.tolist()
        for i, r in enumerate(rows.tolist()):
            t = r[0]
            tick, mode, safety_level = ints[i]
            flags = flags_list[i]
            ns = self._ns(t)
            seq = tick & 0xFFFFFFFF
            fix = fix_rows[i]
            st = {"t": t, "tick": tick, "q": r[sq], "dq": r[sdq], "tau_est": r[stau], "quat_wxyz": r[squat],
                  "gyro": r[sgyro], "acc": r[sacc], "remote": remote[i]}  # fmt: skip
            if flags & F_TEMP:
                st["motor_temp"] = r[stemp]
            if flags & F_FAULT and faults is not None:
                st["motor_fault"] = faults[i]
            put(ch_state, ns, st, seq, fix)
            put(ch_cmd, ns, {"t": t, "tick": tick, "q": r[cq], "dq": r[cdq], "tau": r[ctau], "kp": r[ckp],
                             "kd": r[ckd]}, seq, fix)  # fmt: skip
            if flags & F_POLICY:
                policy = {"t": t, "tick": tick, "obs": r[sobs], "action": r[sact]}
                put(self._cid("/policy"), ns, policy, seq, fix)
            put(ch_timing, ns, {"t": t, "tick": tick, "lateness_s": r[3], "compute_s": r[4],
                                "overrun": bool(r[5])}, seq, fix)  # fmt: skip
            mode_name = mode_names.get(mode, str(mode))
            put(ch_mode, ns, {"t": t, "tick": tick, "mode": mode, "mode_name": mode_name,
                              "safety_level": safety_level}, seq, fix)  # fmt: skip
            if flags & F_BASE:
                truth = {"t": t, "tick": tick, "pos_w": r[bpos], "quat_wxyz": r[bquat], "lin_vel_b": r[bvel]}
                put(self._cid("/ground_truth"), ns, truth, seq, fix)

    def write_event(self, event: dict[str, Any]) -> None:
        self._event_seq += 1
        self._put(self._cid("/events"), self._ns(event["t"]), event, self._event_seq)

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
            self._w.flush()  # finishes the chunk and pushes it to the OS: a kill keeps it
            self._pending = self._pending_bytes = 0
            self._chunk_wall = time.monotonic()

    def finish(self, summary: Any) -> None:
        """Write the summary (if the parent sent one), the MCAP summary section and footer; fsync."""
        if summary is not None:
            text = to_json(summary)
            self._put(self._cid("/summary"), self._last_ns, summary, 1)
            self._w.flush()  # file order: the last chunk (with /summary), then the summary metadata
            self._w.add_metadata("summary", {"json": text})
        self._w.finish()
        self._out.flush()
        os.fsync(self._out.fileno())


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
    p = argparse.ArgumentParser(prog="gvhc_runtime.log_writer", description="GVHC log writer (child process)")
    for name in ("out-fd", "ring-fd", "ack-fd", "n-motor", "n-obs", "n-action", "chunk-ticks", "ring-chunks"):
        p.add_argument(f"--{name}", type=int, required=True)
    a = p.parse_args(argv)
    layout = Layout(a.n_motor, a.n_obs, a.n_action)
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
    summary: Any = None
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
                sink.write_event(json.loads(payload))
            elif kind == b"S":
                summary = json.loads(payload)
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
