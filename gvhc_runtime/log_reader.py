"""Read a GVHC MCAP log (see ``log_writer``) back into numpy arrays, also when it was cut short.

A writer that was killed leaves a file without its summary section and footer, possibly cut in the
middle of a record. The reader streams records from the start and stops at the first record that is
incomplete (or damaged), keeping every complete chunk before it; ``LogData.truncated`` tells.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.records import Channel, McapRecord, Message, Metadata
from mcap.stream_reader import StreamReader

from gvhc_runtime.errors import LogFormatError
from gvhc_runtime.log_writer import RESERVED_METADATA
from gvhc_runtime.records import REMOTE_BYTES

MCAP_MAGIC = b"\x89MCAP0\r\n"

# topic -> LogData attribute
TOPICS = {
    "/state": "state",
    "/command": "command",
    "/policy": "policy",
    "/timing": "timing",
    "/mode": "mode",
    "/ground_truth": "ground_truth",
}

# attribute -> field -> (dtype, width): width None = scalar, int, or a "gvhc_log" metadata key.
# Used for dtypes and to give empty channels arrays of the right shape, e.g. policy["obs"] (0, n_obs).
FIELDS: dict[str, dict[str, tuple[Any, int | str | None]]] = {
    "state": {
        "t": (np.float64, None), "tick": (np.int64, None), "q": (np.float64, "n_motor"),
        "dq": (np.float64, "n_motor"), "tau_est": (np.float64, "n_motor"), "quat_wxyz": (np.float64, 4),
        "gyro": (np.float64, 3), "acc": (np.float64, 3), "remote": (np.uint8, REMOTE_BYTES),
    },
    "command": {
        "t": (np.float64, None), "tick": (np.int64, None), "q": (np.float64, "n_motor"),
        "dq": (np.float64, "n_motor"), "tau": (np.float64, "n_motor"), "kp": (np.float64, "n_motor"),
        "kd": (np.float64, "n_motor"),
    },
    "policy": {
        "t": (np.float64, None), "tick": (np.int64, None), "obs": (np.float64, "n_obs"),
        "action": (np.float64, "n_action"),
    },
    "timing": {
        "t": (np.float64, None), "tick": (np.int64, None), "lateness_s": (np.float64, None),
        "compute_s": (np.float64, None), "overrun": (np.bool_, None),
    },
    "mode": {
        "t": (np.float64, None), "tick": (np.int64, None), "mode": (np.int64, None),
        "mode_name": (np.str_, None), "safety_level": (np.int64, None),
    },
    "ground_truth": {
        "t": (np.float64, None), "tick": (np.int64, None), "pos_w": (np.float64, 3),
        "quat_wxyz": (np.float64, 4), "lin_vel_b": (np.float64, 3),
    },
}  # fmt: skip
# Present only on ticks where the bridge reported them: (dtype, width).
OPTIONAL_FIELDS = {"state": {"motor_temp": (np.float64, "n_motor"), "motor_fault": (np.int64, "n_motor")}}


@dataclass
class LogData:
    """A whole log. Per-tick channels are dicts field -> array with one row per message, in log order.

    state: "t" (T,) [s], "tick" (T,) int64, "q"/"dq"/"tau_est" (T, n_motor), "quat_wxyz" (T, 4),
        "gyro"/"acc" (T, 3), "remote" (T, 40) uint8; "motor_temp" (T, n_motor) float and "motor_fault"
        (T, n_motor) int64 only if some tick had them (float with NaN rows if only some did).
    command: "t", "tick", "q"/"dq"/"tau"/"kp"/"kd" (T, n_motor).
    policy: "t", "tick" (P,), "obs" (P, n_obs), "action" (P, n_action): ticks where the policy ran.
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
class RecordStream:
    """Records of an MCAP file in file order; ``truncated``/``damage`` are set once iteration ends."""

    path: Path
    truncated: bool = False
    damage: str = ""
    topics: dict[int, str] = field(default_factory=dict)

    def records(self) -> Iterator[McapRecord]:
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
            f.seek(0)
            it = StreamReader(_ExactReader(f, size), validate_crcs=True).records  # type: ignore[arg-type]
            ended = False
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    ended = True
                    break
                except _Cut:
                    break
                except Exception as e:  # noqa: BLE001 - any damage past the header ends the readable part
                    self.damage = f"{type(e).__name__}: {e}"
                    break
                if isinstance(rec, Channel):
                    self.topics[rec.id] = rec.topic
                yield rec
            self.truncated = not ended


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


def _columns(name: str, msgs: list[dict[str, Any]], dims: dict[str, int]) -> dict[str, np.ndarray]:
    """Messages of one channel -> field -> array (one row per message)."""
    spec = FIELDS.get(name, {})
    optional = OPTIONAL_FIELDS.get(name, {})
    keys: dict[str, None] = dict.fromkeys(spec)
    for m in msgs[:1]:
        keys.update(dict.fromkeys(m))
    for key in optional:
        if any(key in m for m in msgs):
            keys[key] = None
    out: dict[str, np.ndarray] = {}
    for key in keys:
        dtype, width = spec.get(key) or optional.get(key) or (None, None)
        if not msgs:
            out[key] = np.zeros((0, *_width(width, dims)), dtype=dtype or np.float64)
            continue
        values = [m.get(key) for m in msgs]
        if any(v is None for v in values):
            # An optional field that only some ticks had: float rows, NaN where it was missing.
            shape = np.shape(next(v for v in values if v is not None))
            nan_row = np.full(shape, np.nan)
            out[key] = np.array([nan_row if v is None else v for v in values], dtype=np.float64)
        else:
            out[key] = np.array(values, dtype=dtype)
    return out


def _layout_dims(meta: dict[str, dict[str, str]]) -> dict[str, int]:
    raw = meta.get("gvhc_log", {})
    dims: dict[str, int] = {}
    for key in ("n_motor", "n_obs", "n_action"):
        try:
            dims[key] = int(raw[key])
        except (KeyError, ValueError):
            pass
    return dims


def read_log(path: str | Path) -> LogData:
    """Read every message of a GVHC log; a truncated file gives its complete chunks, truncated=True.

    Raises LogFormatError (naming the path) if the file cannot be read or is not MCAP.
    """
    stream = RecordStream(Path(path))
    blobs: dict[str, list[bytes]] = {}
    meta: dict[str, dict[str, str]] = {}
    for rec in stream.records():
        if isinstance(rec, Message):
            topic = stream.topics.get(rec.channel_id)
            if topic is not None:
                blobs.setdefault(topic, []).append(rec.data)
        elif isinstance(rec, Metadata):
            meta[rec.name] = rec.metadata
    dims = _layout_dims(meta)
    try:
        channels = {
            name: _columns(name, _json_list(blobs.get(topic, [])), dims) for topic, name in TOPICS.items()
        }
        events = _json_list(blobs.get("/events", []))
        summaries = _json_list(blobs.get("/summary", []))
    except (ValueError, TypeError) as e:
        raise LogFormatError(f"{stream.path}: a message is not the JSON a GVHC log holds: {e}") from e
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


__all__ = ["FIELDS", "LogData", "MCAP_MAGIC", "RecordStream", "TOPICS", "read_log"]
