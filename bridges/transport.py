"""Message transports for the G1 wire: Cyclone DDS (what the robot speaks) and Zenoh (same bytes, for links
where DDS is a poor fit: Wi-Fi, across subnets, through a Zenoh router or zenoh-bridge-dds).

Both carry the unitree_hg messages on the same names (``rt/lowcmd``, ``rt/lowstate``); Zenoh carries the
CDR bytes DDS would put on the wire. Defaults:

* DDS on the one interface asked for (``lo`` by default) with multicast discovery, as Unitree's SDK
  configures Cyclone on ``lo`` (so an unmodified SDK process meets ours); ``discovery="unicast"`` is the
  fallback for kernels whose ``lo`` drops multicast (fixed peers; it cannot meet the SDK's default). Cyclone
  11.0.1 binds its receive sockets to the wildcard address whatever its configuration (ddsi_udp.c: the
  unicast and multicast receive sockets are created with ``bind_to_any``), so with our own profile each
  such socket is bound to the interface's device afterwards (``SO_BINDTODEVICE``): it then takes packets
  from that interface only (``ss`` shows ``0.0.0.0%lo:PORT``). The transmit socket is bound to the
  interface's address by Cyclone itself.
* Zenoh with scouting off and explicit endpoints (no socket on a wildcard address).

Two levels: ``publisher`` / ``subscribe`` take and give IDL objects (tests, tools, SDK interop);
``publisher_bytes`` / ``subscribe_latest_bytes`` take and give the serialized samples themselves (CDR,
encapsulation header included: exactly what ``type_.serialize()`` gives and what Unitree's SDK sends),
for the codecs of ``bridges.unitree_hg`` on the hot path, with no IDL object built on either side.
``subscribe_writers_bytes`` gives every sample with the writer that sent it (the virtual G1's arbitration
between writers, the runtime's watch for a foreign commander).
"""

from __future__ import annotations

import itertools
import os
import socket
import sys
import uuid
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal, Protocol

from gvhc.runtime.errors import BridgeError, ConfigError

Mode = Literal["peer", "client"]
Discovery = Literal["multicast", "unicast"]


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


class WriterSamples(Protocol):
    """Every sample of a subscription with the writer that sent it, oldest first (up to a depth per take)."""

    count: int  # samples with data taken so far
    invalid: int  # DDS samples without data skipped; Zenoh: 0

    def take(self) -> list[tuple[Hashable, bytes]]:
        """(writer, serialized sample) for each sample since the last take; writer: a key, equal for samples
        of the same writer (DDS: its publication handle; Zenoh: its source id, or one key for all senders that
        attach none)."""
        ...

    def identity(self, writer: Hashable) -> str:
        """A readable, stable name of a writer: ``dds:<writer GUID>``, ``zenoh:<session id>/<entity id>``, or
        ``zenoh:unidentified ...``. The first call for a DDS writer asks Cyclone (~20-100 us): cached after."""
        ...


class Transport(Protocol):
    def publisher(self, topic: str, type_: type) -> Callable[[Any], None]: ...
    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest: ...

    def publisher_bytes(self, topic: str, type_: type) -> Callable[[bytes | memoryview], None]:
        """Publish samples of type_ already serialized (the CDR bytes, header included, a whole number of
        4-byte words). The bytes are copied before the call returns, so a reused buffer may be passed."""
        ...

    def subscribe_latest_bytes(self, topic: str, type_: type, *, foreign_only: bool = False) -> LatestBytes: ...

    def subscribe_writers_bytes(self, topic: str, type_: type, *, foreign_only: bool = False,
                                depth: int = 16) -> WriterSamples:
        """Samples kept per take: depth (a keyless topic has one instance, so several writers share it)."""
        ...

    def close(self) -> None: ...


# -- Cyclone DDS ----------------------------------------------------------------------------------------

def cyclone_config(interface: str = "lo", peers: tuple[str, ...] = ("127.0.0.1",), *,
                   discovery: Discovery = "multicast") -> str:
    """CYCLONEDDS_URI XML for one interface. multicast: the interface as Unitree's SDK names it (multicast
    as the OS reports it: Cyclone takes ``lo`` as multicast-capable; ephemeral unicast ports), which meets
    an SDK process with its default configuration. unicast: no multicast, explicit peers and participant
    indices (for a kernel whose ``lo`` drops multicast; it cannot meet the SDK's default)."""
    if discovery == "unicast":
        peer_xml = "".join(f"<Peer address='{p}'/>" for p in peers)
        return (f"<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='{interface}'/>"
                "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
                "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>50</MaxAutoParticipantIndex>"
                f"<Peers>{peer_xml}</Peers></Discovery></Domain></CycloneDDS>")
    if discovery != "multicast":
        raise ConfigError(f"DDS discovery {discovery!r}: expected 'multicast' or 'unicast'")
    return (f"<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='{interface}' "
            "priority='default' multicast='default'/></Interfaces></General></Domain></CycloneDDS>")


def socket_fds() -> dict[int, str]:
    """This process's socket descriptors and their inodes (``socket:[N]``); empty where there is no /proc."""
    try:
        names = os.listdir("/proc/self/fd")
    except OSError:
        return {}
    out = {}
    for name in names:
        try:
            link = os.readlink(f"/proc/self/fd/{name}")
        except OSError:  # closed meanwhile (the listing's own descriptor, another thread's)
            continue
        if link.startswith("socket:"):
            out[int(name)] = link
    return out


def confine_to_device(fd: int, device: str) -> str | None:
    """Bind a UDP socket that listens on the wildcard address to one network device, so that it takes
    packets arriving on that device only. Returns ``host%device:port``, or None for any other socket.
    Raises OSError when the OS refuses (before Linux 5.7 it needs CAP_NET_RAW)."""
    s = socket.socket(fileno=os.dup(fd))  # a duplicate: closing it leaves Cyclone's descriptor open
    try:
        if s.type != socket.SOCK_DGRAM or s.family not in (socket.AF_INET, socket.AF_INET6):
            return None
        host, port = s.getsockname()[:2]
        if host not in ("0.0.0.0", "::"):
            return None
        s.setsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, device.encode())
        return f"{host}%{device}:{port}"
    finally:
        s.close()


def _confine_new_sockets(before: dict[int, str], device: str) -> tuple[list[str], list[str]]:
    """Confine the wildcard UDP sockets opened since ``before`` (Cyclone's, when called around the
    creation of a participant) to device: (confined addresses, errors)."""
    confined, errors = [], []
    for fd, inode in socket_fds().items():
        if before.get(fd) == inode:
            continue
        try:
            where = confine_to_device(fd, device)
        except OSError as e:
            errors.append(f"fd {fd}: {e}")
            continue
        if where is not None:
            confined.append(where)
    return confined, errors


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


def _guid_of_endpoint(key: bytes, *_rest) -> uuid.UUID:
    return uuid.UUID(bytes=key)  # an endpoint's key is its GUID


def _no_qos(_cqos) -> None:
    return None


class _DdsWriterSamples:
    """Every valid sample of a DDS reader with its writer's publication handle (from the SampleInfo that
    ``ddspy_take`` returns with each serialized sample: no decoding). Samples without data are counted in
    ``invalid``; which writer left cannot be read from them (Cyclone hands over the handle of the instance's
    last writer), so a writer that went away is known by its silence."""

    def __init__(self, reader, topic: str, depth: int) -> None:
        from cyclonedds._clayer import ddspy_get_matched_publication_data, ddspy_take
        from cyclonedds.core import InstanceState, SampleState, ViewState

        self._reader = reader
        self._topic = topic
        self._take = ddspy_take
        self._matched = ddspy_get_matched_publication_data
        self._mask = SampleState.Any | ViewState.Any | InstanceState.Any
        self._depth = depth
        self._names: dict[Hashable, str] = {}
        self.count = 0
        self.invalid = 0

    def take(self) -> list[tuple[Hashable, bytes]]:
        got = self._take(self._reader._ref, self._mask, self._depth)
        if type(got) is int:
            raise BridgeError(f"DDS: taking from {self._topic} failed with code {got}")
        out: list[tuple[Hashable, bytes]] = []
        for data, info in got:
            if info.valid_data:
                out.append((info.publication_handle, data))
            else:
                self.invalid += 1
        self.count += len(out)
        return out

    def identity(self, writer: Hashable) -> str:
        name = self._names.get(writer)
        if name is not None:
            return name
        # the writer's discovery data, as DataReader.get_matched_publication_data asks for it, but only its
        # GUID built from it (the binding's own QoS conversion costs ~0.3-0.6 ms; this ~20-100 us)
        guid = self._matched(self._reader._ref, writer, _guid_of_endpoint, _no_qos)
        if guid is None:  # no longer matched (it went away): named by its handle, not cached
            return f"dds:publication handle {writer}"
        name = self._names[writer] = f"dds:{guid}"
        return name


class DdsTransport:
    """One DomainParticipant; writers reliable keep-last-1 (compatible with any reader), readers best-effort
    keep-last-1 (compatible with any writer, and never queue stale states).

    With our own profile (no CYCLONEDDS_URI of the user's) the participant's wildcard receive sockets are
    bound to the interface's device: ``confined`` lists them (``0.0.0.0%lo:PORT``); where the OS refuses,
    one line on stderr says so and the sockets stay open to every interface."""

    def __init__(self, domain: int = 0, interface: str = "lo", *, discovery: Discovery = "multicast") -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import DomainParticipant

        profile = cyclone_config(interface, discovery=discovery)
        # a user's own Cyclone config wins (we then do not know which interfaces it names: nothing confined)
        ours = os.environ.setdefault("CYCLONEDDS_URI", profile) == profile
        before = socket_fds()
        try:
            self._dp = DomainParticipant(domain)
        except Exception as e:  # cyclonedds raises DDSException with a numeric code
            raise BridgeError(f"DDS: cannot join domain {domain} on interface {interface!r}: {e}") from None
        self.confined: list[str] = []
        if ours:
            self.confined, errors = _confine_new_sockets(before, interface)
            if errors:
                print(f"DDS: could not bind the receive sockets to interface {interface!r} ({'; '.join(errors)}): "
                      "they take packets from every interface", file=sys.stderr, flush=True)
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

    def subscribe_writers_bytes(self, topic: str, type_: type, *, foreign_only: bool = False,
                                depth: int = 16) -> WriterSamples:
        return _DdsWriterSamples(self._data_reader(topic, type_, foreign_only, depth), topic, depth)

    def _reader(self, topic: str, type_: type, foreign_only: bool) -> _DdsLatestBytes:
        return _DdsLatestBytes(self._data_reader(topic, type_, foreign_only, 1), topic)

    def _data_reader(self, topic: str, type_: type, foreign_only: bool, depth: int):
        from cyclonedds.core import Qos
        from cyclonedds.sub import DataReader

        P = self._Policy
        qos = self._rqos
        if foreign_only or depth != 1:
            qos = Qos(P.Reliability.BestEffort, P.History.KeepLast(depth),
                      *((P.IgnoreLocal.Participant,) if foreign_only else ()))
        return DataReader(self._dp, self._topic(topic, type_), qos=qos)

    def close(self) -> None:
        """Deletes the participant now, and with it every reader and writer of it (Cyclone deletes an
        entity's children): peers learn at once that our writers are gone (a sample without data), not
        when our lease expires (10 s). The binding alone deletes an entity only with its last Python
        reference, which for a participant its readers and writers hold until the interpreter exits."""
        self._topics.clear()
        dp, self._dp = self._dp, None
        if dp is not None:
            dp.__del__()  # the binding's own deletion (unregisters it, then dds_delete); idempotent


# -- Zenoh ------------------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class ZenohEndpoints:
    """credentials: a file of ``user:password`` lines (plain or sha256 passwords, zenoh's format): the
    session then admits only peers that authenticate as one of them, and presents the first as its own."""

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    credentials: Path | None = None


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
    if ep.credentials is not None:
        user, password = _first_credentials(Path(ep.credentials))
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password,
                                                               "dictionary_file": str(Path(ep.credentials))}))
    return conf


def _first_credentials(path: Path) -> tuple[str, str]:
    """(user, password) of the first ``user:password`` line of a zenoh credentials file; one line errors."""
    try:
        lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the credentials file ({e.strerror})") from None
    for i, ln in enumerate(lines):
        if ":" not in ln or not ln.split(":", 1)[0] or not ln.split(":", 1)[1]:
            raise ConfigError(f"{path}: line {i + 1}: expected user:password")
    if not lines:
        raise ConfigError(f"{path}: no user:password line")
    user, password = lines[0].split(":", 1)
    return user, password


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


ZENOH_UNIDENTIFIED = "zenoh:unidentified (a sender that attaches no source info; several such are one)"


def _zenoh_source(sample) -> str:
    si = sample.source_info
    if si is None:
        return ZENOH_UNIDENTIFIED
    gid = si.source_id
    return f"zenoh:{gid.zid}/{gid.eid}"


class _ZenohWriterSamples:
    """Zenoh samples with their sender: a sample's source info (session id and entity id of the publisher)
    when the sender attached it, as this module's publishers do; Zenoh attaches none by itself, so other
    senders cannot be told apart (one ``ZENOH_UNIDENTIFIED`` writer)."""

    invalid = 0

    def __init__(self, subscriber) -> None:
        self._sub = subscriber
        self.count = 0

    def take(self) -> list[tuple[Hashable, bytes]]:
        out: list[tuple[Hashable, bytes]] = []
        while True:
            s = self._sub.try_recv()
            if s is None:
                break
            out.append((_zenoh_source(s), s.payload.to_bytes()))
        self.count += len(out)
        return out

    def identity(self, writer: Hashable) -> str:
        return str(writer)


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
        put = self._declare_publisher(topic)
        return lambda msg: put(msg.serialize())

    def publisher_bytes(self, topic: str, type_: type) -> Callable[[bytes | memoryview], None]:
        # put takes bytes or bytearray, not a memoryview: bytes() copies a codec's view once (and is free
        # on a bytes object); zenoh then owns its payload, so the codec may reuse its buffer at once
        put = self._declare_publisher(topic)
        return lambda data: put(bytes(data))

    def _declare_publisher(self, topic: str) -> Callable[[bytes], None]:
        """A put that attaches the publisher's source info (its id, a sequence number), so that a receiver
        can tell this writer from others (~0.1 us a put)."""
        import zenoh

        pub = self._session.declare_publisher(topic, congestion_control=zenoh.CongestionControl.DROP,
                                              express=True)
        self._decl.append(pub)
        gid, sn, SourceInfo = pub.id, itertools.count(1), zenoh.SourceInfo
        return lambda data: pub.put(data, source_info=SourceInfo(gid, next(sn)))

    def subscribe(self, topic: str, type_: type, *, foreign_only: bool = False) -> Latest:
        return _ZenohLatest(self.subscribe_latest_bytes(topic, type_, foreign_only=foreign_only), type_)

    def subscribe_latest_bytes(self, topic: str, type_: type, *, foreign_only: bool = False) -> LatestBytes:
        import zenoh

        origin = zenoh.Locality.REMOTE if foreign_only else zenoh.Locality.ANY
        sub = self._session.declare_subscriber(topic, zenoh.handlers.RingChannel(4), allowed_origin=origin)
        self._decl.append(sub)
        return _ZenohLatestBytes(sub)

    def subscribe_writers_bytes(self, topic: str, type_: type, *, foreign_only: bool = False,
                                depth: int = 16) -> WriterSamples:
        import zenoh

        origin = zenoh.Locality.REMOTE if foreign_only else zenoh.Locality.ANY
        sub = self._session.declare_subscriber(topic, zenoh.handlers.RingChannel(depth), allowed_origin=origin)
        self._decl.append(sub)
        return _ZenohWriterSamples(sub)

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
                   listen: tuple[str, ...] = (), connect: tuple[str, ...] = (),
                   discovery: Discovery = "multicast") -> Transport:
    if kind == "dds":
        return DdsTransport(domain, interface, discovery=discovery)
    if kind == "zenoh":
        return ZenohTransport(ZenohEndpoints(zenoh_mode, listen, connect))
    raise ConfigError(f"transport {kind!r}: expected 'dds' or 'zenoh'")
