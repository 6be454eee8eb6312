"""An ONNX policy in onnxruntime, one thread, with its recurrent state carried between calls.

Tensor names and sizes are checked against the policy config at load, so a mismatch is one clear
error instead of a shape failure deep inside onnxruntime on the first tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from gvhc.runtime.errors import PolicyError
from gvhc.runtime.holosoma_metadata import holosoma_policy_config, is_holosoma_metadata
from gvhc.runtime.mjlab_metadata import is_mjlab_metadata, mjlab_policy_config
from gvhc.runtime.policy_config import (METADATA_KEY, MotionConfig, OnnxIO, PolicyConfig, policy_config_from_data,
                                        policy_config_from_metadata)


def _session(path: Path) -> ort.InferenceSession:
    if not path.is_file():
        raise PolicyError(f"{path}: policy file not found")
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own Fail/InvalidGraph types
        raise PolicyError(f"{path}: onnxruntime cannot load it: {str(e).splitlines()[0][:300]}") from None


def reference_length(sess: ort.InferenceSession, obs_input: str, time_step_input: str, outputs: list[str]) -> int:
    """Frames T of the reference a tracking graph holds: it clamps time_step to T - 1, so T - 1 is the
    first step whose outputs equal those far past the end (found by doubling, then bisection: ~2 log2 T
    runs). A reference that ends on repeated frames counts them as one: holding them is the same motion."""
    width = _static_shape(next(i.shape for i in sess.get_inputs() if i.name == obs_input))[-1] or 1
    obs = np.zeros((1, width), dtype=np.float32)

    def frame(k: int) -> list[np.ndarray]:
        return sess.run(outputs, {obs_input: obs, time_step_input: np.array([[k]], np.float32)})

    far = frame(1 << 24)  # float32 holds integers exactly up to 2^24

    def at_end(k: int) -> bool:
        return all(np.array_equal(a, b) for a, b in zip(frame(k), far))

    hi = 1
    while not at_end(hi - 1):
        hi *= 2
        if hi > 1 << 24:
            raise PolicyError(f"input {time_step_input!r}: the reference never stops changing (no clamp?)")
    lo = max(hi // 2, 1)  # T is in [lo, hi]: at_end(hi - 1) holds, and at_end(lo - 2) does not
    while lo < hi:
        mid = (lo + hi) // 2
        if at_end(mid - 1):
            hi = mid
        else:
            lo = mid + 1
    return lo


def _config_from_metadata(path: Path, sess: ort.InferenceSession) -> PolicyConfig:
    """The config the ONNX carries: the project's own entry, mjlab's exporter keys or holosoma's."""
    meta = dict(sess.get_modelmeta().custom_metadata_map)
    if METADATA_KEY not in meta and is_holosoma_metadata(meta):
        return policy_config_from_data(holosoma_policy_config(path, meta), f"{path}[holosoma metadata]")
    if METADATA_KEY in meta or not is_mjlab_metadata(meta):
        return policy_config_from_metadata(path, meta)
    n_frames = None
    if "motion" in meta.get("command_names", "").split(","):
        mo = MotionConfig.model_fields
        try:
            n_frames = reference_length(sess, OnnxIO().obs_input, mo["time_step_input"].default,
                                        [mo["joint_pos_output"].default, mo["joint_vel_output"].default,
                                         mo["body_quat_output"].default])
        except Exception as e:  # onnxruntime's own errors: a graph without mjlab's inputs/outputs
            raise PolicyError(f"{path}: mjlab tracking metadata, but the graph's reference cannot be read: "
                              f"{str(e).splitlines()[0][:300]}") from None
    return policy_config_from_data(mjlab_policy_config(path, meta, n_frames=n_frames), f"{path}[mjlab metadata]")


def read_metadata(path: str | Path) -> dict[str, str]:
    return dict(_session(Path(path)).get_modelmeta().custom_metadata_map)


def _static_shape(shape: list) -> tuple[int | None, ...]:
    return tuple(d if isinstance(d, int) else None for d in shape)


@dataclass(frozen=True)
class MotionTable:
    """A motion-tracking policy's reference, read out of its ONNX graph once at load (float64).

    joint_pos, joint_vel: (T, n_policy) in the policy's joint order [rad, rad/s]; anchor_quat_wxyz: (T, 4)
    the anchor body's world orientation, as the reference has it (not yet yaw-aligned to the robot)."""

    joint_pos: np.ndarray
    joint_vel: np.ndarray
    anchor_quat_wxyz: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.joint_pos.shape[0])


class OnnxPolicy:
    """``act(obs)`` -> raw action; obs (n_obs,) float32, action (n_action,) float64.

    A motion-tracking policy (``cfg.motion``) also takes a frame index (``act(obs, time_step=k)``); its
    reference is in ``motion_table`` (None for other policies)."""

    def __init__(self, path: str | Path, cfg: PolicyConfig | None = None, *, n_obs: int | None = None) -> None:
        self.path = Path(path)
        self._sess = _session(self.path)
        if cfg is None:
            cfg = _config_from_metadata(self.path, self._sess)
        self.cfg = cfg
        inputs = {i.name: _static_shape(i.shape) for i in self._sess.get_inputs()}
        outputs = {o.name: _static_shape(o.shape) for o in self._sess.get_outputs()}
        io = cfg.onnx
        mo = cfg.motion
        want_in = [io.obs_input] + [r.input for r in io.recurrent] + ([mo.time_step_input] if mo else [])
        want_out = [io.action_output] + [r.output for r in io.recurrent]
        if mo:
            want_out += [mo.joint_pos_output, mo.joint_vel_output, mo.body_quat_output]
        where = f"{self.path} (config {cfg.source})"
        for name in want_in:
            if name not in inputs:
                raise PolicyError(f"{where}: config names input {name!r}; the ONNX inputs are {sorted(inputs)}")
        for name in want_out:
            if name not in outputs:
                raise PolicyError(f"{where}: config names output {name!r}; the ONNX outputs are {sorted(outputs)}")
        extra = set(inputs) - set(want_in)
        if extra:
            raise PolicyError(f"{where}: ONNX inputs {sorted(extra)} are not described in the config "
                              f"(onnx.recurrent? motion.time_step_input?)")
        obs_dim = inputs[io.obs_input][-1]
        if n_obs is not None and obs_dim is not None and obs_dim != n_obs:
            raise PolicyError(
                f"{where}: ONNX input {io.obs_input!r} takes {obs_dim} values, the config's observation terms "
                f"make {n_obs}"
            )
        act_dim = outputs[io.action_output][-1]
        if act_dim is not None and act_dim != cfg.n_action:
            raise PolicyError(
                f"{where}: ONNX output {io.action_output!r} has {act_dim} values, the config drives "
                f"{cfg.n_action} joints"
            )
        for r in io.recurrent:
            got = inputs[r.input]
            if any(g is not None and g != w for g, w in zip(got, r.shape)) or len(got) != len(r.shape):
                raise PolicyError(f"{where}: recurrent input {r.input!r} has shape {list(got)}, config says {r.shape}")
        self.n_obs: int | None = obs_dim  # None when the ONNX input has a dynamic width
        width = obs_dim or n_obs
        if width is None:
            raise PolicyError(f"{where}: input {io.obs_input!r} has a dynamic width; pass the observation size")
        # Preallocated buffers bound once (IOBinding): a call then allocates nothing and costs ~9 us instead
        # of ~15 us for session.run with a feed dict on this machine.
        self._obs = np.zeros((1, width), dtype=np.float32)
        self._action = np.zeros((1, cfg.n_action), dtype=np.float32)
        self._state_in = [np.zeros(r.shape, dtype=np.float32) for r in io.recurrent]
        self._state_out = [np.zeros(r.shape, dtype=np.float32) for r in io.recurrent]
        self._binding = self._sess.io_binding()
        b = self._binding
        b.bind_cpu_input(io.obs_input, self._obs)
        self._bind_output(io.action_output, self._action)
        for r, a_in, a_out in zip(io.recurrent, self._state_in, self._state_out):
            b.bind_cpu_input(r.input, a_in)
            self._bind_output(r.output, a_out)
        self._recurrent_names = [r.input for r in io.recurrent]
        self._time_step = np.zeros((1, 1), dtype=np.float32)
        self.motion_table: MotionTable | None = None
        if mo:
            b.bind_cpu_input(mo.time_step_input, self._time_step)
            self.motion_table = self._read_motion(where, inputs, outputs)

    def _read_motion(self, where: str, inputs: dict, outputs: dict) -> MotionTable:
        """Run the graph for every frame (obs zeros; the reference outputs depend on time_step only)."""
        mo, io = self.cfg.motion, self.cfg.onnx
        assert mo is not None
        ts = inputs[mo.time_step_input]
        if len(ts) != 2 or any(d is not None and d != 1 for d in ts):
            raise PolicyError(f"{where}: motion input {mo.time_step_input!r} has shape {list(ts)}, expected [1, 1]")
        n = self.cfg.n_action
        for name in (mo.joint_pos_output, mo.joint_vel_output):
            d = outputs[name][-1] if outputs[name] else None
            if d is not None and d != n:
                raise PolicyError(f"{where}: motion output {name!r} has {d} values, the config has {n} joints")
        names = [mo.joint_pos_output, mo.joint_vel_output, mo.body_quat_output]
        obs = np.zeros((1, self._obs.shape[1]), dtype=np.float32)
        t_n = mo.n_frames

        def frame(k: int) -> list[np.ndarray]:
            try:
                return self._sess.run(names, {io.obs_input: obs, mo.time_step_input: np.array([[k]], np.float32)})
            except Exception as e:  # onnxruntime's own error types
                raise PolicyError(f"{where}: reading the reference at time_step {k} failed: "
                                  f"{str(e).splitlines()[0][:300]}") from None

        jp, jv, aq = np.zeros((t_n, n)), np.zeros((t_n, n)), np.zeros((t_n, 4))
        for k in range(t_n):
            p, v, q = frame(k)
            if p.size != n or v.size != n:
                raise PolicyError(f"{where}: motion outputs {names[:2]} have {p.size} and {v.size} values, "
                                  f"the config has {n} joints")
            if q.ndim != 3 or q.shape[-1] != 4 or not mo.anchor_body_index < q.shape[1]:
                raise PolicyError(f"{where}: motion output {mo.body_quat_output!r} has shape {list(q.shape)}; "
                                  f"expected (1, B, 4) with B > anchor_body_index {mo.anchor_body_index}")
            jp[k], jv[k], aq[k] = p.ravel(), v.ravel(), q[0, mo.anchor_body_index]
        # the reference holds its last frame past the end; if it does not, n_frames cuts the motion short
        if any(not np.array_equal(a, b) for a, b in zip(frame(t_n), frame(t_n - 1))):
            raise PolicyError(f"{where}: motion.n_frames is {t_n} but the reference still changes after frame "
                              f"{t_n - 1} (n_frames too small?)")
        norm = np.linalg.norm(aq, axis=1)
        if not np.all(np.abs(norm - 1.0) < 1e-3):
            raise PolicyError(f"{where}: motion output {mo.body_quat_output!r}: anchor quaternions are not unit "
                              f"(norms {norm.min():.4f}..{norm.max():.4f})")
        aq /= norm[:, None]
        return MotionTable(jp, jv, aq)

    def _bind_output(self, name: str, arr: np.ndarray) -> None:
        self._binding.bind_output(name, "cpu", 0, np.float32, list(arr.shape), arr.ctypes.data)

    def reset(self) -> None:
        """Zero the recurrent state (at every policy engage)."""
        for a in self._state_in:
            a[:] = 0.0

    def act(self, obs: np.ndarray, time_step: float = 0.0) -> np.ndarray:
        """obs: (n_obs,) -> raw action (n_action,) float64 (a new array). time_step: the frame index a
        motion-tracking policy is fed (its graph clamps it to the reference); ignored by other policies."""
        self._obs[0, :] = obs
        self._time_step[0, 0] = time_step
        self._sess.run_with_iobinding(self._binding)
        for a_in, a_out in zip(self._state_in, self._state_out):
            a_in[...] = a_out
        return self._action[0].astype(np.float64)

    @property
    def n_recurrent(self) -> int:
        """Floats in the recurrent state (all its tensors; 0 for a feed-forward policy)."""
        return sum(a.size for a in self._state_in)

    def recurrent_flat(self) -> np.ndarray | None:
        """(n_recurrent,) float64 copy of the state the next call receives, tensors in config order;
        None for a feed-forward policy. What the log records so a replay can feed each call alone."""
        if not self._state_in:
            return None
        return np.concatenate([a.ravel() for a in self._state_in]).astype(np.float64)

    def set_recurrent_flat(self, flat: np.ndarray) -> None:
        """Set the state the next call receives from a ``recurrent_flat`` vector (replay)."""
        at = 0
        for a in self._state_in:
            a.ravel()[:] = flat[at : at + a.size]
            at += a.size
        if at != len(flat):
            raise PolicyError(f"{self.path}: recurrent state has {at} values, got {len(flat)}")

    @property
    def recurrent_state(self) -> dict[str, np.ndarray]:
        """The state the next call will receive, by input name (copies)."""
        return {name: a.copy() for name, a in zip(self._recurrent_names, self._state_in)}
