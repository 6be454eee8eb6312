"""Message transports for the G1 wire: Cyclone DDS (what the robot speaks) and Zenoh (same bytes, for links
where DDS is a poor fit: Wi-Fi, across subnets, through a Zenoh router or zenoh-bridge-dds).

Both carry the unitree_hg messages on the same names (``rt/lowcmd``, ``rt/lowstate``); Zenoh carries the
CDR bytes DDS would put on the wire. Loopback-safe defaults: DDS with unicast discovery on ``lo``
(multicast does not work there), Zenoh with scouting off and explicit endpoints.

Two levels: ``publisher`` / ``subscribe`` take and give IDL objects (tests, tools, SDK interop);
``publisher_bytes`` / ``subscribe_latest_bytes`` take and give the serialized samples themselves (CDR,
encapsulation header included: exactly what ``type_.serialize()`` gives and what Unitree's SDK sends),
for the codecs of ``bridges.unitree_hg`` on the hot path, with no IDL object built on either side.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable, Literal, Protocol

from gvhc_runtime.errors import BridgeError, ConfigError

Mode = Literal["peer", "client"]


class Latest(Protocol):
    """The newest sample of a subscription."""

    count: int  # samples received so far (with data)
    invalid: int  # DDS samples without data skipped (the sender's writer or participant went away); Zenoh: 0

    def take(self) -> Any | None:
        """The newest sample since the last take, or None."""
        ...


class LatestBytes(Protocol):
    """The newest serialized sample of a subscription, as received (CDR with its encapsulation header)."""

    count: int
    invalid: int

    def take(self) -> bytes | None:
        """The newest sample's bytes since the last take, or None."""
        ...


class Transport(Protocol):
    def publisher(self, topic: str, type_: type) -> Callable[[Any], None]: ...
    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest: ...

    def publisher_bytes(self, topic: str, type_: type) -> Callable[[bytes | memoryview], None]:
        """Publish samples of type_ already serialized (the CDR bytes, header included, a whole number of
        4-byte words). The bytes are copied before the call returns, so a reused buffer may be passed."""
        ...

    def subscribe_latest_bytes(self, topic: str, type_: type, *, foreign_only: bool = False) -> LatestBytes: ...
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


class _DdsLatestBytes:
    """The newest valid serialized sample of a DDS reader, no IDL object built. cyclonedds' DataReader.take
    is ``ddspy_take`` (serialized samples and their SampleInfo) followed by the type's deserialize for each
    sample; this is the first half only.

    Cyclone also delivers samples without data ("invalid samples": the instance's state changed because its
    writer was deleted, or its participant left or lost its lease; ``DataReader.take`` wraps them in an
    ``InvalidSample``). They carry no message: skipped and counted in ``invalid``, as Unitree's SDK skips
    them. A sample with data is kept whatever its instance state (a write-dispose still carries a message).
    """

    def __init__(self, reader, topic: str) -> None:
        from cyclonedds._clayer import ddspy_take
        from cyclonedds.core import InstanceState, SampleState, ViewState

        self._reader = reader  # holds the entity: it is deleted with its last Python reference
        self._topic = topic
        self._take = ddspy_take
        self._mask = SampleState.Any | ViewState.Any | InstanceState.Any  # what DataReader.take asks for
        self.count = 0
        self.invalid = 0
        self.info = None  # SampleInfo of the last sample returned

    def take(self) -> bytes | None:
        got = self._take(self._reader._ref, self._mask, 16)
        if type(got) is int:  # a DDS return code
            raise BridgeError(f"DDS: taking from {self._topic} failed with code {got}")
        newest = None
        for data, info in got:
            if info.valid_data:
                newest = data
                self.info = info
                self.count += 1
            else:
                self.invalid += 1
        return newest


class _DdsLatest:
    """The newest valid sample as an IDL object: only that one is deserialized."""

    def __init__(self, raw: _DdsLatestBytes, type_: type) -> None:
        self._raw = raw
        self._type = type_

    @property
    def count(self) -> int:
        return self._raw.count

    @property
    def invalid(self) -> int:
        return self._raw.invalid

    def take(self) -> Any | None:
        data = self._raw.take()
        if data is None:
            return None
        msg = self._type.deserialize(data)
        msg.sample_info = self._raw.info  # as DataReader.take annotates its samples
        return msg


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

    def publisher_bytes(self, topic: str, type_: type) -> Callable[[bytes | memoryview], None]:
        """A writer of type_ (so discovery, type matching and QoS are those of ``publisher``) fed the
        serialized sample directly: ``DataWriter.write`` is ``sample.serialize()`` then ``ddspy_write``;
        this is the second half. ``ddspy_write`` takes any buffer and copies it into Cyclone's sample
        before it returns."""
        from cyclonedds._clayer import ddspy_write
        from cyclonedds.pub import DataWriter

        writer = DataWriter(self._dp, self._topic(topic, type_), qos=self._wqos)

        def write(data: bytes | memoryview) -> None:
            ret = ddspy_write(writer._ref, data)  # the closure holds the writer alive
            if ret < 0:
                raise BridgeError(f"DDS: writing a {len(data)}-byte sample on {topic} failed with code {ret}")

        return write

    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest:
        return _DdsLatest(self._reader(topic, type_, foreign_only), type_)

    def subscribe_latest_bytes(self, topic: str, type_: type, *, foreign_only: bool = False) -> LatestBytes:
        return self._reader(topic, type_, foreign_only)

    def _reader(self, topic: str, type_: type, foreign_only: bool) -> _DdsLatestBytes:
        from cyclonedds.core import Qos
        from cyclonedds.sub import DataReader

        qos = self._rqos
        if foreign_only:
            qos = Qos(self._Policy.Reliability.BestEffort, self._Policy.History.KeepLast(1),
                      self._Policy.IgnoreLocal.Participant)
        return _DdsLatestBytes(DataReader(self._dp, self._topic(topic, type_), qos=qos), topic)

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


class _ZenohLatestBytes:
    """Samples wait in a Rust-side ring (newest kept); taking them needs no Python callback, so reception
    never waits for the GIL (a busy Python thread would delay a callback by up to 5 ms)."""

    invalid = 0  # Zenoh has no sample without data

    def __init__(self, subscriber) -> None:
        self._sub = subscriber
        self.count = 0

    def take(self) -> bytes | None:
        last = None
        while True:
            s = self._sub.try_recv()
            if s is None:
                break
            last = s
            self.count += 1
        return None if last is None else last.payload.to_bytes()


class _ZenohLatest:
    def __init__(self, raw: _ZenohLatestBytes, type_: type) -> None:
        self._raw = raw
        self._type = type_

    @property
    def count(self) -> int:
        return self._raw.count

    invalid = 0

    def take(self) -> Any | None:
        data = self._raw.take()
        return None if data is None else self._type.deserialize(data)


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
        pub = self._declare_publisher(topic)
        return lambda msg: pub.put(msg.serialize())

    def publisher_bytes(self, topic: str, type_: type) -> Callable[[bytes | memoryview], None]:
        # put takes bytes or bytearray, not a memoryview: bytes() copies a codec's view once (and is free
        # on a bytes object); zenoh then owns its payload, so the codec may reuse its buffer at once
        pub = self._declare_publisher(topic)
        return lambda data: pub.put(bytes(data))

    def _declare_publisher(self, topic: str):
        import zenoh

        pub = self._session.declare_publisher(topic, congestion_control=zenoh.CongestionControl.DROP,
                                              express=True)
        self._decl.append(pub)
        return pub

    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest:
        return _ZenohLatest(self.subscribe_latest_bytes(topic, type_, foreign_only=foreign_only), type_)

    def subscribe_latest_bytes(self, topic: str, type_: type, *, foreign_only: bool = False) -> LatestBytes:
        import zenoh

        origin = zenoh.Locality.REMOTE if foreign_only else zenoh.Locality.ANY
        sub = self._session.declare_subscriber(topic, zenoh.handlers.RingChannel(4), allowed_origin=origin)
        self._decl.append(sub)
        return _ZenohLatestBytes(sub)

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
