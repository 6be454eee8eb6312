"""Whether a trained tracking policy is good enough to ship (issue 19 item 4), judged on the project's own
evaluation of it in `gvhc run` (offline/train/evaluate.py, with the scene it ran in): it keeps the G1 up over
the whole reference, with a mean pelvis position error under 10 cm and a mean joint error under 5 degrees,
in the run's recovered deployment scene (scene_reference.xml). Pure: a result dict in, a verdict out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from gvhc.offline.train.evaluate import UPRIGHT_MIN_HEIGHT_M
from gvhc.runtime.errors import GvhcError

DEPLOY_SCENE = "scene_reference.xml"  # the scene `make demo` deploys in (offline/deploy_scene.py)
NEEDED = ("kept_up", "policy_steps_tracked", "frames", "joint_error_deg_mean", "pelvis_position_error_m_mean",
          "scene")


@dataclass(frozen=True)
class Criteria:
    pelvis_error_m_mean_max: float = 0.10
    joint_error_deg_mean_max: float = 5.0
    scene_name: str = DEPLOY_SCENE


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    failures: tuple[str, ...]  # each unmet criterion, with its figure
    figures: str  # the evaluation's figures in one phrase

    def line(self) -> str:
        return (f"ACCEPTED: {self.figures}" if self.accepted
                else f"not accepted: {'; '.join(self.failures)} ({self.figures})")


def judge(result: dict, criteria: Criteria = Criteria()) -> Verdict:
    """The verdict on an evaluation result (evaluate_in_run_scene's dict)."""
    missing = [k for k in NEEDED if k not in result]
    if missing:
        raise GvhcError(f"evaluation result lacks {', '.join(missing)}: not offline/train/evaluate.py's output")
    tracked, frames = int(result["policy_steps_tracked"]), int(result["frames"])
    scene = result["scene"]
    if tracked == 0:  # gvhc run ended in STAND: no figures to judge
        why = (f"the policy never ran: gvhc run ended in STAND, which holds the reference's first frame, before RUN "
               f"({result.get('run_exit_reason') or 'see its log'})")
        return Verdict(False, (why,), f"0/{frames} frames tracked, no tracking figures")
    joint, pelvis = float(result["joint_error_deg_mean"]), float(result["pelvis_position_error_m_mean"])
    failures = []
    if scene is None or Path(scene).name != criteria.scene_name:
        failures.append(f"evaluated {'on flat ground' if scene is None else 'in ' + str(scene)}, not in the run's "
                        f"{criteria.scene_name}")
    if not result["kept_up"]:
        failures.append(f"did not keep the G1 up over the whole reference ({_why_down(result, tracked, frames)})")
    if not pelvis < criteria.pelvis_error_m_mean_max:
        failures.append(f"pelvis error mean {100 * pelvis:.1f} cm >= {100 * criteria.pelvis_error_m_mean_max:g} cm")
    if not joint < criteria.joint_error_deg_mean_max:
        failures.append(f"joint error mean {joint:.2f} deg >= {criteria.joint_error_deg_mean_max:g} deg")
    up = "kept the G1 up" if result["kept_up"] else "not kept up"
    figures = (f"{up} over {tracked}/{frames} frames, pelvis error mean {100 * pelvis:.1f} cm, joint error mean "
               f"{joint:.2f} deg")
    return Verdict(not failures, tuple(failures), figures)


def _why_down(result: dict, tracked: int, frames: int) -> str:
    why = []
    if tracked < frames:
        why.append(f"tracked {tracked}/{frames} frames")
    low = result.get("min_pelvis_height_m")
    if low is not None and low <= UPRIGHT_MIN_HEIGHT_M:
        why.append(f"pelvis down to {low:.2f} m")
    if result.get("safety_events_during_tracking"):
        why.append(f"safety events {', '.join(map(str, result['safety_events_during_tracking']))}")
    return "; ".join(why) or "see eval.json"


def criteria_record(criteria: Criteria = Criteria()) -> dict:
    return asdict(criteria)
