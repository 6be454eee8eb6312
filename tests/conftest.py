"""Shared fixtures. Tests may read ../shared (the product must not)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
THIRD_PARTY = SHARED / "third_party" / "unitree_rl_gym"
POLICY_YAML = ROOT / "configs" / "policies" / "unitree_rl_gym_g1.yaml"

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def torchscript_path() -> Path:
    p = THIRD_PARTY / "g1_motion.pt"
    if not p.is_file():
        pytest.fail(f"{p} is missing: tests need ../shared beside the checkout")
    return p


@pytest.fixture(scope="session")
def g1_onnx(tmp_path_factory: pytest.TempPathFactory, torchscript_path: Path) -> Path:
    """The unitree_rl_gym policy converted by the project's own importer."""
    from gvhc.runtime.policy_config import load_policy_config
    from gvhc.offline.torchscript_import import import_torchscript

    out = tmp_path_factory.mktemp("policy") / "unitree_rl_gym_g1.onnx"
    return import_torchscript(torchscript_path, out, load_policy_config(POLICY_YAML))


@pytest.fixture(scope="session")
def g1_cfg():
    from gvhc.robot.config import load_robot_config

    return load_robot_config("g1_29dof")


@pytest.fixture(scope="session")
def small_bench(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic benchmark (24 frames, 320x240): the offline tests' shared input."""
    from gvhc.offline.synthetic.render import SynthOptions, synthesize

    out = tmp_path_factory.mktemp("bench")
    return synthesize(SynthOptions(frames=24, width=320, height=240, seed=2), out, progress=lambda m: None)



@pytest.fixture(scope="session")
def sdk_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Unitree's Python SDK from the package registry, in a folder of its own (``--no-deps``: it runs on the
    cyclonedds and numpy already here); put it on PYTHONPATH of a process that imports nothing of gvhc."""
    from tests.wire_helpers import install_sdk

    target = tmp_path_factory.mktemp("unitree_sdk")
    install_sdk(target)
    return target
