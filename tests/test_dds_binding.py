"""Where the wire listens, and who else is on it.

* DDS and Zenoh sockets of ``gvhc sim-server`` and ``gvhc run`` (real processes), read with ``ss``: none
  takes packets from any interface but loopback. Cyclone 11.0.1 binds its receive sockets to the wildcard
  address whatever its configuration, so those must be bound to the device ``lo`` (``0.0.0.0%lo:PORT``);
  everything else is bound to 127.0.0.1. Zenoh opens no UDP socket at all (scouting off).
* The loopback profile meets a process whose Cyclone is configured as Unitree's SDK configures it on ``lo``
  (multicast discovery), with no environment variable on our side.
* ``G1Bridge.foreign_publisher()``: another rt/lowcmd writer, by its identity, cheap enough for every tick.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import psutil
import pytest

from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, LowCmd_, make_lowcmd
from gvhc.runtime.records import JointCommand
from tests.wire_helpers import ROOT, domain_for, free_port, gvhc, start_server, stop, transport_args, until

needs_ss = pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2) to list sockets")


def sockets_of(pids: list[int]) -> list[tuple[str, str]]:
    """(protocol, local address as ss prints it: HOST[%DEVICE]:PORT) of every UDP and TCP socket the
    processes hold."""
    tags = tuple(f"pid={pid}," for pid in pids)
    out = []
    for proto in ("udp", "tcp"):
        listing = subprocess.run(["ss", "-H", "-anp", f"--{proto}"], capture_output=True, text=True, check=True)
        for line in listing.stdout.splitlines():
            if any(tag in line for tag in tags):
                out.append((proto, line.split()[3]))  # State Recv-Q Send-Q Local Peer Process
    return out


def loopback_only(local: str) -> bool:
    host = local.rsplit(":", 1)[0]
    return host == "127.0.0.1" or host.endswith("%lo")


def with_children(p: subprocess.Popen) -> list[int]:
    return [p.pid] + [c.pid for c in psutil.Process(p.pid).children(recursive=True)]


def listing_once_up(procs: list[subprocess.Popen], proto: str, settle_s: float = 1.0,
                    timeout_s: float = 30.0) -> list[tuple[str, str]]:
    """The processes' sockets once each holds one of proto (its transport is open) and settle_s later."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if all(p.poll() is None and any(k == proto for k, _ in sockets_of([p.pid])) for p in procs):
            time.sleep(settle_s)
            return sockets_of([pid for p in procs for pid in with_children(p)])
        if any(p.poll() is not None for p in procs):
            break
        time.sleep(0.1)
    raise AssertionError(f"a process ended or never opened its transport: {[p.poll() for p in procs]}")


@needs_ss
@pytest.mark.parametrize("kind", ["dds", "zenoh"])
def test_the_wire_listens_on_loopback_only(kind, tmp_path):
    dom, port = domain_for(f"binding-{kind}"), free_port()
    status = tmp_path / "vg.json"
    server = start_server(kind, dom, port, status)
    run = gvhc("run", "--bridge", kind, *transport_args(kind, dom, port, "client"), "--observe", "--duration", "6")
    try:
        socks = listing_once_up([server, run], "udp" if kind == "dds" else "tcp")
    finally:
        stop(run)
        stop(server)
    assert socks
    assert all(loopback_only(local) for _, local in socks), socks
    if kind == "dds":
        confined = [local for proto, local in socks if proto == "udp" and local.split(":")[0] == "0.0.0.0%lo"]
        assert len(confined) >= 4, socks  # each process: unicast + the domain's two multicast ports
        assert any(local.startswith("127.0.0.1:") for proto, local in socks if proto == "udp"), socks  # transmit
    else:
        assert not [s for s in socks if s[0] == "udp"], socks  # no scouting socket
        assert f"127.0.0.1:{port}" in [local for _, local in socks]


SDK_LO_CONFIG = (  # how Unitree's SDK configures Cyclone for an interface (here lo): multicast as the OS says
    '<?xml version="1.0" encoding="UTF-8" ?><CycloneDDS><Domain Id="any"><General><Interfaces>'
    '<NetworkInterface name="lo" priority="default" multicast="default" /></Interfaces></General></Domain>'
    "</CycloneDDS>"
)
LISTEN_FOR_STATES = """
import sys, time
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from gvhc.bridges.unitree_hg import TOPIC_LOWSTATE, LowState_, crc_ok
dp = DomainParticipant(int(sys.argv[1]))
reader = DataReader(dp, Topic(dp, TOPIC_LOWSTATE, LowState_), qos=Qos(Policy.Reliability.BestEffort))
good, end = 0, time.monotonic() + 15
while time.monotonic() < end and good < 200:
    good += sum(1 for m in reader.take(N=16) if isinstance(m, LowState_) and crc_ok(m))
    time.sleep(0.005)
print(good)
"""


def test_the_loopback_profile_meets_an_sdk_style_cyclone_on_lo(tmp_path):
    dom = domain_for("binding-sdk")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status)  # our profile, confined to lo
    env = {**os.environ, "CYCLONEDDS_URI": SDK_LO_CONFIG}
    try:
        peer = subprocess.run([sys.executable, "-c", LISTEN_FOR_STATES, str(dom)], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=60)
    finally:
        stop(server)
    assert peer.returncode == 0, peer.stderr[-2000:]
    assert int(peer.stdout.split()[-1]) >= 200, peer.stdout  # states with a valid CRC


def _check_foreign_publisher(bridge, send_foreign, expected: str) -> None:
    cmd = JointCommand.zero_torque(bridge.robot.n)
    bridge.mode_machine = 5  # as if read from a state: the bridge may now publish
    for _ in range(50):  # its own commands are not foreign
        bridge.write(cmd)
        time.sleep(0.002)
    assert bridge.foreign_publisher() is None and bridge.foreign_publishers_seen() == 0
    got = until(lambda: (send_foreign(), bridge.foreign_publisher())[1])
    assert got and got["writer"] == expected and got["writers"] == [expected] and got["samples"] >= 1, got
    time.sleep(0.05)
    rest = bridge.foreign_publisher()  # what came since; then nothing
    assert bridge.foreign_publisher() is None
    # the slow monitor's count is kept apart: it sees every foreign sample too
    assert bridge.foreign_publishers_seen() == got["samples"] + (rest["samples"] if rest else 0)


def test_foreign_publisher_over_dds_names_the_writer(g1_cfg):
    from gvhc.bridges.g1_bridge import G1Bridge
    from gvhc.bridges.transport import DdsTransport

    dom = domain_for("foreign-dds")
    runtime_side, other_side = DdsTransport(dom), DdsTransport(dom)  # two participants
    try:
        bridge = G1Bridge(g1_cfg, runtime_side)
        pub = other_side.publisher(TOPIC_LOWCMD, LowCmd_)
        msg = make_lowcmd(JointCommand.zero_torque(g1_cfg.n), mode_machine=5)
        _check_foreign_publisher(bridge, lambda: pub(msg), f"dds:{pub.__self__.guid}")
    finally:
        runtime_side.close()
        other_side.close()


def test_foreign_publisher_over_zenoh_names_the_writer_or_says_it_cannot(g1_cfg):
    import zenoh

    from gvhc.bridges.g1_bridge import G1Bridge
    from gvhc.bridges.transport import ZENOH_UNIDENTIFIED, ZenohEndpoints, ZenohTransport, zenoh_config

    ep = f"tcp/127.0.0.1:{free_port()}"
    runtime_side = ZenohTransport(ZenohEndpoints("peer", (ep,), ()))
    other_side = ZenohTransport(ZenohEndpoints("peer", (), (ep,)))
    bare = zenoh.open(zenoh_config(ZenohEndpoints("peer", (), (ep,))))  # a sender that attaches no source info
    try:
        bridge = G1Bridge(g1_cfg, runtime_side)
        data = make_lowcmd(JointCommand.zero_torque(g1_cfg.n), mode_machine=5).serialize()
        put = other_side.publisher_bytes(TOPIC_LOWCMD, LowCmd_)  # attaches its source info
        zid = str(other_side._session.zid())
        got = until(lambda: (put(data), bridge.foreign_publisher())[1])
        assert got["writer"].startswith(f"zenoh:{zid}/"), got  # the session and the publisher's entity id
        time.sleep(0.05)
        bridge.foreign_publisher()
        bridge.foreign_publishers_seen()
        _check_foreign_publisher(bridge, lambda: bare.put(TOPIC_LOWCMD, data), ZENOH_UNIDENTIFIED)
    finally:
        bare.close()
        other_side.close()
        runtime_side.close()


def test_dds_transport_confines_its_own_sockets_and_leaves_a_users_config_alone(monkeypatch):
    from gvhc.bridges.transport import DdsTransport, cyclone_config

    monkeypatch.delenv("CYCLONEDDS_URI", raising=False)
    tr = DdsTransport(domain_for("confine"))
    try:
        assert tr.confined and all(c.split(":")[0] in ("0.0.0.0%lo", "::%lo") for c in tr.confined), tr.confined
        assert os.environ["CYCLONEDDS_URI"] == cyclone_config("lo")
    finally:
        tr.close()
    monkeypatch.setenv("CYCLONEDDS_URI", cyclone_config("lo", discovery="unicast"))  # a user's own
    tr = DdsTransport(domain_for("confine-user"))
    try:
        assert tr.confined == []
    finally:
        tr.close()
    assert "AllowMulticast>false" in cyclone_config("lo", discovery="unicast")
    assert "multicast='default'" in cyclone_config("lo") and "Peer" not in cyclone_config("lo")
    assert "name='eth0'" in cyclone_config("eth0")
