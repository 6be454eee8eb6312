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
message records to the mcap writer's open chunk (``log_child._McapSink._emit``); chunks are zstd level 1
(``MCAP_ZSTD_LEVEL``), which costs the child less than the encoding. Fields are written in field
number order except ``tick`` (and the int/string fields of /mode), which come last: any order is
valid protobuf. JSON text (events, summary, metadata) is strict: a NaN or infinite value there is
written as the string ``"NaN"``, ``"Infinity"`` or ``"-Infinity"``.
"""

from __future__ import annotations

import dataclasses
import enum
import fcntl
import json
import math
import mmap
import os
import struct
import subprocess
import sys
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from gvhc.runtime.child_process import shared_memory, spawn
from gvhc.runtime.errors import LogFormatError
from gvhc.runtime.log_schema import (F_BASE, F_FAULT, F_HEIGHT, F_POLICY, F_RECURRENT, F_TEMP, REMOTE_F64,
                                     RESERVED_METADATA, Layout)
from gvhc.runtime.records import REMOTE_BYTES, BasePose, JointCommand, RobotState


_CHECKED = 32  # not a column bit (log_schema's F_*): "the mandatory arrays have been checked" in _validated
RING_CHUNKS = 32  # slots in the shared ring: 3200 ticks (6.4 s at 500 Hz) of slack for disk stalls
MCAP_CHUNK_S = 0.5  # close an MCAP chunk after this much log time or wall time ...
MCAP_CHUNK_BYTES = 4 << 20  # ... or this many uncompressed message bytes: bounds what a kill can lose
# zstd level of the MCAP chunks. mcap's Writer uses level 3, ~230 MB/s on float64 tick data (~12 us a
# tick, half the child's time); level 1 is 2.5x as fast for a file 1 % larger.
MCAP_ZSTD_LEVEL = 1
_PIPE_BYTES = 1 << 20  # ask for a 1 MiB stdin pipe so bursts of events never block the loop
_CHILD_EXIT_TIMEOUT_S = 120.0  # close() waits this long for the child to drain the ring


FRAME = struct.Struct("<cI")
SLOT = struct.Struct("<II")


def uvarint(value: int) -> bytes:
    """Protobuf base-128 varint of an unsigned integer (< 2^64)."""
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def ring_bytes(layout: Layout, chunk_ticks: int, ring_chunks: int) -> tuple[int, int]:
    """(offset of the rows block, total size) of the shared ring, in bytes; rows 64-byte aligned."""
    rows_at = -(-ring_chunks * 8 // 64) * 64
    return rows_at, rows_at + ring_chunks * chunk_ticks * layout.width * 8


def map_ring(
    mm: mmap.mmap, layout: Layout, chunk_ticks: int, ring_chunks: int
) -> tuple[np.ndarray, np.ndarray]:
    """Views of the ring: counts (ring_chunks,) int64 and rows (ring_chunks, chunk_ticks, width) float64."""
    rows_at, _ = ring_bytes(layout, chunk_ticks, ring_chunks)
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
        ack_r, ack_w = os.pipe()
        ring_fd = -1
        try:
            _, size = ring_bytes(layout, chunk_ticks, self._ring_chunks)
            ring_fd, self._mm = shared_memory("gvhc-log-ring", size)
            args = [
                "--out-fd", str(out_fd), "--ring-fd", str(ring_fd), "--ack-fd", str(ack_w),
                "--n-motor", str(layout.n_motor), "--n-obs", str(layout.n_obs),
                "--n-action", str(layout.n_action), "--n-recurrent", str(layout.n_recurrent),
                "--chunk-ticks", str(chunk_ticks), "--ring-chunks", str(self._ring_chunks),
            ]  # fmt: skip
            # stdin carries the frames; the child never prints
            self._proc = spawn("gvhc.runtime.log_child", args, (out_fd, ring_fd, ack_w), stdin=subprocess.PIPE)
        except BaseException:
            os.close(ack_r)
            raise
        finally:
            for fd in (out_fd, ring_fd, ack_w):
                if fd >= 0:
                    os.close(fd)
        self._ack_fd = ack_r
        assert self._proc.stdin is not None
        self._stdin_fd = self._proc.stdin.fileno()
        try:
            fcntl.fcntl(self._stdin_fd, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        except OSError:
            pass  # a smaller pipe only means an event burst may block briefly
        self._closed = False

        self._counts, rows = map_ring(self._mm, layout, chunk_ticks, self._ring_chunks)
        rows.fill(0.0)  # fault every page in now (~10 ms): a first touch in append costs ~30 us a tick
        # One precomputed view per ring row (slot * chunk_ticks + row) so append does no slicing.
        self._rowv = list(rows.reshape(-1, layout.width))
        cols = layout.cols
        self._remote_at = cols["remote"].start * 8  # byte offset of the remote bytes within a row
        self._row_bytes = layout.width * 8
        self._rows_at = ring_bytes(layout, chunk_ticks, self._ring_chunks)[0]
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
        self._send(b"C", SLOT.pack(self._slot, self._row))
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
        data = memoryview(FRAME.pack(kind, len(payload)) + payload)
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
