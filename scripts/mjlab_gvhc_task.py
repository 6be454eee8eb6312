"""The GVHC tracking task on top of mjlab 1.6.0's own G1 task: the run's height field as mjlab's terrain, and
the CPU environment's domain randomisation. Runs in the mjlab venv (scripts/mjlab_train.py --task); reads
the task file the project writes (offline/train/mjlab_task.py: task.json + hfield_<i>.npy).

Terrain. mjlab builds its terrain as an entity (mjlab/terrains/terrain_entity.py TerrainEntity): a plane, or a
TerrainGenerator grid of sub-terrains whose SubTerrainCfg.function adds geoms to the "terrain" body of the
MjSpec (mjlab/terrains/terrain_generator.py). RunHeightFieldsCfg is such a sub-terrain: the run's height
fields at their world poses over a plane at z 0 (the CPU environment's floor), in a 1 x 1 grid; its spawn
origin is chosen so the generator's placement leaves everything where the scene file has it. All envs share
the one terrain and get their origin at the world origin: mjlab adds env_origins to the reference
(tracking/mdp/commands.py MotionCommand.body_pos_w), and the reference is in the height field's world, so
every env tracks its reference over the ground under it. MuJoCo Warp simulates each env as its own world
(nworld), so robots at one origin never touch each other; only mjlab's viewer draws them on top of each other.

Randomisation (offline/train/config.py RandomizationConfig -> mjlab):
  friction          -> events foot_friction (dr.geom_friction, startup, abs, shared by the 14 foot geoms):
                       mjlab's G1 feet have contact priority 1, so their coefficient decides every ground
                       contact, as the CPU floor's does there
  added_mass_kg     -> events added_mass (dr.body_mass, startup, add, torso_link)
  push_interval_s,  -> events push_robot (push_by_setting_velocity, interval): root x, y velocity +- v only
  push_velocity_m_s    (mjlab's default also kicks z and the three angular rates)
  action_delay_prob -> every G1 actuator's command delay (ActuatorCfg.delay_*): a lag of 0..decimation
                       physics steps (0..one policy step), uniform, drawn at each episode's first step and
                       held; the CPU env delays a share p of the episodes by exactly one policy step. Same
                       bound; mean lag equal for p = 0.5; the distribution is mjlab's, not the CPU's
  noise_*           -> the actor's observation noise (UniformNoiseCfg) of base_ang_vel, joint_pos, joint_vel,
                       motion_anchor_ori_b
  start_pos_m, start_yaw_rad, start_joint_rad
                    -> the motion command's pose_range (x, y, yaw), joint_position_range; no velocity_range
                       (the CPU env starts at the reference's velocity)
mjlab's own base_com (torso COM offset) and encoder_bias terms have no CPU counterpart; they stay.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np

from mjlab.envs import ManagerBasedRlEnvCfg
from mjlab.envs.mdp import dr
from mjlab.envs.mdp.events import push_by_setting_velocity
from mjlab.managers.event_manager import EventTermCfg
from mjlab.managers.scene_entity_config import SceneEntityCfg
from mjlab.terrains import TerrainEntityCfg
from mjlab.terrains.terrain_generator import SubTerrainCfg, TerrainGeneratorCfg, TerrainGeometry, TerrainOutput
from mjlab.utils.noise import UniformNoiseCfg

# mjlab's rough-terrain G1 settings (tasks/velocity/velocity_env_cfg.py and config/g1/env_cfgs.py): a height
# field contact goes through the convex collider, with more contacts and constraint rows per world than a
# plane (the tracking task's njmax 250 overflowed on a 0.02 m grid with 8 envs)
HFIELD_NCONMAX = 70
HFIELD_NJMAX = 1500
HFIELD_CCD_ITERATIONS = 500
NOISE_TERMS = {"base_ang_vel": "noise_ang_vel", "joint_pos": "noise_joint_pos", "joint_vel": "noise_joint_vel",
               "motion_anchor_ori_b": "noise_anchor_ori"}


class TaskFileError(ValueError):
    """task.json is malformed or its height field files are missing."""


@dataclass
class RunHeightFieldsCfg(SubTerrainCfg):
    """The run's height fields (task.json's terrain.hfields) at their world poses, over a plane at z 0."""

    task_dir: str = ""
    hfields: tuple[dict, ...] = ()

    def function(self, difficulty: float, spec: mujoco.MjSpec, rng: np.random.Generator) -> TerrainOutput:
        body = spec.body("terrain")
        # TerrainGenerator puts a 1 x 1 grid's sub-terrain corner at -size / 2 and adds that to every geom and
        # to the spawn origin: shifting by +size / 2 here leaves the geoms at their world poses, the origin at 0
        shift = np.array([0.5 * self.size[0], 0.5 * self.size[1], 0.0])
        # named "terrain": mjlab's plane material (geom_names_expr "terrain$") draws it as it draws its plane
        plane = body.add_geom(name="terrain", type=mujoco.mjtGeom.mjGEOM_PLANE, size=(0.0, 0.0, 0.01), pos=shift)
        geoms = [TerrainGeometry(geom=plane)]
        for i, h in enumerate(self.hfields):
            elev = load_elevation(Path(self.task_dir), h)
            field = spec.add_hfield(name=f"run_hfield_{i}", size=[float(x) for x in h["size"]], nrow=int(h["nrow"]),
                                    ncol=int(h["ncol"]), userdata=elev.ravel().tolist())
            # contact priority 0, as mjlab's plane (the scene file's 1 is for our simulator's floor friction):
            # the G1's feet (priority 1) then decide the contact's friction, which foot_friction randomises
            geom = body.add_geom(name=f"run_hfield_{i}", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=field.name,
                                 pos=np.asarray(h["pos"], dtype=float) + shift, quat=[float(x) for x in h["quat"]],
                                 rgba=(0.55, 0.55, 0.5, 1.0))
            geoms.append(TerrainGeometry(geom=geom, hfield=field))
        return TerrainOutput(origin=shift.copy(), geometries=geoms)


def load_task(path: Path) -> dict:
    try:
        task = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise TaskFileError(f"{path}: cannot read the task file ({e})") from None
    for key in ("terrain", "randomization"):
        if key not in task:
            raise TaskFileError(f"{path}: no {key!r} (written by offline/train/mjlab_task.py write_task)")
    return task


def load_elevation(task_dir: Path, h: dict) -> np.ndarray:
    f = task_dir / h["data_file"]
    if not f.is_file():
        raise TaskFileError(f"{f}: the height field {h.get('name')!r} of task.json is missing")
    elev = np.load(f).astype(np.float32)
    if elev.shape != (int(h["nrow"]), int(h["ncol"])):
        raise TaskFileError(f"{f}: shape {elev.shape}, task.json says {(h['nrow'], h['ncol'])}")
    return elev


def apply_terrain(cfg: ManagerBasedRlEnvCfg, terrain: dict | None, task_dir: Path) -> str:
    """The run's height fields as cfg's terrain (None: mjlab's plane, left as it is); returns the terrain line."""
    if not terrain or not terrain.get("hfields"):
        return "plane"
    sub = RunHeightFieldsCfg(task_dir=str(task_dir), hfields=tuple(terrain["hfields"]))
    gen = TerrainGeneratorCfg(size=(1.0, 1.0), num_rows=1, num_cols=1, seed=0, curriculum=False,
                              color_scheme="none", sub_terrains={"run": sub})
    cfg.scene.terrain = TerrainEntityCfg(terrain_type="generator", terrain_generator=gen)
    cfg.sim.nconmax = max(cfg.sim.nconmax or 0, HFIELD_NCONMAX)
    cfg.sim.njmax = max(cfg.sim.njmax or 0, HFIELD_NJMAX)
    cfg.sim.mujoco.ccd_iterations = max(cfg.sim.mujoco.ccd_iterations, HFIELD_CCD_ITERATIONS)
    return f"height field ({len(terrain['hfields'])}) from {terrain.get('scene')}"


def apply_randomization(cfg: ManagerBasedRlEnvCfg, r: dict) -> None:
    """The CPU environment's randomisation onto mjlab's terms (see the module's docstring)."""
    ev = cfg.events
    ev["foot_friction"].params["ranges"] = (float(r["friction"][0]), float(r["friction"][1]))
    ev["added_mass"] = EventTermCfg(mode="startup", func=dr.body_mass, params={
        "asset_cfg": SceneEntityCfg("robot", body_names=("torso_link",)), "operation": "add",
        "ranges": (float(r["added_mass_kg"][0]), float(r["added_mass_kg"][1]))})
    v = float(r["push_velocity_m_s"])
    if v > 0:
        ev["push_robot"] = EventTermCfg(func=push_by_setting_velocity, mode="interval",
                                        interval_range_s=(float(r["push_interval_s"][0]), float(r["push_interval_s"][1])),
                                        params={"velocity_range": {"x": (-v, v), "y": (-v, v)}})
    else:
        ev.pop("push_robot", None)
    terms = cfg.observations["actor"].terms
    for term, key in NOISE_TERMS.items():
        a = float(r[key])
        terms[term].noise = UniformNoiseCfg(n_min=-a, n_max=a) if a > 0 else None
    motion = cfg.commands["motion"]
    p, y, j = float(r["start_pos_m"]), float(r["start_yaw_rad"]), float(r["start_joint_rad"])
    motion.pose_range = {"x": (-p, p), "y": (-p, p), "yaw": (-y, y)}
    motion.velocity_range = {}
    motion.joint_position_range = (-j, j)
    robot = cfg.scene.entities["robot"]
    if float(r["action_delay_prob"]) > 0 and robot.articulation is not None:
        # one lag per env drawn at its episode's first physics step (update_period longer than any episode)
        period = int(10 * cfg.episode_length_s / (cfg.sim.mujoco.timestep)) + 1
        acts = tuple(replace(a, delay_min_lag=0, delay_max_lag=cfg.decimation, delay_update_period=period,
                             delay_per_env_phase=False, delay_hold_prob=0.0) for a in robot.articulation.actuators)
        robot.articulation = replace(robot.articulation, actuators=acts)


def apply_task(cfg: ManagerBasedRlEnvCfg, task_file: Path) -> str:
    """Both, from OUT/task.json; returns the terrain's name for the progress output."""
    task = load_task(task_file)
    line = apply_terrain(cfg, task["terrain"], Path(task_file).parent)
    apply_randomization(cfg, task["randomization"])
    return line


def describe_env(env) -> dict:
    """What mjlab compiled and registered: the terrain's height fields (from the compiled MjModel), the env
    origins, every event term with its parameters, the actuator delay, the start-state ranges, the actor's
    noise, and the values the startup randomisation drew (foot friction, torso mass change per env)."""
    m = env.sim.mj_model
    hf = []
    for g in np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_HFIELD):
        h = int(m.geom_dataid[g])
        nr, nc, adr = int(m.hfield_nrow[h]), int(m.hfield_ncol[h]), int(m.hfield_adr[h])
        elev = np.asarray(m.hfield_data[adr:adr + nr * nc]).reshape(nr, nc)
        z = m.geom_pos[g][2] + elev * m.hfield_size[h][2]
        hf.append({"geom": mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)), "nrow": nr, "ncol": nc,
                   "size": m.hfield_size[h].tolist(), "pos": m.geom_pos[g].tolist(), "quat": m.geom_quat[g].tolist(),
                   "priority": int(m.geom_priority[g]), "z_min": float(z.min()), "z_max": float(z.max()), "heights_sum": float(z.sum())})
    planes = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g))
              for g in np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)]
    events = {}
    em = env.event_manager
    for mode, names in em.active_terms.items():
        for name in names:
            t = em.get_term_cfg(name)
            params = {k: v for k, v in t.params.items() if k != "asset_cfg"}
            if "asset_cfg" in t.params:
                a = t.params["asset_cfg"]
                params["asset"] = {"name": a.name, "body_names": a.body_names, "geom_names": a.geom_names}
            events[name] = {"mode": mode, "func": getattr(t.func, "__name__", str(t.func)),
                            "interval_range_s": t.interval_range_s, "params": params}
    robot = env.scene["robot"]
    foot_ids, _ = robot.find_geoms(r"^(left|right)_foot[1-7]_collision$")
    feet = robot.indexing.geom_ids[foot_ids]
    torso = robot.indexing.body_ids[robot.find_bodies(("torso_link",))[0]]
    friction = env.sim.model.geom_friction[:, feet, 0]
    mass = env.sim.model.body_mass[:, torso][:, 0] - float(m.body_mass[int(torso[0])])
    acts = robot.cfg.articulation.actuators if robot.cfg.articulation is not None else ()
    motion = env.cfg.commands["motion"]
    actor = env.cfg.observations["actor"].terms
    return {
        "terrain": {"hfields": hf, "planes": planes,
                    "env_origins": np.unique(env.scene.env_origins.cpu().numpy().round(6), axis=0).tolist()},
        "events": events,
        "sampled": {"foot_friction": friction.cpu().numpy().tolist(), "torso_added_mass_kg": mass.cpu().numpy().tolist()},
        "actuator_delay": sorted({(a.delay_min_lag, a.delay_max_lag, a.delay_update_period) for a in acts}),
        "motion": {"pose_range": motion.pose_range, "velocity_range": motion.velocity_range,
                   "joint_position_range": motion.joint_position_range},
        "actor_noise": {k: ([t.noise.n_min, t.noise.n_max] if t.noise is not None else None)
                        for k, t in actor.items() if k in NOISE_TERMS},
        "sim": {"nconmax": env.cfg.sim.nconmax, "njmax": env.cfg.sim.njmax, "ccd_iterations": env.cfg.sim.mujoco.ccd_iterations,
                "decimation": env.cfg.decimation, "timestep": env.cfg.sim.mujoco.timestep},
    }
