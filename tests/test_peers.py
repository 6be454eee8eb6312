"""Peer profiles (bridges/peers.py): what the runtime accepts from whoever publishes rt/lowstate, and where."""

from __future__ import annotations

import numpy as np
import pytest

from gvhc.bridges import unitree_hg as hg
from gvhc.bridges.peers import G1, UNITREE_MUJOCO, peer_profile
from gvhc.deploy.wiring import RunOptions, WireOptions, build_run
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import RobotState
from gvhc.safety.state_rules import StreamCheck
from tests.wire_helpers import LOOPBACK_XML, domain_for, gvhc, until


def test_a_simulator_profile_is_refused_off_loopback_off_dds_and_off_the_wire():
    with pytest.raises(ConfigError, match="only on --interface lo, not 'eth0'"):
        peer_profile("unitree-mujoco", interface="eth0", transport="dds")
    with pytest.raises(ConfigError, match="speaks DDS only"):
        peer_profile("unitree-mujoco", interface="lo", transport="zenoh")
    with pytest.raises(ConfigError, match="expected one of g1, unitree-mujoco"):
        peer_profile("go2", interface="lo", transport="dds")
    assert peer_profile("g1", interface="eth0", transport="zenoh") is G1
    with pytest.raises(ConfigError, match="a peer is on a wire"):
        build_run(RunOptions(wire=WireOptions(peer="unitree-mujoco")))
    p = gvhc("run", "--bridge", "dds", "--arm", "--peer", "unitree-mujoco", "--interface", "eth0", "--no-realtime")
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "--interface lo" in err and "Traceback" not in err, err[-2000:]


def test_the_simulator_profile_states_its_watchdog_in_seconds():
    assert UNITREE_MUJOCO.watchdog_ticks(0.002) == 25 and UNITREE_MUJOCO.watchdog_ticks(0.01) == 5
    assert G1.watchdog_ticks(0.002) is None  # the robot config's watchdog_ticks
    assert "CRC 0" in UNITREE_MUJOCO.accepts() and "tick 0" in UNITREE_MUJOCO.accepts()


def test_crc_zero_is_taken_only_from_a_peer_that_sends_it_and_a_wrong_crc_never(monkeypatch, g1_cfg):
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_XML)
    from gvhc.bridges.g1_bridge import G1Bridge
    from gvhc.bridges.transport import DdsTransport

    dom = domain_for("peers-crc")
    sim_side, g1_side, peer_side = DdsTransport(dom), DdsTransport(dom), DdsTransport(dom)
    try:
        as_g1 = G1Bridge(g1_cfg, g1_side, publish=False)
        as_peer = G1Bridge(g1_cfg, peer_side, publish=False, peer=UNITREE_MUJOCO)
        pub = sim_side.publisher_bytes(hg.TOPIC_LOWSTATE, hg.LowState_)
        sent = RobotState.zeros(g1_cfg.n)
        sent.q[:] = np.linspace(-0.5, 0.5, g1_cfg.n)
        good = bytearray(hg.LowStateCodec(g1_cfg.n).encode(sent, mode_machine=0, tick=0))
        zero = bytearray(good)
        zero[-4:] = b"\0\0\0\0"  # the crc word, as unitree_mujoco leaves it
        wrong = bytearray(good)
        wrong[-4:] = (int.from_bytes(good[-4:], "little") ^ 1).to_bytes(4, "little")
        got = until(lambda: (pub(zero), as_peer.read())[1])
        assert got is not None and got.mode_machine == 0 and as_peer.zero_crc_accepted >= 1
        np.testing.assert_allclose(got.q, sent.q, atol=1e-6)
        assert until(lambda: (pub(zero), as_g1.read(), as_g1.zero_crc)[2] >= 1)
        assert as_g1.states == 0 and as_g1.mode_machine is None
        taken = as_peer.states
        bad0 = as_peer.bad_crc
        until(lambda: (pub(wrong), as_peer.read(), as_peer.bad_crc > bad0)[2])
        assert as_peer.bad_crc > bad0 and as_peer.states == taken  # a wrong CRC is still dropped
    finally:
        for tr in (sim_side, g1_side, peer_side):
            tr.close()


def test_the_stream_checks_leave_out_the_tick_only_for_a_peer_without_one(g1_cfg):
    def states(mm: list[int]):
        for m in mm:
            s = RobotState.zeros(g1_cfg.n)
            s.tick, s.mode_machine, s.bad_crc = 0, m, 0
            yield s

    frozen = StreamCheck(g1_cfg)
    assert any(v is not None and v.code == "frozen_tick" for v in map(frozen.check, states([0] * 20)))
    peer = StreamCheck(g1_cfg, tick_counts=False)
    assert all(peer.check(s) is None for s in states([0] * 20))
    changed = [peer.check(s) for s in states([0, 0, 5])]  # everything else is still judged
    assert changed[-1] is not None and changed[-1].code == "mode_machine_changed"
