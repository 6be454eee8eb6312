"""The G1 wireless remote: the 40 ``wireless_remote`` bytes of LowState_ <-> ``RemoteState``.

Layout (little endian, Unitree's ``xRockerBtnDataStruct``):
[0:2] head; [2:4] u16 button bits: 0 R1, 1 L1, 2 Start, 3 Select, 4 R2, 5 L2, 6 F1, 7 F2, 8 A, 9 B,
10 X, 11 Y, 12 Up, 13 Right, 14 Down, 15 Left; [4:8] lx f32; [8:12] rx; [12:16] ry; [16:20] L2 analog;
[20:24] ly; [24:40] idle.

An all-zero packet is what the robot reports with no joystick connected; Unitree's examples treat
all-zero for more than 3 s as a lost joystick (``RemoteEdges.lost``). A connected remote at rest can
also read all-zero for a moment, hence the delay.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields

from gvhc.runtime.errors import BridgeError
from gvhc.runtime.records import REMOTE_BYTES

# bit order of the u16 button word, bit 0 first
BUTTONS: tuple[str, ...] = ("R1", "L1", "Start", "Select", "R2", "L2", "F1", "F2",
                            "A", "B", "X", "Y", "Up", "Right", "Down", "Left")  # fmt: skip
LOST_AFTER_S = 3.0

_LAYOUT = struct.Struct("<2sH5f16s")  # head, buttons, lx, rx, ry, L2 analog, ly, idle
assert _LAYOUT.size == REMOTE_BYTES
_ZERO = bytes(REMOTE_BYTES)


@dataclass(frozen=True, slots=True)
class RemoteState:
    """One reading of the remote. Buttons: True = held. Sticks in [-1, 1] (as sent, float32 values);
    l2_analog is the L2 trigger's travel. head/idle carry the bytes not decoded, so that
    ``encode_remote(decode_remote(b)) == b``."""

    R1: bool = False
    L1: bool = False
    Start: bool = False
    Select: bool = False
    R2: bool = False
    L2: bool = False
    F1: bool = False
    F2: bool = False
    A: bool = False
    B: bool = False
    X: bool = False
    Y: bool = False
    Up: bool = False
    Right: bool = False
    Down: bool = False
    Left: bool = False
    lx: float = 0.0
    rx: float = 0.0
    ry: float = 0.0
    ly: float = 0.0
    l2_analog: float = 0.0
    head: bytes = b"\x00\x00"
    idle: bytes = bytes(16)

    @property
    def buttons(self) -> int:
        """The u16 button word."""
        v = 0
        for i, name in enumerate(BUTTONS):
            if getattr(self, name):
                v |= 1 << i
        return v

    def held(self) -> frozenset[str]:
        """Names of the buttons held."""
        return frozenset(name for name in BUTTONS if getattr(self, name))


assert tuple(f.name for f in fields(RemoteState))[: len(BUTTONS)] == BUTTONS


def is_zero(b: bytes | bytearray | memoryview) -> bool:
    """True for an all-zero packet (no joystick, or one at rest with nothing pressed)."""
    return bytes(b) == _ZERO


def decode_remote(b: bytes | bytearray | memoryview) -> RemoteState:
    if len(b) != REMOTE_BYTES:
        raise BridgeError(f"wireless_remote must be {REMOTE_BYTES} bytes, got {len(b)}")
    head, btn, lx, rx, ry, l2a, ly, idle = _LAYOUT.unpack(bytes(b))
    bits = [bool(btn >> i & 1) for i in range(16)]
    return RemoteState(*bits, lx=lx, rx=rx, ry=ry, ly=ly, l2_analog=l2a, head=head, idle=idle)


def encode_remote(r: RemoteState) -> bytes:
    if len(r.head) != 2 or len(r.idle) != 16:
        raise BridgeError(f"RemoteState.head must be 2 bytes and idle 16, got {len(r.head)} and {len(r.idle)}")
    try:
        return _LAYOUT.pack(r.head, r.buttons, r.lx, r.rx, r.ry, r.l2_analog, r.ly, r.idle)
    except OverflowError as e:
        raise BridgeError(f"RemoteState stick value does not fit float32: {e}") from None


class RemoteEdges:
    """Button presses between successive readings, and joystick loss.

    ``update(b, t)`` takes the 40 bytes (or a decoded RemoteState) and the time [s] and returns the
    names of the buttons that went from released to held since the previous update. The first update
    reports no presses: a button already held when the runtime starts is not a press.
    ``lost`` is True once the packets have been all-zero for more than ``lost_after_s``, and until the
    first non-zero packet (no joystick seen yet is no joystick).
    """

    def __init__(self, lost_after_s: float = LOST_AFTER_S) -> None:
        self.lost_after_s = float(lost_after_s)
        self._prev: int | None = None
        self._zero_since: float | None = None
        self._lost = self._never_seen = True
        self.state: RemoteState | None = None
        self.pressed: frozenset[str] = frozenset()

    def update(self, b: bytes | bytearray | memoryview | RemoteState, t: float) -> frozenset[str]:
        if isinstance(b, RemoteState):
            r = b
            zero = encode_remote(r) == _ZERO
        else:
            r = decode_remote(b)
            zero = is_zero(b)
        if zero:
            if self._zero_since is None:
                self._zero_since = t
            self._lost = self._never_seen or t - self._zero_since > self.lost_after_s
        else:
            self._zero_since = None
            self._lost = self._never_seen = False
        now = r.buttons
        rising = 0 if self._prev is None else now & ~self._prev
        self._prev = now
        self.state = r
        self.pressed = frozenset(name for i, name in enumerate(BUTTONS) if rising >> i & 1)
        return self.pressed

    @property
    def lost(self) -> bool:
        return self._lost

    def held(self, name: str) -> bool:
        """Whether button ``name`` is held in the latest reading."""
        if name not in BUTTONS:
            raise KeyError(f"unknown remote button {name!r}; known: {', '.join(BUTTONS)}")
        return self.state is not None and bool(getattr(self.state, name))
