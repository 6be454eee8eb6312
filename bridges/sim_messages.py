"""GVHC's own side-channel message: the simulator's ground truth, for evaluation of dry runs only.

(No ``from __future__ import annotations``: cyclonedds resolves the field annotations at run time.)
"""

from dataclasses import dataclass

import cyclonedds.idl as idl
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as types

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
