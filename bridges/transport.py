"""Message transports for the G1 wire: Cyclone DDS (what the robot speaks) and Zenoh (same bytes, for links
where DDS is a poor fit: Wi-Fi, across subnets, through a Zenoh router or zenoh-bridge-dds).

Both carry the unitree_hg messages on the same names (``rt/lowcmd``, ``rt/lowstate``); Zenoh carries the
CDR bytes DDS would put on the wire. Loopback-safe defaults: DDS with unicast discovery on ``lo``
(multicast does not work there), Zenoh with scouting off and explicit endpoints.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable, Literal, Protocol

from gvhc_runtime.errors import BridgeError, ConfigError

Mode = Literal["peer", "client"]


class Latest(Protocol):
    """The newest sample of a subscription."""

    count: int  # samples received so far

    def take(self) -> Any | None:
        """The newest sample since the last take, or None."""
        ...


class Transport(Protocol):
    def publisher(self, topic: str, type_: type) -> Callable[[Any], None]: ...
    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest: ...
    def close(self) -> None: ...


# -- Cyclone DDS ----------------------------------------------------------------------------------------

def cyclone_config(interface: str = "lo", peers: tuple[str, ...] = ("127.0.0.1",)) -> str:
    """CYCLONEDDS_URI XML: the given interface; on loopback, no multicast and explicit unicast peers."""
    if interface == "lo":
        peer_xml = "".join(f"<Peer address='{p}'/>" for p in peers)
        return ("<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
                "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
                f"<MaxAutoParticipantIndex>50</MaxAutoParticipantIndex><Peers>{peer_xml}</Peers></Discovery>"
                "</Domain></CycloneDDS>")
    return (f"<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='{interface}'/>"
            "</Interfaces></General></Domain></CycloneDDS>")



class _DdsLatest:
    def __init__(self, reader) -> None:
        self._reader = reader
        self.count = 0

    def take(self) -> Any | None:
        samples = self._reader.take(N=16)
        if not samples:
            return None
        self.count += len(samples)
        return samples[-1]


class DdsTransport:
    """One DomainParticipant; writers reliable keep-last-1 (compatible with any reader), readers best-effort
    keep-last-1 (compatible with any writer, and never queue stale states)."""

    def __init__(self, domain: int = 0, interface: str = "lo") -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import DomainParticipant

        if "CYCLONEDDS_URI" not in os.environ:  # a user's own Cyclone config wins
            os.environ["CYCLONEDDS_URI"] = cyclone_config(interface)
        try:
            self._dp = DomainParticipant(domain)
        except Exception as e:  # cyclonedds raises DDSException with a numeric code
            raise BridgeError(f"DDS: cannot join domain {domain} on interface {interface!r}: {e}") from None
        self._Policy = Policy
        self._wqos = Qos(Policy.Reliability.Reliable(max_blocking_time=0), Policy.History.KeepLast(1))
        self._rqos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1))
        self._topics: dict[str, Any] = {}

    def _topic(self, name: str, type_: type):
        from cyclonedds.topic import Topic

        if name not in self._topics:
            self._topics[name] = Topic(self._dp, name, type_)
        return self._topics[name]

    def publisher(self, topic: str, type_: type) -> Callable[[Any], None]:
        from cyclonedds.pub import DataWriter

        return DataWriter(self._dp, self._topic(topic, type_), qos=self._wqos).write

    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest:
        from cyclonedds.core import Qos
        from cyclonedds.sub import DataReader

        qos = self._rqos
        if foreign_only:
            qos = Qos(self._Policy.Reliability.BestEffort, self._Policy.History.KeepLast(1),
                      self._Policy.IgnoreLocal.Participant)
        return _DdsLatest(DataReader(self._dp, self._topic(topic, type_), qos=qos))

    def close(self) -> None:
        self._topics.clear()
        self._dp = None


# -- Zenoh ------------------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class ZenohEndpoints:
    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()


def zenoh_config(ep: ZenohEndpoints):
    import json

    import zenoh

    if ep.mode not in ("peer", "client"):
        raise ConfigError(f"zenoh mode {ep.mode!r}: expected 'peer' or 'client'")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(ep.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(ep.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(ep.connect)))
    return conf


class _ZenohLatest:
    """Samples wait in a Rust-side ring (newest kept); taking them needs no Python callback, so reception
    never waits for the GIL (a busy Python thread would delay a callback by up to 5 ms)."""

    def __init__(self, subscriber, type_: type) -> None:
        self._sub = subscriber
        self._type = type_
        self.count = 0

    def take(self) -> Any | None:
        last = None
        while True:
            s = self._sub.try_recv()
            if s is None:
                break
            last = s
            self.count += 1
        return None if last is None else self._type.deserialize(last.payload.to_bytes())


class ZenohTransport:
    """A Zenoh session; messages as their CDR bytes on keys named like the DDS topics."""

    def __init__(self, endpoints: ZenohEndpoints) -> None:
        import zenoh

        try:
            self._session = zenoh.open(zenoh_config(endpoints))
        except Exception as e:  # zenoh.ZError on a bad endpoint or a port in use
            raise BridgeError(f"Zenoh: cannot open a {endpoints.mode} session listening on {list(endpoints.listen)} "
                              f"and connecting to {list(endpoints.connect)}: {e}") from None
        self._decl: list = []

    def publisher(self, topic: str, type_: type) -> Callable[[Any], None]:
        import zenoh

        pub = self._session.declare_publisher(topic, congestion_control=zenoh.CongestionControl.DROP,
                                              express=True)
        self._decl.append(pub)
        return lambda msg: pub.put(msg.serialize())

    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest:
        import zenoh

        origin = zenoh.Locality.REMOTE if foreign_only else zenoh.Locality.ANY
        sub = self._session.declare_subscriber(topic, zenoh.handlers.RingChannel(4), allowed_origin=origin)
        self._decl.append(sub)
        return _ZenohLatest(sub, type_)

    def put_bytes(self, key: str, payload: bytes) -> None:
        self._session.put(key, payload)

    def subscribe_bytes(self, key: str, callback: Callable[[bytes], None]) -> None:
        self._decl.append(self._session.declare_subscriber(key, lambda s: callback(s.payload.to_bytes())))

    def close(self) -> None:
        for d in self._decl:
            try:
                d.undeclare()
            except Exception:  # already closed with the session
                pass
        self._decl.clear()
        self._session.close()


def open_transport(kind: str, *, domain: int = 0, interface: str = "lo", zenoh_mode: Mode = "peer",
                   listen: tuple[str, ...] = (), connect: tuple[str, ...] = ()) -> Transport:
    if kind == "dds":
        return DdsTransport(domain, interface)
    if kind == "zenoh":
        return ZenohTransport(ZenohEndpoints(zenoh_mode, listen, connect))
    raise ConfigError(f"transport {kind!r}: expected 'dds' or 'zenoh'")
