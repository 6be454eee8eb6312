"""The MCAP tick log: exact round trip, valid protobuf, truncated files, killed writers, bad files,
log info."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import io
from typing import Any

import mcap.writer
import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.writer import Writer

from gvhc.runtime.errors import GvhcError, LogFormatError
from gvhc.runtime.log_info import format_log_info
from gvhc.runtime.log_reader import LogData, read_log
from gvhc.runtime.mcap_records import MCAP_MAGIC
from gvhc.runtime.proto_decode import decode_protobuf, proto_fields
from gvhc.runtime.log_schema import TOPICS, F_BASE, F_FAULT, F_HEIGHT, F_POLICY, F_TEMP, PROTO_CHANNELS, Layout, proto_schema
from gvhc.runtime.log_child import _McapSink
from gvhc.runtime.log_writer import McapLogWriter
from gvhc.runtime.records import BasePose, JointCommand, Mode, RobotState

N_MOTOR, N_OBS, N_ACTION = 29, 47, 12
T = 2000
METADATA = {"robot_config": '{"name": "g1", "dof": 29}', "policy_config": '{"rate_hz": 50}', "run_args": "[]"}
SUMMARY = {"ticks": T, "overruns": 3, "max_lateness_s": 0.000123456789, "ok": True, "nested": {"a": [1, 2.5]}}
EVENTS = [
    (500, "mode", {"from": "STAND", "to": "RUN"}),
    (1200, "safety", {"level": 2, "why": "joint 3 limit"}),
    (1999, "message", {"text": "bye", "vec": np.array([0.1, 0.2])}),
]


@dataclass
class Sent:
    """Everything given to the writer, as arrays: field -> (T, ...) like LogData."""

    state: dict[str, list] = field(default_factory=dict)
    command: dict[str, list] = field(default_factory=dict)
    policy: dict[str, list] = field(default_factory=dict)
    timing: dict[str, list] = field(default_factory=dict)
    mode: dict[str, list] = field(default_factory=dict)
    ground_truth: dict[str, list] = field(default_factory=dict)

    def add(self, channel: str, **values: object) -> None:
        d = getattr(self, channel)
        for k, v in values.items():
            d.setdefault(k, []).append(v)

    def arrays(self, channel: str) -> dict[str, np.ndarray]:
        return {k: np.array(v) for k, v in getattr(self, channel).items()}


def _awkward(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random floats plus values whose text form is easy to get wrong."""
    x = rng.standard_normal(n) * 10.0 ** rng.integers(-12, 12, n)
    x[: min(n, 6)] = [-0.0, 5e-324, 1.7976931348623157e308, 0.1, 1 / 3, -2.2250738585072014e-308][: min(n, 6)]
    rng.shuffle(x)
    return x


def write_run(path: Path, *, with_motor_extras: bool = True) -> Sent:
    rng = np.random.default_rng(7)
    sent = Sent()
    modes = list(Mode)
    with McapLogWriter(path, n_motor=N_MOTOR, n_obs=N_OBS, n_action=N_ACTION, metadata=METADATA) as w:
        t = 0.0
        for k in range(T):
            t += 0.002 + rng.uniform(0, 1e-5)
            st = RobotState(
                t=t, tick=k, q=_awkward(rng, N_MOTOR), dq=_awkward(rng, N_MOTOR),
                tau_est=_awkward(rng, N_MOTOR), quat_wxyz=rng.standard_normal(4),
                gyro=rng.standard_normal(3), acc=rng.standard_normal(3), remote=rng.bytes(40),
                motor_temp=rng.uniform(20, 80, N_MOTOR) if with_motor_extras else None,
                motor_fault=rng.integers(0, 2**31, N_MOTOR) if with_motor_extras else None,
                base_height_m=None if k % 4 == 1 else float(rng.uniform(0.5, 0.8)),
            )  # fmt: skip
            if k in (6, 8):
                st.base_height_m = [np.nan, -np.inf][k // 8]
            if k == 3:
                st.tau_est[:3] = [np.inf, -np.inf, np.nan]
            cmd = JointCommand(*(_awkward(rng, N_MOTOR) for _ in range(5)))
            mode = int(modes[k // 400 % len(modes)])
            timing = dict(
                lateness_s=float(rng.uniform(0, 1e-3)),
                compute_s=float(rng.uniform(0, 1e-3)),
                overrun=bool(rng.random() < 0.05),
                safety_level=int(rng.integers(0, 3)),
            )
            obs = action = None
            if k % 10 == 0:
                obs, action = _awkward(rng, N_OBS), _awkward(rng, N_ACTION)
            base = BasePose(rng.standard_normal(3), rng.standard_normal(4), rng.standard_normal(3))
            w.append(st, cmd, mode, obs=obs, action=action, base=base, **timing)
            for at, kind, data in EVENTS:
                if at == k:
                    w.event(t, kind, data)
            sent.add("state", t=t, tick=k, q=st.q, dq=st.dq, tau_est=st.tau_est, quat_wxyz=st.quat_wxyz,
                     gyro=st.gyro, acc=st.acc, remote=np.frombuffer(st.remote, np.uint8),
                     base_height_m=np.nan if st.base_height_m is None else st.base_height_m)  # fmt: skip
            if with_motor_extras:
                sent.add("state", motor_temp=st.motor_temp, motor_fault=st.motor_fault)
            sent.add("command", t=t, tick=k, q=cmd.q, dq=cmd.dq, tau=cmd.tau, kp=cmd.kp, kd=cmd.kd)
            sent.add("timing", t=t, tick=k, lateness_s=timing["lateness_s"], compute_s=timing["compute_s"],
                     overrun=timing["overrun"])  # fmt: skip
            sent.add("mode", t=t, tick=k, mode=mode, mode_name=Mode(mode).name,
                     safety_level=timing["safety_level"])  # fmt: skip
            if obs is not None:
                sent.add("policy", t=t, tick=k, obs=obs, action=action)
            sent.add("ground_truth", t=t, tick=k, pos_w=base.pos_w, quat_wxyz=base.quat_wxyz,
                     lin_vel_b=base.lin_vel_b)  # fmt: skip
        w.close(SUMMARY)
        w.close({"ignored": True})  # idempotent
    return sent


def assert_exact(got: np.ndarray, want: np.ndarray, what: str) -> None:
    """Equal bit for bit (so -0.0, subnormals and the last digit count); NaN equals NaN."""
    assert got.shape == want.shape, f"{what}: shape {got.shape} != {want.shape}"
    if want.dtype.kind == "f":
        assert got.dtype == np.float64, what
        assert np.array_equal(got.view(np.uint64), want.astype(np.float64).view(np.uint64)), what
    else:
        assert np.array_equal(got, want), what


def assert_prefix(log: LogData, sent: Sent, n_ticks: int) -> None:
    """The log holds exactly the first n_ticks ticks that were sent, every field exact."""
    for channel in ("state", "command", "timing", "mode", "ground_truth", "policy"):
        want = sent.arrays(channel)
        got = getattr(log, channel)
        keep = want["tick"] < n_ticks
        if not keep.any() and channel == "state":  # optional fields exist only once a tick had them
            want = {k: v for k, v in want.items() if k not in ("motor_temp", "motor_fault")}
        assert set(got) == set(want), channel
        for key, value in want.items():
            if keep.any():
                assert_exact(got[key], value[keep], f"{channel}.{key}")
            else:  # the widths come from the layout metadata, which a very short cut may not hold
                assert len(got[key]) == 0, f"{channel}.{key}"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Sent]:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    return path, write_run(path)


def test_round_trip_every_tick_and_field_exact(run: tuple[Path, Sent]) -> None:
    path, sent = run
    log = read_log(path)
    assert not log.truncated
    assert np.array_equal(log.state["tick"], np.arange(T))
    assert_prefix(log, sent, T)
    assert log.state["remote"].dtype == np.uint8
    assert log.metadata == METADATA
    assert log.summary == SUMMARY
    assert [(e["kind"], e["data"]) for e in log.events] == [
        ("mode", EVENTS[0][2]), ("safety", EVENTS[1][2]), ("message", {"text": "bye", "vec": [0.1, 0.2]})
    ]  # fmt: skip
    assert [e["t"] for e in log.events] == [sent.state["t"][k] for k, _, _ in EVENTS]


def _runtime_classes(summary_schemas: dict[int, Schema]) -> dict[int, Any]:
    """schema id -> message class made by the protobuf runtime from the file's own FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    out = {}
    for sid, schema in summary_schemas.items():
        if schema.encoding == "protobuf":
            pool = descriptor_pool.DescriptorPool()
            for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                pool.Add(file)
            out[sid] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return out


def _runtime_value(msg: Any, field: Any) -> Any:
    """A field of a runtime-decoded message as LogData holds it (absent optional double: NaN)."""
    value = getattr(msg, field.name)
    if field.is_repeated:
        return np.array(value, dtype=np.float64 if field.type == field.TYPE_DOUBLE else np.int64)
    if field.has_presence and field.type == field.TYPE_DOUBLE and not msg.HasField(field.name):
        return np.float64(np.nan)
    return np.frombuffer(value, np.uint8) if isinstance(value, bytes) else value


def test_mcap_is_standard_and_times_monotone(run: tuple[Path, Sent]) -> None:
    """Other MCAP tools (Foxglove) see protobuf tick channels with FileDescriptorSet schemas, JSON
    events and summary, and ordered log times; the protobuf runtime decodes what the reader reads."""
    path, sent = run
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {
            "/state", "/command", "/policy", "/timing", "/mode", "/ground_truth", "/events", "/summary"
        }  # fmt: skip
        for topic, channel in topics.items():
            schema = summary.schemas[channel.schema_id]
            if topic in PROTO_CHANNELS:
                assert (channel.message_encoding, schema.encoding) == ("protobuf", "protobuf"), topic
                assert schema.name == f"gvhc.log.{PROTO_CHANNELS[topic][0]}"
            else:
                assert (channel.message_encoding, schema.encoding) == ("json", "jsonschema"), topic
        classes = _runtime_classes(summary.schemas)
        messages = [(c, m) for _, c, m in reader.iter_messages(log_time_order=False)]
    times = [m.log_time for _, m in messages]
    assert times == sorted(times)
    assert times[0] == round(sent.state["t"][0] * 1e9)
    assert [m.sequence for c, m in messages if c.topic == "/state"] == list(range(T))

    def no_constants(name: str) -> None:
        raise AssertionError(f"non-standard JSON constant {name}")

    log = read_log(path)
    checked = dict.fromkeys(PROTO_CHANNELS, 0)
    for channel, m in messages:
        if channel.topic not in PROTO_CHANNELS:
            json.loads(m.data, parse_constant=no_constants)  # strict JSON
            continue
        cls = classes[channel.schema_id]
        msg = cls.FromString(m.data)
        if msg.tick % 7 != 3:  # tick 3 holds inf, -inf and NaN; every 7th tick from there is plenty
            continue
        got = getattr(log, TOPICS[channel.topic])
        row = int(np.flatnonzero(got["tick"] == msg.tick)[0])
        names = {f.name for f in cls.DESCRIPTOR.fields}
        assert set(got) <= names | {"motor_temp", "motor_fault"}, channel.topic
        for fd in cls.DESCRIPTOR.fields:
            if fd.name not in got:  # motor extras only when some tick had them
                assert len(getattr(msg, fd.name)) == 0, fd.name
                continue
            assert_exact(np.asarray(got[fd.name][row]), np.asarray(_runtime_value(msg, fd)), fd.name)
        checked[channel.topic] += 1
    assert all(n > 10 for n in checked.values()), checked


def _sink_rows(layout: Layout, n: int, rng: np.random.Generator) -> np.ndarray:
    """Tick rows as the parent fills them, every optional input varying from row to row."""
    c = layout.cols
    rows = rng.standard_normal((n, layout.width))
    rows[:, c["t"]] = (np.arange(n) * 0.002)[:, None]
    rows[:, c["tick"]] = np.arange(n)[:, None] + 120  # crosses the 1- to 2-byte varint boundary
    rows[:, c["mode"]] = rng.integers(-1, 6, (n, 1))
    rows[:, c["safety_level"]] = rng.integers(0, 3, (n, 1))
    rows[:, c["overrun"]] = rng.integers(0, 2, (n, 1))
    rows[:, c["motor_fault"]] = rng.integers(0, 2**40, (n, layout.n_motor))
    bits = (F_POLICY, F_BASE, F_TEMP, F_FAULT, F_HEIGHT)
    rows[:, c["flags"]] = sum(b * rng.integers(0, 2, (n, 1)) for b in bits)
    return rows


def test_sink_with_and_without_fast_path_writes_the_same_bytes() -> None:
    """The child writes records straight into the mcap writer's chunk (mcap internals); the portable
    path (Writer.add_message) must give the very same file, so the fast path keeps the books right."""
    layout = Layout(5, 3, 2)
    rows = _sink_rows(layout, 300, np.random.default_rng(3))
    files = []
    for use_fast in (True, False):
        out = io.BytesIO()
        sink = _McapSink(out, layout, {"run_args": "[]"}, fast=use_fast)
        assert (sink._fast is not None) == use_fast, "the fast path does not work with this mcap version"
        sink.write_rows(rows[:120])
        sink.write_event(b'{"t":0.1,"kind":"message","data":{}}')
        sink.maybe_flush(idle=True)
        sink.write_rows(rows[120:])
        sink.finish(b'{"ticks":300}')
        files.append(out.getvalue())
    assert files[0] == files[1]
    assert mcap.writer.zstandard is zstandard  # the chunk level is swapped in only while flushing


def test_hand_encoding_is_protobuf() -> None:
    """Messages of the writer's own encoder (any flags), and the same messages re-encoded by the
    protobuf runtime (canonical field order, zero values left out), decode to the same arrays."""
    layout = Layout(5, 3, 2)
    rows = _sink_rows(layout, 60, np.random.default_rng(4))
    rows[0, layout.cols["t"]] = 0.0  # the runtime leaves out t = 0, tick = 0, mode = 0, overrun = false
    rows[0, layout.cols["tick"]] = 0
    out = io.BytesIO()
    sink = _McapSink(out, layout, {})
    sink.write_rows(rows)
    sink.finish(None)
    out.seek(0)
    reader = make_reader(out)
    summary = reader.get_summary()
    assert summary is not None
    classes = _runtime_classes(summary.schemas)
    by_topic: dict[str, tuple[Schema, list[bytes], list[bytes]]] = {}
    for schema, channel, m in reader.iter_messages():
        _, ours, canonical = by_topic.setdefault(channel.topic, (schema, [], []))
        ours.append(m.data)
        canonical.append(classes[schema.id].FromString(m.data).SerializeToString())
    assert set(by_topic) == set(PROTO_CHANNELS)
    for topic, (schema, ours, canonical) in by_topic.items():
        assert schema.data == proto_schema(topic)[1]
        fields = proto_fields(schema)
        a, partial_a = decode_protobuf(ours, fields)
        b, partial_b = decode_protobuf(canonical, fields)
        assert ours != canonical or topic == "/policy"
        assert set(a) == set(b) and partial_a == partial_b, topic
        for name in a:
            assert_exact(a[name], b[name], f"{topic} {name}")
    state, _ = decode_protobuf(by_topic["/state"][1], proto_fields(by_topic["/state"][0]))
    flags = rows[:, layout.cols["flags"].start].astype(int)
    height = np.where(flags & F_HEIGHT, rows[:, layout.cols["base_height_m"].start], np.nan)
    assert_exact(state["base_height_m"], height, "base_height_m")
    fault = rows[:, layout.cols["motor_fault"]].astype(np.int64)
    assert_exact(state["motor_fault"][flags & F_FAULT > 0], fault[flags & F_FAULT > 0].astype(float), "fault")
    mode, _ = decode_protobuf(by_topic["/mode"][1], proto_fields(by_topic["/mode"][0]))
    assert mode["mode"].min() == -1 and mode["tick"][0] == 0  # a negative int32 is a 10-byte varint
    # Also valid protobuf, though no GVHC writer makes it: unpacked repeated, an unknown field, a
    # repeated field split in two, a singular field given twice (the last counts).
    d = np.array([1.5, -2.0, 3.25]).tobytes()
    odd = (b"\x09" + d[:8] + b"\x19" + d[:8] + b"\x78\x05" + b"\x19" + d[8:16] + b"\x22\x08" + d[16:]
           + b"\x22\x08" + d[:8] + b"\x09" + d[8:16])  # fmt: skip
    got, _ = decode_protobuf([odd, odd], proto_fields(by_topic["/policy"][0]))
    assert got["t"].tolist() == [-2.0, -2.0] and got["obs"].tolist() == [[1.5, -2.0]] * 2
    assert got["action"].tolist() == [[3.25, 1.5]] * 2


def test_optional_motor_fields_absent_when_not_reported(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    with McapLogWriter(path, n_motor=3, n_obs=2, n_action=1) as w:
        for k in range(5):
            st = RobotState.zeros(3)
            st.t, st.tick = k * 0.01, k
            w.append(st, JointCommand.zero_torque(3), Mode.DAMP, lateness_s=0.0, compute_s=0.0, overrun=False,
                     safety_level=0)  # fmt: skip
    log = read_log(path)
    assert "motor_temp" not in log.state and "motor_fault" not in log.state
    assert log.state["base_height_m"].shape == (5,) and np.isnan(log.state["base_height_m"]).all()
    assert log.policy["obs"].shape == (0, 2) and log.ground_truth["pos_w"].shape == (0, 3)
    assert list(log.mode["mode_name"]) == ["DAMP"] * 5
    assert log.summary is None and log.metadata == {}


def test_odd_scalars_survive(tmp_path: Path) -> None:
    """A NaN tick, an unknown or NaN mode, a clock that is NaN or steps back: logged, never fatal."""
    path = tmp_path / "odd.mcap"
    ticks = [0, float("nan"), 2, 3]
    modes = [int(Mode.RUN), 7, float("nan"), -3]
    times = [1.0, float("nan"), 0.5, 2.0]
    heights = [None, 0.8, float("nan"), None]
    with McapLogWriter(path, n_motor=2, n_obs=1, n_action=1) as w:
        for t, tick, mode, height in zip(times, ticks, modes, heights, strict=True):
            st = RobotState.zeros(2)
            st.t, st.tick, st.base_height_m = t, tick, height  # type: ignore[assignment]
            cmd = JointCommand.zero_torque(2)
            kw: dict[str, Any] = dict(lateness_s=0.0, compute_s=0.0, overrun=False, safety_level=-1)
            w.append(st, cmd, mode, **kw)  # type: ignore[arg-type]
    log = read_log(path)
    assert log.state["tick"].tolist() == [0, -1, 2, 3]
    assert log.mode["mode"].tolist() == [3, 7, -1, -3]
    assert log.mode["mode_name"].tolist() == ["RUN", "7", "-1", "-3"]
    assert log.mode["safety_level"].tolist() == [-1] * 4
    assert_exact(log.state["t"], np.array(times), "t")
    assert_exact(log.state["base_height_m"], np.array([np.nan, 0.8, np.nan, np.nan]), "base_height_m")
    with open(path, "rb") as f:
        log_times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/state"])]
    assert log_times == [10**9, 10**9, 10**9, 2 * 10**9]
    assert "ticks:     4 (tick 0 .. 3)" in format_log_info(path)


def test_version_1_json_logs_still_read(tmp_path: Path) -> None:
    """Logs written before the protobuf channels (format version 1, every channel JSON) still read."""
    path = tmp_path / "v1.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("gvhc_log", {"format": "gvhc-log", "version": "1", "n_motor": "2", "n_obs": "1",
                                    "n_action": "1"})  # fmt: skip
        w.add_metadata("run_args", {"json": "[]"})
        cid = {}
        for topic in ("/state", "/mode", "/events"):
            sid = w.register_schema(name=topic, encoding="jsonschema", data=b"{}")
            cid[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for k in range(3):
            state = {"t": k * 0.5, "tick": k, "q": [k, "NaN"], "dq": [0, 0], "tau_est": [0, "-Infinity"],
                     "quat_wxyz": [1, 0, 0, 0], "gyro": [0, 0, 0], "acc": [0, 0, 9.81], "remote": [k] * 40}
            mode = {"t": k * 0.5, "tick": k, "mode": 3, "mode_name": "RUN", "safety_level": 0}
            for topic, msg in (("/state", state), ("/mode", mode)):
                w.add_message(cid[topic], k * 500_000_000, json.dumps(msg).encode(), k * 500_000_000)
        w.add_message(cid["/events"], 10**9, b'{"t":1.0,"kind":"message","data":{"x":1}}', 10**9)
        w.finish()
    log = read_log(path)
    assert not log.truncated and log.metadata == {"run_args": "[]"}
    assert log.state["tick"].tolist() == [0, 1, 2] and log.state["tick"].dtype == np.int64
    assert_exact(log.state["q"], np.array([[0.0, np.nan], [1.0, np.nan], [2.0, np.nan]]), "q")
    assert log.state["tau_est"][0, 1] == -np.inf and log.state["remote"].dtype == np.uint8
    assert np.isnan(log.state["base_height_m"]).all() and log.state["base_height_m"].shape == (3,)
    assert log.mode["mode_name"].tolist() == ["RUN"] * 3
    assert log.command["q"].shape == (0, 2) and log.events[0]["data"] == {"x": 1}
    assert "ticks:     3 (tick 0 .. 2)" in format_log_info(path)


def _chunk_middles(path: Path) -> list[int]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [c.chunk_start_offset + c.chunk_length // 2 for c in summary.chunk_indexes]


def test_truncated_file_reads_a_prefix(run: tuple[Path, Sent], tmp_path: Path) -> None:
    path, sent = run
    data = path.read_bytes()
    middles = _chunk_middles(path)
    assert len(middles) >= 3, "the test wants a log of several chunks"
    cuts = {
        "60%": int(0.6 * len(data)), "90%": int(0.9 * len(data)), "mid chunk 2": middles[1],
        "mid last chunk": middles[-1], "in magic": 5, "after header": 40, "no footer": len(data) - 9,
    }  # fmt: skip
    rng = np.random.default_rng(1)
    cuts.update({f"random {i}": int(x) for i, x in enumerate(rng.integers(0, len(data), 6))})
    cut = tmp_path / "cut.mcap"
    for name, offset in cuts.items():
        cut.write_bytes(data[:offset])
        log = read_log(cut)
        assert log.truncated, name
        n = len(log.state["tick"])
        assert np.array_equal(log.state["tick"], np.arange(n)), name
        assert_prefix(log, sent, n)
        if name in ("60%", "90%", "mid last chunk"):
            assert n > 0, name
        if offset > 1000:
            assert log.metadata == METADATA, name
        if offset <= middles[-1]:
            assert log.summary is None, name


_KILLED_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from gvhc.runtime.log_writer import McapLogWriter
    from gvhc.runtime.records import JointCommand, RobotState

    n = 29
    w = McapLogWriter(sys.argv[1], n_motor=n, n_obs=47, n_action=12, metadata={"run_args": "[]"})
    print(w._proc.pid, flush=True)
    ramp = np.arange(n) * 1e-3
    t0 = time.monotonic()
    k = 0
    try:
        while True:  # 500 Hz in real time until killed or interrupted
            st = RobotState.zeros(n)
            st.t, st.tick, st.q = k * 0.002, k, k + ramp
            cmd = JointCommand.zero_torque(n)
            w.append(st, cmd, 3, lateness_s=0.0, compute_s=1e-4, overrun=False, safety_level=0)
            k += 1
            time.sleep(max(0.0, t0 + k * 0.002 - time.monotonic()))
    except KeyboardInterrupt:
        w.close({"stopped_by": "SIGINT", "ticks": k})
    """
)


def _start_killable(tmp_path: Path) -> tuple[subprocess.Popen[str], Path, float]:
    """Start the real-time writer script in its own process group; returns (proc, log path, start time)."""
    script = tmp_path / "ticker.py"
    script.write_text(_KILLED_SCRIPT)
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, str(script), str(log)], stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().strip().isdigit()  # the writer is up; ticking starts now
    return proc, log, time.monotonic()


def _check_killed_log(log_data: LogData, elapsed_s: float, summary: dict | None = None) -> int:
    n = len(log_data.state["tick"])
    assert np.array_equal(log_data.state["tick"], np.arange(n))
    assert_exact(log_data.state["q"], np.arange(n)[:, None] + np.arange(N_MOTOR) * 1e-3, "q")
    assert_exact(log_data.state["t"], np.arange(n) * 0.002, "t")
    assert n <= elapsed_s * 500 + 50
    assert log_data.metadata == {"run_args": "[]"}
    assert log_data.summary == summary
    return n


def test_killed_parent_child_finishes_file(tmp_path: Path) -> None:
    proc, log, started = _start_killable(tmp_path)
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGKILL)
    elapsed = time.monotonic() - started
    proc.wait()
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline:  # the orphaned child drains the ring and writes the footer
        data = log.read_bytes()
        if len(data) > 16 and data.endswith(MCAP_MAGIC):
            break
        time.sleep(0.05)
    log_data = read_log(log)
    assert not log_data.truncated
    n = _check_killed_log(log_data, elapsed)
    # Even the slot the parent was filling is recovered: ticks up to the kill, not to the last chunk.
    assert n >= 0.5 * elapsed * 500, (n, elapsed)


def test_killed_process_group_leaves_readable_prefix(tmp_path: Path) -> None:
    proc, log, started = _start_killable(tmp_path)
    time.sleep(1.5)
    os.killpg(proc.pid, signal.SIGKILL)
    elapsed = time.monotonic() - started
    proc.wait()
    log_data = read_log(log)
    assert log_data.truncated
    assert _check_killed_log(log_data, elapsed) > 0


def test_ctrl_c_on_the_process_group_closes_the_log(tmp_path: Path) -> None:
    """SIGINT reaches the writer child too (same process group); it must ignore it and let the
    parent's close() finish the file with its summary."""
    proc, log, started = _start_killable(tmp_path)
    time.sleep(0.8)
    os.killpg(proc.pid, signal.SIGINT)
    elapsed = time.monotonic() - started
    assert proc.wait(timeout=15.0) == 0
    log_data = read_log(log)
    assert not log_data.truncated
    assert log_data.summary is not None and log_data.summary["stopped_by"] == "SIGINT"
    n = _check_killed_log(log_data, elapsed, log_data.summary)
    assert n == log_data.summary["ticks"]


def test_not_mcap_raises_with_path(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("this is not an MCAP file\n")
    with pytest.raises(LogFormatError, match="notes.mcap"):
        read_log(bad)
    with pytest.raises(LogFormatError, match="missing.mcap"):
        read_log(tmp_path / "missing.mcap")
    with pytest.raises(LogFormatError, match="notes.mcap"):
        format_log_info(bad)


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with pytest.raises(GvhcError, match="does not exist"):
        McapLogWriter(tmp_path / "nowhere" / "x.mcap", n_motor=3, n_obs=1, n_action=1)
    with pytest.raises(LogFormatError, match="reserved"):
        McapLogWriter(tmp_path / "x.mcap", n_motor=3, n_obs=1, n_action=1, metadata={"summary": "{}"})
    with McapLogWriter(tmp_path / "x.mcap", n_motor=3, n_obs=2, n_action=1) as w:
        st, cmd = RobotState.zeros(3), JointCommand.zero_torque(3)
        kw = dict(lateness_s=0.0, compute_s=0.0, overrun=False, safety_level=0)
        with pytest.raises(LogFormatError, match=r"cmd\.kd has shape \(4,\)"):
            w.append(st, JointCommand(cmd.q, cmd.dq, cmd.tau, cmd.kp, np.zeros(4)), 0, **kw)
        with pytest.raises(LogFormatError, match="obs has shape"):
            w.append(st, cmd, 0, obs=np.zeros(3), action=np.zeros(1), **kw)
        with pytest.raises(LogFormatError, match="must be numbers"):
            w.append(st, cmd, 0, **{**kw, "lateness_s": None})
        with pytest.raises(LogFormatError, match="40 bytes"):
            short = RobotState(**{**{f: getattr(st, f) for f in st.__slots__}, "remote": b"12"})
            w.append(short, cmd, 0, **kw)
        with pytest.raises(LogFormatError, match="together"):
            w.append(st, cmd, 0, obs=np.zeros(2), **kw)
        w.append(st, cmd, 0, **kw)
    assert len(read_log(tmp_path / "x.mcap").state["tick"]) == 1


def test_dead_writer_process_is_reported(tmp_path: Path) -> None:
    w = McapLogWriter(tmp_path / "dead.mcap", n_motor=3, n_obs=1, n_action=1, chunk_ticks=1)
    st, cmd = RobotState.zeros(3), JointCommand.zero_torque(3)
    kw = dict(lateness_s=0.0, compute_s=0.0, overrun=False, safety_level=0)
    w.append(st, cmd, 0, **kw)
    os.kill(w._proc.pid, signal.SIGKILL)
    w._proc.wait()
    with pytest.raises(LogFormatError, match="log writer process stopped"):
        for _ in range(5):
            w.append(st, cmd, 0, **kw)
    with pytest.raises(LogFormatError, match="dead.mcap"):
        w.close()
    w.close()  # idempotent even after a failure


def test_log_info_lists_channels_and_counts(run: tuple[Path, Sent], tmp_path: Path) -> None:
    path, _ = run
    info = format_log_info(path)
    counts = {"/state": T, "/command": T, "/timing": T, "/mode": T, "/ground_truth": T, "/policy": T // 10,
              "/events": len(EVENTS), "/summary": 1}  # fmt: skip
    for topic, n in counts.items():
        assert any(line.split() == [topic, str(n)] for line in info.splitlines()), (topic, info)
    assert "complete" in info and f"ticks:     {T} (tick 0 .. {T - 1})" in info
    for key in METADATA:
        assert key in info
    assert '"overruns": 3' in info
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(path, cut)
    with open(cut, "r+b") as f:
        f.truncate(int(path.stat().st_size * 0.6))
    assert "TRUNCATED" in format_log_info(cut)
