"""Scale-out: a run's reference (and terrain) in the forms mjlab's tracking task reads, for GPU training.

`gvhc export-mjlab RUN_DIR --out DIR` writes:
  DIR/motion.csv   one row per 50 Hz frame: base position (3), base quaternion xyzw (4), the 29 joints in
                   Unitree's order — the input of mjlab's own converter (`mjlab.scripts.csv_to_npz`);
  DIR/motion.npz   the reference itself (fps, joint_pos, joint_vel, body_pos_w, body_quat_w wxyz,
                   body_lin_vel_w, body_ang_vel_w), bodies in MuJoCo's order of the same mjlab 1.6.0 G1
                   MJCF, which is the order mjlab's npz uses;
  DIR/terrain.xml  the run's collision terrain (height field) as a stand-alone MJCF, when the run has one;
  DIR/README.md    the exact commands.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.offline.reference import Reference

README = """# Training this reference on mjlab (GPU)

Made by `gvhc export-mjlab`. Reference: {frames} frames at {fps:g} Hz ({seconds:.2f} s), sha256 {sha}.

mjlab (1.6.0) keeps motions in a Weights & Biases registry; its converter reads motion.csv (base xyz,
base quaternion xyzw, 29 joints in Unitree order), replays it through MuJoCo Warp and uploads the npz:

    MUJOCO_GL=egl uv run -m mjlab.scripts.csv_to_npz --input-file motion.csv \\
        --output-name {name} --input-fps {fps:g} --output-fps 50
    uv run train Mjlab-Tracking-Flat-Unitree-G1 --registry-name <your-org>/motions/{name} \\
        --env.scene.num-envs 4096

motion.npz is the same data in mjlab's npz layout (bodies in MuJoCo's order of the mjlab G1 MJCF), for a
task config whose motion command points at a local file instead of the registry.

Terrain: mjlab's tracking task trains on a flat plane. {terrain}

Deployment: mjlab's tracking ONNX has the inputs/outputs `gvhc export` writes (obs, time_step ->
actions, joint_pos, joint_vel, body_*), but its default actor also observes the anchor position and base
linear velocity, which the real G1 does not measure, and carries no gvhc_policy_config; train its
"without state estimation" observation set and describe it in a policy YAML for `gvhc run --policy-config`.
"""


def export_mjlab(run_dir: Path, out: Path, name: str | None = None, robot: str = "g1_29dof") -> Path:
    from gvhc.robot.config import load_robot_config

    run_dir, out = Path(run_dir), Path(out)
    src = run_dir / "reference.npz"
    ref = Reference.load(src)
    base = load_robot_config(robot).base_body
    if base not in ref.body_names:
        raise GvhcError(f"{src}: no {base} trajectory: the base pose is needed for motion.csv")
    out.mkdir(parents=True, exist_ok=True)
    root = ref.body_names.index(base)
    quat_xyzw = ref.body_quat_w[:, root][:, [1, 2, 3, 0]]
    rows = np.concatenate([ref.body_pos_w[:, root], quat_xyzw, ref.joint_pos], axis=1)
    np.savetxt(out / "motion.csv", rows, delimiter=",", fmt="%.9g")
    np.savez(out / "motion.npz", fps=np.array([ref.fps]), joint_pos=ref.joint_pos, joint_vel=ref.joint_vel,
             body_pos_w=ref.body_pos_w, body_quat_w=ref.body_quat_w, body_lin_vel_w=ref.body_lin_vel_w,
             body_ang_vel_w=ref.body_ang_vel_w)
    terrain_note = "This run has no reconstructed terrain (flat ground)."
    scene = run_dir / "scene_motion.xml"
    if scene.is_file():
        from gvhc.robot.scene_file import load_scene

        sf = load_scene(scene)
        for el in ("scene_motion.hfield", "scene_motion.stl"):
            if (run_dir / el).is_file():
                shutil.copy2(run_dir / el, out / el)
        (out / "terrain.xml").write_text(sf.terrain_xml.replace(str(run_dir.resolve()) + "/", ""))
        terrain_note = ("terrain.xml is the reconstructed terrain (its height field collides), in the "
                        "reference's world; add it to the task's scene to train on it.")
    from gvhc.offline.train.motion import file_sha256

    (out / "README.md").write_text(README.format(
        frames=len(ref.joint_pos), fps=ref.fps, seconds=(len(ref.joint_pos) - 1) / ref.fps, sha=file_sha256(src),
        name=name or run_dir.resolve().name, terrain=terrain_note))
    return out
