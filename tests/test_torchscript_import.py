"""The ONNX conversion of the foreign TorchScript LSTM policy computes what the original computes."""

from __future__ import annotations

import numpy as np
import onnx
import torch

from gvhc.runtime.onnx_policy import OnnxPolicy, read_metadata
from gvhc.runtime.policy_config import METADATA_KEY


def test_onnx_matches_torchscript_over_300_steps(g1_onnx, torchscript_path):
    ts = torch.jit.load(str(torchscript_path))  # stateful: h and c live inside and update on every call
    ts.eval()
    policy = OnnxPolicy(g1_onnx)  # config from the ONNX metadata
    rng = np.random.default_rng(7)
    obs_seq = rng.normal(0.0, 0.6, size=(300, 47)).astype(np.float32)
    worst = 0.0
    with torch.no_grad():
        for obs in obs_seq:
            ref = ts(torch.from_numpy(obs)[None]).numpy()[0]
            got = policy.act(obs)
            worst = max(worst, float(np.abs(ref - got).max()))
    assert worst < 1e-5, f"max action difference {worst}"


def test_onnx_is_one_file_with_metadata(g1_onnx):
    model = onnx.load(str(g1_onnx), load_external_data=False)
    assert not any(t.data_location == onnx.TensorProto.EXTERNAL for t in model.graph.initializer)
    assert not list(g1_onnx.parent.glob("*.data"))
    meta = read_metadata(g1_onnx)
    assert METADATA_KEY in meta
    names = [i.name for i in model.graph.input]
    assert names == ["obs", "h_in", "c_in"]


def test_recurrent_state_is_carried_and_reset(g1_onnx):
    policy = OnnxPolicy(g1_onnx)
    obs = np.full(47, 0.3, dtype=np.float32)
    a1 = policy.act(obs)
    a2 = policy.act(obs)
    assert not np.allclose(a1, a2), "the LSTM state must change the second answer"
    policy.reset()
    np.testing.assert_allclose(policy.act(obs), a1, atol=1e-7)
