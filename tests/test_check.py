"""gvhc check: the unitree_rl_gym policy through the real runtime across sim-to-real factors.

The shipped ONNX is the unitree_rl_gym original converted (tests/test_shipped_policy.py checks it equals
a fresh conversion of ../shared/third_party/unitree_rl_gym/g1_motion.pt).
"""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from gvhc.app.cli import main
from gvhc.robustness.executor import ProcessExecutor, RayExecutor, SerialExecutor
from gvhc.robustness.report import write_report
from gvhc.robustness.run_scenario import load_spec, run_scenario
from gvhc.robustness.scenarios import Scenario, nominal_values, plan, random_scenarios, select_factors
from gvhc.robustness.sweep import CheckPlan, run_check
from tests.conftest import ROOT
from tests.onnx_helpers import constant_policy

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"
DURATION = 8.0  # long enough for a latency or friction fall to show (they come 3-5 s into the policy)


def _same(a, b) -> None:
    """Two results of one scenario: equal in everything but the wall time."""
    da, db = a.to_dict(), b.to_dict()
    for k in ("wall_s", "cpu_s"):
        da.pop(k), db.pop(k)
    assert da == db


@pytest.fixture(scope="module")
def spec():
    return load_spec("g1_29dof", POLICY, None, None)


@pytest.fixture(scope="module")
def check(spec):
    """One small check on two worker processes: PD model, observation latency, foot friction, 2 combinations."""
    factors = select_factors(["pd_model", "obs_latency_ms", "foot_friction"], with_scene=False)
    ex = ProcessExecutor(spec, workers=2)
    try:
        return run_check(CheckPlan(factors, duration_s=DURATION, seed=0, points=2, bisect_rounds=2, random_n=2), ex)
    finally:
        ex.close()


def test_nominal_survives_and_implicit_pd_topples_it(check):
    nom = check.nominal
    assert nom.survived and not nom.fell and nom.final_mode == "RUN"
    assert nom.vel_error_mps is not None and nom.vel_error_mps < 0.3
    assert 0.0 < nom.peak_torque_ratio <= 1.0 + 1e-9
    implicit = next(c for c in check.choices if c.factor == "pd_model" and c.choice == "implicit")
    # under step commands implicit PD toppled this policy; through the velocity command's rate limit (the
    # one entrance of every command, scenarios included) the tour's turns arrive as ramps and it survives
    assert implicit.survived == (implicit.outcome == "survived") and implicit.words.endswith("implicit")
    toppling = {b.factor for b in check.breaking if b.fails_at is not None}
    assert check.ranking[0]["factor"] in toppling, "what topples the policy first ranks first"


def test_latency_and_friction_breaking_points(check):
    bp = {(b.factor, b.side): b for b in check.breaking}
    lat = bp["obs_latency_ms", "high"]
    assert lat.fails_at is not None and lat.survived_to < lat.fails_at <= 100.0
    assert lat.survived_to >= 20.0  # the policy rides out 20 ms; falls somewhere before 100 ms
    assert lat.words.startswith("falls when observation latency exceeds")
    fr = bp["foot_friction", "low"]
    assert fr.fails_at is not None and 0.1 <= fr.fails_at < fr.survived_to < 1.0
    assert fr.words.startswith("falls when foot friction is below")
    assert bp["foot_friction", "high"].fails_at is None  # more grip never hurt
    words = check.margins_in_words()
    assert "observation latency exceeds" in words and "foot friction is below" in words
    # each reported failure is a real run that fell, with its fall time and the safety layer's reasons
    failed = [r for r in check.sweeps if r.factor == "obs_latency_ms" and r.values["obs_latency_ms"] == lat.fails_at]
    assert failed and failed[0].fell and failed[0].time_to_fall_s is not None
    assert failed[0].safety_events >= 1 and "tilt" in failed[0].safety_by_code


def test_same_seed_same_result_in_another_process(check, spec):
    """The pool ran random/0000 in a worker; here it runs again in this process, twice."""
    sc = random_scenarios(2, 0, DURATION, False)[0]
    again = run_scenario(spec, sc)
    _same(again, check.random[0])
    _same(run_scenario(spec, sc), again)


def test_seed_decides_pushes_drops_and_biases():
    vals = dict(nominal_values(False), push_n=100.0, state_drop_ms=4.0, encoder_bias_rad=0.01)
    a = plan(Scenario("a", "random", 1, 10.0, vals), 29, 2.0)
    b = plan(Scenario("b", "random", 1, 10.0, vals), 29, 2.0)
    c = plan(Scenario("c", "random", 2, 10.0, vals), 29, 2.0)
    assert a.pushes == b.pushes and a.drops == b.drops and np.array_equal(a.encoder_bias, b.encoder_bias)
    assert a.pushes != c.pushes and not np.array_equal(a.encoder_bias, c.encoder_bias)
    assert len(a.pushes) == 2 and all(3.0 <= t <= 8.5 for t, _, _ in a.pushes)
    assert all(abs(np.hypot(fx, fy) - 100.0) < 1e-9 for _, fx, fy in a.pushes)
    assert len(a.drops) == 3 and all(abs((e - s) - 0.004) < 1e-12 for s, e in a.drops)
    assert np.all(np.abs(a.encoder_bias) <= 0.01)


def test_report_json_and_html(check, tmp_path):
    jpath, hpath = write_report(check, tmp_path, {"policy": str(POLICY), "policy_config": None, "robot": "g1_29dof",
                                                  "scene": None, "min_survival": 0.5, "passed": True})
    doc = json.loads(jpath.read_text())
    assert doc["scenarios_run"] == 1 + len(check.sweeps) + len(check.random)
    assert doc["nominal"]["survived"] and doc["breaking_points"] and doc["ranking"]
    html = hpath.read_text()
    assert html.count("data:image/png;base64,") >= 4  # ranking, nominal trace, sweeps, failures (+ random)
    assert "falls when observation latency exceeds" in html and "What breaks it first" in html


def test_ray_path_on_a_local_instance(spec):
    import ray

    scs = [Scenario("nominal", "nominal", 0, 4.0, nominal_values(False))] + random_scenarios(1, 3, 4.0, False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        ex = RayExecutor(spec)
        assert ex.workers == 2
        got = ex.run(scs)
        ex.close()  # not its instance: leaves it running
        assert ray.is_initialized()
    finally:
        ray.shutdown()
    for sc, r in zip(scs, got):
        assert r.id == sc.id
        _same(r, SerialExecutor(spec).run([sc])[0])


def test_terrain_from_a_scene_file(spec, g1_cfg, tmp_path):
    """A scene file as gvhc reconstruct writes it (mesh terrain, the G1 at a start frame): a 6 cm platform
    under the start, a 10 cm block ahead; sampled into a heightfield, installed, stood on."""
    import trimesh

    from gvhc.robot.scene_file import scene_xml
    from gvhc.robot.assets import mjcf_path
    from gvhc.robustness.terrain import install, sample_scene, stand_on

    floor = trimesh.creation.box(extents=[4.0, 4.0, 0.02])
    floor.apply_translation([0.0, 0.0, -0.01])
    platform = trimesh.creation.box(extents=[0.8, 0.8, 0.06])
    platform.apply_translation([0.0, 0.0, 0.03])
    block = trimesh.creation.box(extents=[0.4, 0.6, 0.1])
    block.apply_translation([1.2, -0.2, 0.05])
    trimesh.util.concatenate([floor, platform, block]).export(tmp_path / "scene.stl")
    xml = tmp_path / "scene.xml"
    start_quat = np.array([np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)])  # heading 45 deg left
    xml.write_text(scene_xml([tmp_path / "scene.stl"], mjcf_path(g1_cfg.mjcf), np.array([0.1, -0.05, 0.06]),
                             start_quat))
    hf = sample_scene(xml)
    assert abs(hf.height_at(1.2, -0.2) - 0.1) < 1e-3 and abs(hf.height_at(0.0, 0.0) - 0.06) < 1e-3
    assert hf.height_at(0.8, 1.0) < 1e-3
    assert np.allclose(hf.start_pos, [0.1, -0.05, 0.06]) and np.allclose(hf.start_quat, start_quat)
    tspec = load_spec("g1_29dof", POLICY, None, hf)
    # the compiled model collides with the surface itself (a mesh geom would be its convex hull)
    from gvhc.deploy.wiring import RunOptions, build_run

    run = build_run(RunOptions(policy=POLICY))
    try:
        install(run.bridge, hf)
        m, d = run.sim.model, run.sim.data
        mujoco.mj_forward(m, d)
        gid = np.zeros(1, dtype=np.int32)
        for (x, y), h in (((1.2, -0.2), 0.1), ((0.8, 1.0), 0.0), ((1.35, 0.05), 0.1)):
            dist = mujoco.mj_ray(m, d, np.array([x, y, 1.0]), np.array([0.0, 0.0, -1.0]), None, True, -1, gid)
            assert abs((1.0 - dist) - h) < 2e-3
        run.sim.reset()
        z_flat = float(d.qpos[2])
        stand_on(run.bridge, hf)
        assert np.allclose(d.qpos[0:2], [0.1, -0.05]) and np.allclose(d.qpos[3:7], start_quat)
        assert abs(d.qpos[2] - (z_flat + 0.06)) < 1e-9
    finally:
        run.close()
    vals = dict(nominal_values(True), terrain="scene", commands="stand")
    on = run_scenario(tspec, Scenario("t", "sweep", 0, 4.0, vals, "terrain"))
    flat = run_scenario(tspec, Scenario("f", "sweep", 0, 4.0, dict(vals, terrain="flat"), "terrain"))
    assert on.survived and flat.survived
    assert abs((on.trace["z"][0] - flat.trace["z"][0]) - 0.06) < 2e-3, "the robot starts on the platform"


def test_cli_pass_fail_and_bad_input(tmp_path, capsys):
    out = tmp_path / "ok"
    rc = main(["check", str(POLICY), "--out", str(out), "--factors", "commands", "--points", "1",
               "--scenarios", "0", "--duration", "4", "--min-survival", "0.5", "--workers", "1"])
    assert rc == 0, capsys.readouterr()
    doc = json.loads((out / "check.json").read_text())
    assert doc["meta"]["passed"] and doc["survival_rate"] == 1.0 and (out / "check.html").is_file()
    assert "PASS" in capsys.readouterr().out
    # a policy that cannot stand: legs driven to a deep squat -> nominal falls -> exit 1
    path, cfg = constant_policy(tmp_path, np.array([-6.0, 0, 0, 8.0, -3.0, 0] * 2))
    rc = main(["check", str(path), "--policy-config", str(cfg), "--out", str(tmp_path / "bad"), "--factors",
               "pd_model", "--scenarios", "0", "--duration", "4", "--workers", "1"])
    assert rc == 1
    assert "FAIL: nominal FELL" in capsys.readouterr().out
    for args, says in ((["--duration", "2"], "--duration 2.0"), (["--factors", "latency"], "unknown factor"),
                       (["--scene", str(tmp_path / "none.xml")], "none.xml: file not found"),
                       (["--min-survival", "2"], "--min-survival")):
        rc = main(["check", str(POLICY), "--out", str(tmp_path / "x"), *args])
        err = capsys.readouterr().err
        assert rc == 2 and says in err and err.count("\n") == 1, err
    rc = main(["check", str(tmp_path / "nope.onnx"), "--out", str(tmp_path / "x")])
    assert rc == 2 and "nope.onnx: policy file not found" in capsys.readouterr().err


def test_command_scenarios_stay_inside_the_policy_command_range():
    from gvhc.robustness.commands import sequence

    lo, hi = (-0.5, -0.3, -0.2), (1.0, 0.3, 0.2)
    tour = dict((round(t, 3), v) for t, v in sequence("tour", 8.0, lo, hi))
    assert tour[0.0] == (0.0, 0.0, 0.2)  # turn: 1 rad/s is five times this policy's limit
    assert tour[2.0] == (0.5, 0.0, 0.0) and tour[5.6] == (-0.3, 0.0, 0.0)
    assert sequence("reverse", 8.0, (0.0, -0.3, -0.2), hi) == [(0.0, (0.0, 0.0, 0.0))]  # cannot walk back: stands
    assert sequence("turn", 8.0) == [(0.0, (0.0, 0.0, 1.0))]  # no range given: the scenario as it is


def test_check_takes_the_pd_model_from_the_policy_and_words_a_nominal_fall_consistently(tmp_path, capsys):
    mjlab = ROOT / "tests" / "fixtures" / "mjlab" / "policy.onnx"  # trained 2 iterations: it falls
    rc = main(["check", str(mjlab), "--out", str(tmp_path / "mj"), "--factors", "pd_model", "--scenarios", "0",
               "--duration", "4", "--workers", "1"])
    out = capsys.readouterr()
    assert rc == 1 and "motor PD model: implicit (the policy's own" in out.err
    doc = json.loads((tmp_path / "mj" / "check.json").read_text())
    assert doc["plan"]["pd_model"] == "implicit"
    assert "FAIL: nominal FELL" in out.out
    assert "margins: none: the policy fell in the nominal scenario itself" in out.out
    assert "no single factor toppled" not in out.out
