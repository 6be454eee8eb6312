"""The log's format, defined once: the tick row's columns (``Layout``: what the loop copies into the shared
ring, what the writer's child and the live feed read), the per-tick protobuf channels (``PROTO_CHANNELS``:
field numbers, types, the column each is encoded from), and the reader's tables derived from them
(``TOPICS``, ``FIELDS``, ``OPTIONAL_FIELDS``, ``NAN_WHEN_ABSENT``). The writer, the reader and the live feed
import these; none restates a field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from gvhc.runtime.records import REMOTE_BYTES

FORMAT_NAME = "gvhc-log"
FORMAT_VERSION = 2  # 1: every channel JSON (still read by log_reader); 2: per-tick channels protobuf
RESERVED_METADATA = ("gvhc_log", "summary")
REMOTE_ENCODING = "protobuf bytes: the 40 LowState wireless_remote bytes"
PROTO_PACKAGE = "gvhc.log"

# Scalar columns at the start of every row, in this order.
SCALARS = (
    "t", "tick", "mode", "lateness_s", "compute_s", "overrun", "safety_level", "flags", "base_height_m"
)  # fmt: skip
# Bits of the "flags" column: which optional inputs were given on that tick.
F_POLICY, F_BASE, F_TEMP, F_FAULT, F_HEIGHT = 1, 2, 4, 8, 16
F_RECURRENT = 64
REMOTE_F64 = REMOTE_BYTES // 8  # the 40 remote bytes ride in 5 float64 columns, bit for bit

# The array columns after SCALARS, in row order: (name, width); a str width is a Layout attribute.
ARRAY_COLUMNS: tuple[tuple[str, int | str], ...] = (
    ("q", "n_motor"), ("dq", "n_motor"), ("tau_est", "n_motor"), ("quat_wxyz", 4), ("gyro", 3), ("acc", 3),
    ("remote", REMOTE_F64), ("motor_temp", "n_motor"), ("motor_fault", "n_motor"),
    ("cmd_q", "n_motor"), ("cmd_dq", "n_motor"), ("cmd_tau", "n_motor"), ("cmd_kp", "n_motor"),
    ("cmd_kd", "n_motor"), ("obs", "n_obs"), ("action", "n_action"),
    ("base_pos_w", 3), ("base_quat_wxyz", 4), ("base_lin_vel_b", 3), ("recurrent", "n_recurrent"),
)  # fmt: skip



@dataclass(frozen=True)
class Layout:
    """Column layout of one tick row (float64), shared by the parent and the child.

    ``cols[name]`` is a slice into the row; array fields are in the order ``np.concatenate`` fills them.
    """

    n_motor: int
    n_obs: int
    n_action: int
    n_recurrent: int = 0  # floats of the policy's recurrent state (0: none, or not logged)

    @property
    def arrays(self) -> tuple[tuple[str, int], ...]:
        """(column name, width) of the array part of the row, after ``SCALARS``."""
        return tuple((name, w if isinstance(w, int) else getattr(self, w)) for name, w in ARRAY_COLUMNS)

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


T_FIELD = ProtoField(1, "t", "double", column="t")
TICK_FIELD = ProtoField(2, "tick", "uint64")

# topic -> (message name in PROTO_PACKAGE, fields). Field numbers are the file format: never reuse one.
PROTO_CHANNELS: dict[str, tuple[str, tuple[ProtoField, ...]]] = {
    "/state": ("State", (
        T_FIELD, TICK_FIELD, _vec(3, "q", "q"), _vec(4, "dq", "dq"), _vec(5, "tau_est", "tau_est"),
        _vec(6, "quat_wxyz", "quat_wxyz"), _vec(7, "gyro", "gyro"), _vec(8, "acc", "acc"),
        ProtoField(9, "remote", "bytes", column="remote"),
        _vec(10, "motor_temp", "motor_temp", F_TEMP),
        ProtoField(11, "motor_fault", "sfixed64", repeated=True, column="motor_fault", flag=F_FAULT),
        ProtoField(12, "base_height_m", "double", optional=True, column="base_height_m", flag=F_HEIGHT),
    )),
    "/command": ("Command", (
        T_FIELD, TICK_FIELD, _vec(3, "q", "cmd_q"), _vec(4, "dq", "cmd_dq"), _vec(5, "tau", "cmd_tau"),
        _vec(6, "kp", "cmd_kp"), _vec(7, "kd", "cmd_kd"),
    )),
    "/policy": ("Policy", (T_FIELD, TICK_FIELD, _vec(3, "obs", "obs"), _vec(4, "action", "action"),
                           _vec(5, "recurrent", "recurrent", F_RECURRENT))),
    "/timing": ("Timing", (
        T_FIELD, TICK_FIELD, ProtoField(3, "lateness_s", "double", column="lateness_s"),
        ProtoField(4, "compute_s", "double", column="compute_s"),
        ProtoField(5, "overrun", "bool", column="overrun"),
    )),
    "/mode": ("Mode", (
        T_FIELD, TICK_FIELD, ProtoField(3, "mode", "int32"), ProtoField(4, "mode_name", "string"),
        ProtoField(5, "safety_level", "int32"),
    )),
    "/ground_truth": ("GroundTruth", (
        T_FIELD, TICK_FIELD, _vec(3, "pos_w", "base_pos_w"), _vec(4, "quat_wxyz", "base_quat_wxyz"),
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


# -- the reader's view, derived from the channels above ------------------------------------------------
_DTYPES = {"double": np.float64, "uint64": np.int64, "int32": np.int64, "bool": np.bool_, "string": np.str_,
           "bytes": np.uint8, "sfixed64": np.int64}
_WIDTHS = dict(ARRAY_COLUMNS)


def _width(f: ProtoField) -> int | str | None:
    if f.type == "bytes":
        return REMOTE_BYTES
    if not f.repeated:
        return None
    return _WIDTHS[f.column]


# topic -> LogData attribute
TOPICS: dict[str, str] = {topic: topic.lstrip("/") for topic in PROTO_CHANNELS}
# attribute -> field -> (dtype, width): width None = scalar, int, or a "gvhc_log" metadata key (n_motor, ...).
# Every field a channel always carries, and proto3-optional scalars (NaN where absent).
FIELDS: dict[str, dict[str, tuple[Any, int | str | None]]] = {
    TOPICS[topic]: {f.name: (_DTYPES[f.type], _width(f)) for f in fields if not (f.flag and not f.optional)}
    for topic, (_, fields) in PROTO_CHANNELS.items()
}
# Arrays present only on ticks where the loop had them (a flag bit), by attribute.
OPTIONAL_FIELDS: dict[str, dict[str, tuple[Any, int | str | None]]] = {
    TOPICS[topic]: opt for topic, (_, fields) in PROTO_CHANNELS.items()
    if (opt := {f.name: (_DTYPES[f.type], _width(f)) for f in fields if f.flag and not f.optional})
}
# Always in LogData, NaN on ticks that did not have them (and in files written before they existed).
NAN_WHEN_ABSENT: dict[str, set[str]] = {
    TOPICS[topic]: names for topic, (_, fields) in PROTO_CHANNELS.items()
    if (names := {f.name for f in fields if f.optional})
}
