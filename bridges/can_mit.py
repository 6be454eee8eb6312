"""The "MIT mode" CAN frames of Mini-Cheetah style actuators (Ben Katz's motor controller, CubeMars AK,
T-motor AK and the many drivers that copied them): pure codec functions, no bus.

Every quantity is a float mapped linearly onto an unsigned integer, ``[lo, hi] -> [0, 2^bits - 1]``, after
clamping to ``[lo, hi]``; the ranges are per motor (firmware constants, so they come from config).

Command frame, host -> motor, 8 bytes, big-endian bit fields (bit 63 = MSB of byte 0)::

    byte   0        1        2        3          4        5        6          7
         [ p 15:8 ][ p 7:0 ][ v 11:4 ][v 3:0|kp 11:8][ kp 7:0 ][ kd 11:4 ][kd 3:0|t 11:8][ t 7:0 ]

i.e. position 16 bit, velocity 12, kp 12, kd 12, feed-forward torque 12 (64 bits, no padding).

Reply frame, motor -> host, 6 bytes (+ optional bytes 6 and 7)::

    byte   0          1        2        3          4          5        6 (opt)       7 (opt)
         [ motor id ][ p 15:8 ][ p 7:0 ][ v 11:4 ][v 3:0|t 11:8][ t 7:0 ][ temp, int8 C ][ error code ]

The reply's torque (on some drivers: current) uses the same ``t_min``/``t_max`` range as the command.
Temperature (signed byte, deg C) and error byte are what CubeMars AK drivers add in MIT mode; drivers with
6-byte replies leave them out and ``decode_reply`` returns None for them.

Special frames (8 bytes, on the motor's own CAN id): ``FF FF FF FF FF FF FF FC`` enter motor mode,
``... FD`` exit motor mode, ``... FE`` set the current position as zero. They collide with a command whose
p, v, kp, kd are all at their maximum and whose torque code is 0xFFC..0xFFE; ``encode_command`` never
emits them: in that one corner it lowers kd by one step (the only deviation beyond half a step).

Quantisation: encoding rounds to the nearest code, so a value inside its range decodes to within half a
step (``resolution(ranges)`` gives one step per field); outside its range it decodes to the range end.
(Katz's reference ``float_to_uint`` truncates instead, an error of up to one step; decoding is identical.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

POS_BITS = 16
VEL_BITS = 12
KP_BITS = 12
KD_BITS = 12
TAU_BITS = 12

COMMAND_LEN = 8
REPLY_LEN = 6  # minimum; 8 with temperature and error code

ENTER_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFC")
EXIT_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFD")
SET_ZERO = bytes.fromhex("FFFFFFFFFFFFFFFE")


class Special(Enum):
    ENTER_MOTOR_MODE = ENTER_MOTOR_MODE
    EXIT_MOTOR_MODE = EXIT_MOTOR_MODE
    SET_ZERO = SET_ZERO


_SPECIAL_BY_BYTES = {s.value: s for s in Special}


@dataclass(frozen=True, slots=True)
class MitRanges:
    """The firmware's value ranges of one motor: rad, rad/s, N m/rad, N m s/rad, N m."""

    p_min: float
    p_max: float
    v_min: float
    v_max: float
    kp_max: float
    kd_max: float
    t_min: float
    t_max: float
    kp_min: float = 0.0
    kd_min: float = 0.0

    def __post_init__(self) -> None:
        for lo, hi in (("p_min", "p_max"), ("v_min", "v_max"), ("kp_min", "kp_max"), ("kd_min", "kd_max"),
                       ("t_min", "t_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ValueError(f"{lo} {a} must be finite and < {hi} {b}")


class MitCommand(NamedTuple):
    q: float
    dq: float
    kp: float
    kd: float
    tau: float


class MitReply(NamedTuple):
    motor_id: int
    q: float
    dq: float
    tau: float
    temperature_c: int | None = None
    error: int | None = None


class MitResolution(NamedTuple):
    """One quantisation step of each field, in its unit."""

    q: float
    dq: float
    kp: float
    kd: float
    tau: float


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Clamp x to [lo, hi] and map it to the nearest code of ``bits`` bits. NaN/inf raise ValueError."""
    if not math.isfinite(x):
        raise ValueError(f"value {x} is not finite")
    top = (1 << bits) - 1
    if x <= lo:
        return 0
    if x >= hi:
        return top
    return int((x - lo) * top / (hi - lo) + 0.5)


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    return lo + u * (hi - lo) / ((1 << bits) - 1)


def resolution(r: MitRanges) -> MitResolution:
    return MitResolution(
        q=(r.p_max - r.p_min) / ((1 << POS_BITS) - 1),
        dq=(r.v_max - r.v_min) / ((1 << VEL_BITS) - 1),
        kp=(r.kp_max - r.kp_min) / ((1 << KP_BITS) - 1),
        kd=(r.kd_max - r.kd_min) / ((1 << KD_BITS) - 1),
        tau=(r.t_max - r.t_min) / ((1 << TAU_BITS) - 1),
    )


def _code(name: str, x: float, lo: float, hi: float, bits: int) -> int:
    try:
        return float_to_uint(float(x), lo, hi, bits)
    except ValueError:
        raise ValueError(f"{name} {x} is not finite") from None


def encode_command(r: MitRanges, q: float, dq: float, kp: float, kd: float, tau: float) -> bytes:
    """The 8-byte MIT command frame. Values are clamped to the ranges; a non-finite value raises ValueError
    naming the field (a motor must never receive one)."""
    p_i = _code("q", q, r.p_min, r.p_max, POS_BITS)
    v_i = _code("dq", dq, r.v_min, r.v_max, VEL_BITS)
    kp_i = _code("kp", kp, r.kp_min, r.kp_max, KP_BITS)
    kd_i = _code("kd", kd, r.kd_min, r.kd_max, KD_BITS)
    t_i = _code("tau", tau, r.t_min, r.t_max, TAU_BITS)
    if p_i == 0xFFFF and v_i == 0xFFF and kp_i == 0xFFF and kd_i == 0xFFF and 0xFFC <= t_i <= 0xFFE:
        kd_i = 0xFFE  # would read as a special frame
    word = (p_i << 48) | (v_i << 36) | (kp_i << 24) | (kd_i << 12) | t_i
    return word.to_bytes(8, "big")


def decode_command(r: MitRanges, data: bytes | bytearray) -> MitCommand:
    """The motor's side: the 5 values of a command frame (callers check ``special_frame`` first)."""
    if len(data) != COMMAND_LEN:
        raise ValueError(f"MIT command frame must have {COMMAND_LEN} bytes, got {len(data)}")
    word = int.from_bytes(data, "big")
    return MitCommand(
        q=uint_to_float(word >> 48, r.p_min, r.p_max, POS_BITS),
        dq=uint_to_float((word >> 36) & 0xFFF, r.v_min, r.v_max, VEL_BITS),
        kp=uint_to_float((word >> 24) & 0xFFF, r.kp_min, r.kp_max, KP_BITS),
        kd=uint_to_float((word >> 12) & 0xFFF, r.kd_min, r.kd_max, KD_BITS),
        tau=uint_to_float(word & 0xFFF, r.t_min, r.t_max, TAU_BITS),
    )


def special_frame(data: bytes | bytearray) -> Special | None:
    """Which special frame ``data`` is, or None for an ordinary command."""
    if len(data) != COMMAND_LEN:
        return None
    return _SPECIAL_BY_BYTES.get(bytes(data))


def encode_reply(r: MitRanges, motor_id: int, q: float, dq: float, tau: float,
                 temperature_c: int | None = None, error: int | None = None) -> bytes:
    """The motor's reply: 6 bytes, or 8 when temperature and error are given (both or neither)."""
    if not 0 <= motor_id <= 0xFF:
        raise ValueError(f"motor id {motor_id} does not fit the reply's 8-bit id field")
    p_i = _code("q", q, r.p_min, r.p_max, POS_BITS)
    v_i = _code("dq", dq, r.v_min, r.v_max, VEL_BITS)
    t_i = _code("tau", tau, r.t_min, r.t_max, TAU_BITS)
    word = (motor_id << 40) | (p_i << 24) | (v_i << 12) | t_i
    out = word.to_bytes(6, "big")
    if temperature_c is None and error is None:
        return out
    temp = max(-128, min(127, int(temperature_c or 0)))
    return out + bytes((temp & 0xFF, int(error or 0) & 0xFF))


def decode_reply(r: MitRanges, data: bytes | bytearray) -> MitReply:
    """Decode a reply frame (6 to 8 bytes). Byte 6, when present, is the temperature (int8, deg C), byte 7
    the error code."""
    n = len(data)
    if n < REPLY_LEN:
        raise ValueError(f"MIT reply frame must have at least {REPLY_LEN} bytes, got {n}")
    word = int.from_bytes(data[:6], "big")
    temp = None
    err = None
    if n >= 7:
        temp = data[6] - 256 if data[6] > 127 else data[6]
    if n >= 8:
        err = data[7]
    return MitReply(
        motor_id=word >> 40,
        q=uint_to_float((word >> 24) & 0xFFFF, r.p_min, r.p_max, POS_BITS),
        dq=uint_to_float((word >> 12) & 0xFFF, r.v_min, r.v_max, VEL_BITS),
        tau=uint_to_float(word & 0xFFF, r.t_min, r.t_max, TAU_BITS),
        temperature_c=temp,
        error=err,
    )
