"""The factors a check varies, and the seeded scenario records.

A scenario is a full assignment of every factor plus a seed and a duration. Everything random in it
(push times and directions, drop-burst times, the IMU bias axis, the encoder bias vector, the noise
streams) is derived from the seed by ``plan``, each from its own stream, so a scenario record alone
reproduces the run, and the one-factor sweeps (which share the nominal seed) differ only in that factor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from gvhc.runtime.errors import ConfigError

Value = float | str


@dataclass(frozen=True, slots=True)
class Factor:
    """One difference between simulator and robot.

    Numeric: swept from ``nominal`` towards ``lo`` and ``hi`` (each side with a range is searched for a
    breaking point); ``log``: geometric spacing (scale factors); ``quantum``: the resolution that can be
    realised (latencies and bursts are whole ticks). ``random``: the range random combinations draw from
    (the size of gap typical between simulation and robot), None to hold the factor at nominal there.
    Categorical: ``choices``; each non-nominal choice is one sweep scenario.
    """

    name: str
    label: str  # in words, for the report: "observation latency"
    unit: str = ""
    nominal: Value = 0.0
    lo: float = 0.0
    hi: float = 0.0
    choices: tuple[str, ...] = ()
    log: bool = False
    quantum: float = 0.0
    random: tuple[float, float] | None = None
    random_choice: bool = False  # categorical: random combinations pick any choice
    doc: str = ""

    @property
    def categorical(self) -> bool:
        return bool(self.choices)

    def sides(self) -> list[str]:
        if self.categorical:
            return []
        out = []
        if self.lo < float(self.nominal):
            out.append("low")
        if self.hi > float(self.nominal):
            out.append("high")
        return out

    def quantize(self, x: float) -> float:
        if self.quantum > 0:
            x = round(x / self.quantum) * self.quantum
        return float(min(max(x, self.lo), self.hi))

    def between(self, a: float, b: float) -> float:
        """The midpoint used by the breaking-point bisection (geometric for scale factors)."""
        mid = math.sqrt(a * b) if self.log and a > 0 and b > 0 else 0.5 * (a + b)
        return self.quantize(mid)

    def grid(self, side: str, points: int) -> list[float]:
        """``points`` values from next to nominal out to the end of the range on ``side``."""
        x0 = float(self.nominal)
        end = self.lo if side == "low" else self.hi
        if self.log:
            vals = [x0 * (end / x0) ** (i / points) for i in range(1, points + 1)]
        else:
            vals = [x0 + (end - x0) * i / points for i in range(1, points + 1)]
        out: list[float] = []
        for v in vals:
            q = self.quantize(v)
            if q != x0 and q not in out:
                out.append(q)
        return out

    def fmt(self, v: Value) -> str:
        if isinstance(v, str):
            return v
        s = f"{v:.3g}"
        return f"{s} {self.unit}" if self.unit and self.unit != "x" else f"{s}{self.unit}"


def _f(name: str, label: str, unit: str, nominal: float, lo: float, hi: float, random: tuple[float, float] | None,
       doc: str, *, log: bool = False, quantum: float = 0.0) -> Factor:
    return Factor(name, label, unit, nominal, lo, hi, log=log, quantum=quantum, random=random, doc=doc)


TICK_MS = 2.0  # latencies and bursts are realised in whole 500 Hz ticks

FACTORS: tuple[Factor, ...] = (
    Factor("pd_model", "motor PD model", nominal="explicit", choices=("explicit", "implicit"),
           doc="explicit: PD torque from the state at every physics step (legged_gym); implicit: actuator "
               "bias with implicit damping (Isaac Lab, PhysX drives)"),
    _f("physics_dt_ms", "physics step", "ms", 2.0, 1.0, 5.0, (1.0, 3.0), "MuJoCo timestep", quantum=0.5),
    _f("armature_scale", "armature scale", "x", 1.0, 0.25, 4.0, (0.7, 1.4),
       "reflected rotor inertia of every motor times this factor", log=True),
    _f("joint_damping", "joint damping", "N m s/rad", 0.0, 0.0, 4.0, (0.0, 0.5),
       "viscous damping added to every actuated joint (the MJCF has none, so added rather than scaled)"),
    _f("joint_friction", "joint friction", "N m", 0.0, 0.0, 4.0, (0.0, 0.5),
       "dry friction (MuJoCo frictionloss) added to every actuated joint (the MJCF has none)"),
    _f("foot_friction", "foot friction", "", 1.0, 0.1, 1.2, (0.4, 1.2),
       "sliding friction coefficient of the ground (floor and terrain decide the contact's friction)"),
    _f("added_mass_kg", "added base mass", "kg", 0.0, 0.0, 20.0, (0.0, 3.0), "a point mass at the pelvis CoM"),
    _f("com_offset_m", "torso CoM offset", "m", 0.0, -0.1, 0.1, (-0.02, 0.02),
       "the torso link's centre of mass moved forward (+) or back (-)"),
    _f("motor_strength", "motor strength", "x", 1.0, 0.8, 1.2, (0.9, 1.1),
       "every motor's torque and torque limit times this factor"),
    _f("imu_noise", "IMU noise", "rad/s", 0.0, 0.0, 1.0, (0.0, 0.1),
       "white noise on the gyro (std, rad/s) and on the orientation (std 0.1x that, rad)"),
    _f("imu_bias_deg", "IMU tilt bias", "deg", 0.0, 0.0, 15.0, (0.0, 2.0),
       "the IMU's orientation off by this angle about a seeded horizontal axis"),
    _f("encoder_noise_rad", "encoder noise", "rad", 0.0, 0.0, 0.1, (0.0, 0.005),
       "white noise on joint positions (std, rad) and velocities (10x that, rad/s)"),
    _f("encoder_bias_rad", "encoder bias", "rad", 0.0, 0.0, 0.2, (0.0, 0.01),
       "each joint's position offset, seeded, uniform within +-this"),
    _f("obs_latency_ms", "observation latency", "ms", 0.0, 0.0, 100.0, (0.0, 20.0),
       "the state reaches the runtime this much later (whole ticks)", quantum=TICK_MS),
    _f("action_latency_ms", "action latency", "ms", 0.0, 0.0, 100.0, (0.0, 20.0),
       "a command reaches the motors this much later (whole ticks)", quantum=TICK_MS),
    _f("state_drop_ms", "state-drop burst", "ms", 0.0, 0.0, 40.0, (0.0, 4.0),
       "three bursts of this length without state, at seeded times while the policy runs", quantum=TICK_MS),
    _f("push_n", "push", "N", 0.0, 0.0, 800.0, (0.0, 100.0),
       "two horizontal pushes of 0.1 s on the pelvis, seeded times and directions, this force"),
    Factor("commands", "command sequence", nominal="tour",
           choices=("tour", "stand", "walk", "turn", "stop", "reverse"), random_choice=True,
           doc="tour: turn in place 1 rad/s, walk 0.5 m/s, stop, walk back 0.3 m/s (each clamped into the "
               "policy's command range)"),
    Factor("terrain", "terrain", nominal="flat", choices=("flat", "scene"), random_choice=True,
           doc="flat floor, or the reconstructed scene mesh (--scene) as a heightfield"),
)


def factor_map(with_scene: bool, pd_model: str = "explicit") -> dict[str, Factor]:
    """The factors; pd_model: the one the policy was trained with (its nominal: the other is the sweep)."""
    return {f.name: (replace(f, nominal=pd_model) if f.name == "pd_model" else f)
            for f in FACTORS if with_scene or f.name != "terrain"}


def nominal_values(with_scene: bool, pd_model: str = "explicit") -> dict[str, Value]:
    return {f.name: f.nominal for f in factor_map(with_scene, pd_model).values()}


def select_factors(names: list[str] | None, with_scene: bool, pd_model: str = "explicit") -> list[Factor]:
    """The factors to sweep, in the order of FACTORS; names None means all."""
    fm = factor_map(with_scene, pd_model)
    if not names:
        return list(fm.values())
    unknown = [n for n in names if n not in fm]
    if unknown:
        extra = " (terrain needs --scene)" if "terrain" in unknown and not with_scene else ""
        raise ConfigError(f"--factors: unknown factor(s) {unknown}{extra}; valid: {', '.join(fm)}")
    return [f for f in fm.values() if f.name in names]


@dataclass(frozen=True, slots=True)
class Scenario:
    """One run: every factor's value, the seed of everything random in it, and its length.

    group: "nominal", "sweep" (factor and side name the one factor changed) or "random"."""

    id: str
    group: str
    seed: int
    duration_s: float
    values: dict[str, Value] = field(default_factory=dict)
    factor: str | None = None
    side: str | None = None

    def to_dict(self) -> dict:
        return {"id": self.id, "group": self.group, "seed": self.seed, "duration_s": self.duration_s,
                "values": dict(self.values), "factor": self.factor, "side": self.side}

    @classmethod
    def from_dict(cls, d: dict) -> Scenario:
        return cls(d["id"], d["group"], int(d["seed"]), float(d["duration_s"]), dict(d["values"]),
                   d.get("factor"), d.get("side"))


def with_value(base: Scenario, factor: Factor, value: Value, side: str | None) -> Scenario:
    vals = dict(base.values)
    vals[factor.name] = value
    sid = f"sweep/{factor.name}/{value if isinstance(value, str) else f'{value:.6g}'}"
    return Scenario(sid, "sweep", base.seed, base.duration_s, vals, factor.name, side)


def random_scenarios(n: int, seed: int, duration_s: float, with_scene: bool, pd_model: str = "explicit"
                     ) -> list[Scenario]:
    """n combinations, each factor drawn from its ``random`` range (categoricals as their flags say)."""
    out = []
    for i in range(n):
        rng = np.random.default_rng(np.random.SeedSequence([seed, 7, i]))
        vals: dict[str, Value] = {}
        for f in factor_map(with_scene, pd_model).values():
            if f.categorical:
                vals[f.name] = str(rng.choice(f.choices)) if f.random_choice else f.nominal
            elif f.random is None:
                vals[f.name] = f.nominal
            else:
                lo, hi = f.random
                x = math.exp(rng.uniform(math.log(lo), math.log(hi))) if f.log else rng.uniform(lo, hi)
                vals[f.name] = f.quantize(x)
        sub_seed = int(np.random.SeedSequence([seed, 11, i]).generate_state(1)[0])
        out.append(Scenario(f"random/{i:04d}", "random", sub_seed, duration_s, vals))
    return out


# -- what the seed decides ---------------------------------------------------------------------------------
PUSH_S = 0.1
N_PUSHES = 2
N_DROPS = 3


@dataclass(frozen=True, slots=True)
class Plan:
    """The seeded realisation of a scenario. Times in seconds since the run started (the sim clock).

    pushes: (t_s, fx_N, fy_N); drops: (start_s, end_s); imu_bias_axis: (3,) unit horizontal axis;
    encoder_bias: (n_motor,) rad; noise_seed: the seed of the per-tick noise stream."""

    pushes: tuple[tuple[float, float, float], ...]
    drops: tuple[tuple[float, float], ...]
    imu_bias_axis: np.ndarray
    encoder_bias: np.ndarray
    noise_seed: int


def _stream(seed: int, tag: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, tag]))


def _times(rng: np.random.Generator, k: int, lo: float, hi: float) -> list[float]:
    """k sorted times in [lo, hi], one in each k-th of the window, rounded to the tick."""
    edges = np.linspace(lo, max(hi, lo), k + 1)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        b = max(a, b - 0.5)  # keeps consecutive events apart where the window allows
        out.append(round(rng.uniform(a, b) / 0.002) * 0.002)
    return out


def plan(sc: Scenario, n_motor: int, run_at_s: float) -> Plan:
    """Everything random in ``sc``, from its seed; each kind from its own stream."""
    v = sc.values
    window = (run_at_s + 1.0, max(run_at_s + 1.0, sc.duration_s - 1.5))
    pushes: list[tuple[float, float, float]] = []
    force = float(v.get("push_n", 0.0))
    rng = _stream(sc.seed, 1)
    for t in _times(rng, N_PUSHES, *window):
        a = rng.uniform(0.0, 2.0 * math.pi)
        if force > 0:
            pushes.append((t, force * math.cos(a), force * math.sin(a)))
    drops: list[tuple[float, float]] = []
    burst = float(v.get("state_drop_ms", 0.0)) * 1e-3
    if burst > 0:
        drops = [(t, t + burst) for t in _times(_stream(sc.seed, 2), N_DROPS, *window)]
    a = _stream(sc.seed, 3).uniform(0.0, 2.0 * math.pi)
    axis = np.array([math.cos(a), math.sin(a), 0.0])
    enc = _stream(sc.seed, 4).uniform(-1.0, 1.0, n_motor) * float(v.get("encoder_bias_rad", 0.0))
    noise_seed = int(np.random.SeedSequence([sc.seed, 5]).generate_state(1)[0])
    return Plan(tuple(pushes), tuple(drops), axis, enc, noise_seed)
