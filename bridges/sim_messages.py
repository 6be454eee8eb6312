"""GVHC's own side-channel message: the simulator's ground truth, for evaluation of dry runs only.

``ground_truth_to_cdr`` / ``ground_truth_from_cdr`` are the bytes path the virtual G1 and the G1 bridge use
(one ``struct`` call instead of cyclonedds' generic serialiser, ~20 us each way here); the bytes are
the ones ``GroundTruth_.serialize()`` gives (the tests hold them to it).

(No ``from __future__ import annotations``: cyclonedds resolves the field annotations at run time.)
"""

import struct
from dataclasses import dataclass

import cyclonedds.idl as idl
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as types
import numpy as np

from gvhc.runtime.errors import BridgeError
from gvhc.runtime.records import BasePose

TOPIC_GROUND_TRUTH = "gvhc/sim/ground_truth"
KEY_REMOTE = "gvhc/sim/remote"  # Zenoh key: 40 remote bytes the virtual G1 reports as its wireless remote


@dataclass
@annotate.final
@annotate.autoid("sequential")
class GroundTruth_(idl.IdlStruct, typename="gvhc.sim.GroundTruth_"):
    tick: types.uint32
    pos_w: types.array[types.float64, 3]
    quat_wxyz: types.array[types.float64, 4]
    lin_vel_b: types.array[types.float64, 3]


# XCDR1 little endian: header, tick, 4 bytes of padding (XCDR1 aligns a float64 to 8), 10 float64
_GT_CDR = struct.Struct("<4sI4x10d")
_CDR_LE_HEADER = b"\x00\x01\x00\x00"


def ground_truth_to_cdr(tick: int, gt: BasePose) -> bytes:
    """The GroundTruth_ CDR sample (92 bytes) of a base pose; tick: uint32."""
    return _GT_CDR.pack(_CDR_LE_HEADER, tick, *gt.pos_w.tolist(), *gt.quat_wxyz.tolist(), *gt.lin_vel_b.tolist())


def ground_truth_from_cdr(data: bytes | bytearray | memoryview) -> tuple[int, BasePose]:
    """A received GroundTruth_ sample -> (tick, a new BasePose). Another CDR encoding than XCDR1 little
    endian goes through cyclonedds' generic reader; a sample that does not decode raises BridgeError."""
    if len(data) >= _GT_CDR.size and data[0] == 0 and data[1] == 1:
        v = _GT_CDR.unpack_from(data)
        tick, pos, quat, vel = v[1], v[2:5], v[5:9], v[9:12]
    else:
        try:
            m = GroundTruth_.deserialize(bytes(data))
        except Exception as e:  # a truncated or foreign sample: struct.error, IndexError, ...
            raise BridgeError(f"GroundTruth_ sample of {len(data)} bytes does not decode: {e}") from None
        tick, pos, quat, vel = m.tick, m.pos_w, m.quat_wxyz, m.lin_vel_b
    return tick, BasePose(np.array(pos), np.array(quat), np.array(vel))
