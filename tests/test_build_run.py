"""The composition root: a run built in a test is the run `gvhc run` builds, and what a test adds goes in
through the seams (the finished Runtime is never patched)."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

from gvhc.app.cli import main
from gvhc.deploy.wiring import Parts, RunOptions, build_run, resolved
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.log_reader import read_log
from gvhc.runtime.records import Mode
from tests.onnx_helpers import constant_policy


def _trained_implicit(tmp_path):
    """A policy whose ONNX says it was trained with the implicit PD (as `gvhc export` writes it)."""
    path, cfg = constant_policy(tmp_path, np.zeros(12))
    model = onnx.load(str(path))
    onnx.helper.set_model_props(model, {"pd_model": "implicit"})
    onnx.save(model, str(path))
    return path, cfg


def test_defaults_that_depend_on_the_rest_live_in_the_options(tmp_path):
    path, cfg = _trained_implicit(tmp_path)
    with_policy = resolved(RunOptions(policy=path, policy_config=cfg, status=False))
    assert with_policy.pd_model == "implicit" and with_policy.schedule == "stand@0,run@2"
    bare = resolved(RunOptions(status=False))
    assert bare.pd_model == "explicit" and bare.schedule == "stand@0"
    assert resolved(RunOptions(policy=path, pd_model="explicit")).pd_model == "explicit"  # asked for: kept


def test_a_test_builds_the_run_the_cli_builds(tmp_path):
    path, cfg = _trained_implicit(tmp_path)
    run = build_run(RunOptions(policy=path, policy_config=cfg, duration_s=1.0, status=False))
    try:
        assert run.sim.opts.pd_model == "implicit"
    finally:
        run.close()
    log = tmp_path / "cli.mcap"
    assert main(["run", "--policy", str(path), "--policy-config", str(cfg), "--lockstep", "--duration", "0.2",
                 "--no-status", "--log", str(log)]) == 0
    options = json.loads(read_log(log).metadata["run_options"])
    assert options["pd_model"] == "implicit" and options["schedule"] == "stand@0,run@2"


def test_the_seams(tmp_path):
    seen: dict = {}

    class Probe:
        """Operator and tick log at once: what the loop handed it."""

        def __init__(self, parts: Parts) -> None:
            seen["parts"] = parts
            self.polls = 0
            self.ticks = 0

        def poll(self, t, machine, state=None) -> None:
            self.polls += 1

        def append(self, state, cmd, mode, **kw) -> None:
            self.ticks += 1

        def event(self, t, kind, data) -> None:
            pass

    class Counting:
        """The bridge contract around the simulator, counting writes."""

        def __init__(self, inner) -> None:
            self.inner, self.writes = inner, 0

        clock = property(lambda self: self.inner.clock)

        def read(self):
            return self.inner.read()

        def write(self, cmd) -> None:
            self.writes += 1
            self.inner.write(cmd)

        def ground_truth(self):
            return self.inner.ground_truth()

        def close(self) -> None:
            self.inner.close()

    made: dict = {}

    def probe(parts: Parts) -> Probe:
        made.setdefault("probe", Probe(parts))
        return made["probe"]

    def wrap(parts: Parts) -> Counting:
        made["bridge"] = Counting(parts.bridge)
        return made["bridge"]

    run = build_run(RunOptions(schedule="stand@0", status=False), wrap_bridge=wrap, operators=(probe,), log=probe)
    try:
        run.runtime.run(0.1)
    finally:
        run.close()
    p, b = made["probe"], made["bridge"]
    assert p.polls == p.ticks == b.writes == 50
    assert seen["parts"].bridge is run.bridge and run.runtime.bridge is b
    assert run.runtime.machine.mode == Mode.STAND
    with pytest.raises(ConfigError, match="log seam and --log"):
        build_run(RunOptions(log=tmp_path / "x.mcap", status=False), log=p)
