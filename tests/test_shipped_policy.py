"""The ONNX shipped for the demo is what the importer makes of the original TorchScript today."""

from __future__ import annotations

import numpy as np

from gvhc.runtime.onnx_policy import OnnxPolicy
from tests.conftest import ROOT


def test_shipped_onnx_equals_fresh_conversion(g1_onnx):
    shipped = OnnxPolicy(ROOT / "policies" / "unitree_rl_gym_g1.onnx")
    fresh = OnnxPolicy(g1_onnx)
    assert shipped.cfg.model_dump() == fresh.cfg.model_dump()
    rng = np.random.default_rng(0)
    for obs in rng.normal(0, 0.5, size=(50, 47)).astype(np.float32):
        np.testing.assert_array_equal(shipped.act(obs), fresh.act(obs))
