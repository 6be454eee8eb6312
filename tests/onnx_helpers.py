"""Small real ONNX policies for tests, with the walking policy's config minus its recurrent tensors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import yaml
from onnx import TensorProto, helper

from tests.conftest import POLICY_YAML


def constant_policy(tmp_path: Path, action: np.ndarray, n_obs: int = 47) -> tuple[Path, Path]:
    """(onnx, yaml): a policy taking (1, n_obs) that always outputs `action` (12,)."""
    x = helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, n_obs])
    y = helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, 12])
    zero = helper.make_tensor("zero", TensorProto.FLOAT, [n_obs, 12], [0.0] * (n_obs * 12))
    bias = helper.make_tensor("bias", TensorProto.FLOAT, [1, 12], np.asarray(action, np.float32).tolist())
    nodes = [helper.make_node("MatMul", ["obs", "zero"], ["z"]), helper.make_node("Add", ["z", "bias"], ["actions"])]
    model = helper.make_model(helper.make_graph(nodes, "const", [x], [y], [zero, bias]),
                              opset_imports=[helper.make_opsetid("", 17)])
    path = tmp_path / f"const{n_obs}.onnx"
    onnx.save(model, str(path))
    cfg = yaml.safe_load(POLICY_YAML.read_text())
    cfg["onnx"]["recurrent"] = []
    cfg_path = tmp_path / f"const{n_obs}.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    return path, cfg_path
