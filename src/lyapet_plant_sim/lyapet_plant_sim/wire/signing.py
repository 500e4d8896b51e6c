"""A node's message signing and verification over :mod:`lyapet_plant_sim.wire.auth`.

The tag goes into ``header.frame_id``; the canonical bytes are built from the message's
fields (JointState: the names, position, velocity and effort; TimeReference: time_ref and
source; DiagnosticArray: every status with its key/values), so messages stay plain ROS
messages that ``ros2 topic echo`` shows. Without a key (``auth_key_file`` empty) nothing
is signed or checked and the node says so once at start.

Tags carry the host's real-time clock (``time.time_ns``, the clock that orders runs
across hosts and restarts; never used for the loop's own timing): the signing time of
each message, and the node's start, before which no new writer session is accepted.
"""
from __future__ import annotations

import array
import struct
import sys
import time
from typing import NamedTuple

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState, TimeReference

from lyapet_plant_sim.wire.auth import (
    CLOCK_SKEW_S,
    HANDOVER_S,
    NO_PEER,
    NO_RUN,
    TAG_LENGTH,
    AuthError,
    Key,
    Signer,
    canonical,
    load_key,
    new_session,
)
from lyapet_plant_sim.wire.codec import JointStateLayout, header_stamp_ns, time_to_ns
from lyapet_plant_sim.wire.sync_frame import sync_body
from lyapet_plant_sim.wire.topics import PEERS, Topic
from lyapet_plant_sim.wire.verifier import Verified, Verifier

__all__ = ["MessageAuth", "joint_body", "JointBody", "JointFrames", "status_body",
           "AuthError", "Verified", "TAG_LENGTH", "NO_PEER"]

_SWAP = sys.byteorder == "big"


def _le(values) -> bytes:
    """float64 values as little-endian bytes (an ``array('d')`` field without a copy)."""
    a = values if isinstance(values, array.array) else array.array("d", values)
    if _SWAP:
        a = array.array("d", a)
        a.byteswap()
    return a.tobytes()


_NAMES: dict[tuple, bytes] = {}      # the encoded names of the few joint layouts in use
_NAMES_MAX = 16                       # (names from the wire are attacker-chosen: bounded)
_Q = struct.Struct("<q")


def joint_body(stamp_ns: int, names, position, velocity=b"", effort=b"") -> bytes:
    """Canonical bytes of a JointState (arrays as float64 values or little-endian bytes):
    ``canonical(stamp_ns, names, [position, velocity, effort])``, the names' part cached."""
    key = tuple(names)
    head = _NAMES.get(key)
    if head is None:
        head = canonical(0, key)[_Q.size:]
        if len(_NAMES) < _NAMES_MAX:
            _NAMES[key] = head
    parts = [_Q.pack(stamp_ns), head]
    for v in (position, velocity, effort):
        a = v if isinstance(v, bytes) else _le(v)
        parts += (b"f", _Q.pack(len(a)), a)
    return b"".join(parts)


_FIELDS = ("position", "velocity", "effort")


class JointBody:
    """:func:`joint_body` of the frames of one layout -- these names, their values in
    ``field`` (``position`` for states, ``effort`` for controls) and no other arrays --
    with all but the stamp and the values encoded once (signing and checking a stream of
    them, one per message)."""

    __slots__ = ("_mid", "_end")

    def __init__(self, names, field: str = "position"):
        n, i = len(names), _FIELDS.index(field)
        empty = b"f" + _Q.pack(0)
        self._mid = (canonical(0, list(names))[_Q.size:] + empty * i
                     + b"f" + _Q.pack(8 * n))
        self._end = empty * (len(_FIELDS) - 1 - i)

    def __call__(self, stamp_ns: int, values: bytes) -> bytes:
        """The canonical bytes of the frame of sample time ``stamp_ns`` whose values are
        ``values`` (little-endian float64 bytes)."""
        return b"".join((_Q.pack(stamp_ns), self._mid, values, self._end))


class JointFrames(NamedTuple):
    """How the frames of one JointState stream are read and checked: their ``layout``
    (:class:`~lyapet_plant_sim.wire.codec.JointStateLayout`) and canonical ``body``
    (:class:`JointBody`)."""

    layout: JointStateLayout
    body: JointBody

    @classmethod
    def of(cls, names, field: str = "position", signed: bool = True) -> JointFrames:
        """The frames with these names and values in ``field``, carrying a tag when
        ``signed``."""
        names = list(names)
        return cls(JointStateLayout(names, field, TAG_LENGTH if signed else 0),
                   JointBody(names, field))

    def parts(self, data: bytes) -> tuple[int, bytes, bytes]:
        """``(stamp_ns, tag, canonical body)`` of a frame laid out as :attr:`layout` (one
        :meth:`~lyapet_plant_sim.wire.codec.JointStateLayout.values` accepted): what its
        tag is checked against."""
        layout, stamp = self.layout, header_stamp_ns(data)
        a = layout.offset
        return stamp, layout.frame_id(data), self.body(stamp, data[a:a + 8 * layout.n])

    def read(self, data: bytes) -> tuple[int, bytes, bytes, bytes] | None:
        """``(stamp_ns, tag, values, canonical body)`` of a frame laid out as
        :attr:`layout` (``values``: its little-endian float64 bytes, unchecked), or None
        for any other frame."""
        layout = self.layout
        if not layout.laid_out(data):
            return None
        stamp, a = header_stamp_ns(data), layout.offset
        values = data[a:a + 8 * layout.n]
        return stamp, layout.frame_id(data), values, self.body(stamp, values)


def _body(msg) -> bytes:
    stamp = time_to_ns(msg.header.stamp)
    if isinstance(msg, JointState):
        return joint_body(stamp, msg.name, msg.position, msg.velocity, msg.effort)
    if isinstance(msg, TimeReference):
        return sync_body(stamp, msg.source, time_to_ns(msg.time_ref))
    if isinstance(msg, DiagnosticArray):
        return status_body(stamp, [
            (st.level[0] if isinstance(st.level, bytes) else int(st.level), st.name,
             st.message, st.hardware_id, [(kv.key, kv.value) for kv in st.values])
            for st in msg.status])
    raise TypeError(f"cannot sign a {type(msg).__name__}")


def status_body(stamp_ns: int, statuses) -> bytes:
    """Canonical bytes of a DiagnosticArray from its statuses, each ``(level, name,
    message, hardware_id, [(key, value), ...])``: the strings in order, and the ints the
    number of statuses, then each one's level and number of key/values."""
    strings, ints = [], [len(statuses)]
    for level, name, message, hardware_id, values in statuses:
        ints += (level, len(values))
        strings += (name, message, hardware_id)
        for key, value in values:
            strings += (key, value)
    return canonical(stamp_ns, strings, (), ints)


_ALARMED_KEYS = 8                    # other runs' key ids named in an ERROR, at most


class MessageAuth:
    """Signs what a node publishes and verifies what it takes (one per node).

    Parameters
    ----------
    node : rclpy.node.Node
        For the start-up warning without a key, and its namespace.
    key_file : str
        ``auth_key_file``; empty for none.
    clock_skew : float
        ``auth_clock_skew``: how far a writer's clock may be behind this node's [s].
    run : str
        The run's id (:func:`~lyapet_plant_sim.wire.auth.run_id` of the settings the
        nodes share): every tag carries it, and a message of another run is
        ``foreign_run``.

    Raises
    ------
    ParameterError
        The key file cannot be used (see :func:`~lyapet_plant_sim.wire.auth.load_key`).
    """

    def __init__(self, node, key_file: str, clock_skew: float = CLOCK_SKEW_S,
                 run: str = NO_RUN):
        self.key: Key | None = load_key(key_file) if key_file else None
        self.run = run
        self.started_ns = time.time_ns()                # this run of the node
        self.session = new_session(self.started_ns * 1e-9)
        self.clock_skew = clock_skew
        self._signers: dict[str, Signer] = {}
        self.verifiers: dict[str, Verifier] = {}
        self._alarmed: set[str] = set()
        self._alarmed_ids: dict[str, set[str]] = {}
        self._log = node.get_logger()
        self._ns = node.get_namespace().rstrip("/")
        if self.key is None:
            node.get_logger().warning(
                "auth_key_file is not set: state and control are NOT authenticated (any "
                "node on this domain can steer the loop); lyapet run makes a key per run")

    @property
    def on(self) -> bool:
        """Whether messages are signed and checked."""
        return self.key is not None

    def sign(self, topic: Topic, msg, body: bytes | None = None, peer: str | None = None
             ) -> None:
        """Put the next tag of ``topic`` into ``msg.header.frame_id`` (no-op without a key);
        ``body`` when the caller has the canonical bytes already, ``peer`` the session the
        message answers."""
        if self.key is None:
            return
        msg.header.frame_id = self.tag(topic, _body(msg) if body is None else body, peer)

    def tag(self, topic: Topic, body: bytes, peer: str | None = None) -> str:
        """The next tag of ``topic`` for the canonical bytes ``body``, answering ``peer``
        ("" without a key)."""
        if self.key is None:
            return ""
        return self.tag_bytes(topic, body, peer).decode("ascii")

    def tag_bytes(self, topic: Topic, body: bytes, peer: str | None = None) -> bytes:
        """:meth:`tag` as ASCII bytes (b"" without a key): what a frame carries."""
        if self.key is None:
            return b""
        s = self._signers.get(topic.name)
        if s is None:
            s = self._signers[topic.name] = Signer(self.key, self.signed_name(topic),
                                                   self.session, self.run)
        return s.sign_bytes(body, time.time_ns(), peer or NO_PEER)

    def publish(self, pub, topic: Topic, msg, peer: str | None = None) -> None:
        """Sign ``msg`` (:meth:`sign`) and publish it on ``pub``."""
        self.sign(topic, msg, peer=peer)
        pub.publish(msg)

    def verifier(self, topic: Topic) -> Verifier:
        """The verifier of ``topic`` (made on first use)."""
        v = self.verifiers.get(topic.name)
        if v is None:
            v = self.verifiers[topic.name] = Verifier(
                self.key, self.signed_name(topic), self.started_ns, self.clock_skew,
                self.run, HANDOVER_S if topic.handover else 0.0,
                many=topic.name == PEERS.name)   # every node of the run writes there
        return v

    def signed_name(self, topic: Topic) -> str:
        """The topic name inside the tags: namespaced as the node is (``/car2/state``), so
        that a message of one vehicle replayed on another's topic is a bad signature; the
        global topics (``/clock``, ``/diagnostics``) as they are. Remappings are not
        applied: a relay in between forwards what it got."""
        return topic.name if topic.name.startswith("/") else f"{self._ns}/{topic.name}"

    def verify(self, topic: Topic, msg, body: bytes | None = None, peer: str | None = None
               ) -> Verified | None:
        """What ``msg`` says of its writer (None without a key); ``peer``: the session it
        must answer.

        Raises
        ------
        AuthError
            Unsigned, forged, tampered, replayed, from a superseded second writer, or
            answering another session than ``peer``.
        """
        if self.key is None:
            return None
        return self.verify_tag(topic, msg.header.frame_id, _body(msg) if body is None
                               else body, peer)

    def verify_tag(self, topic: Topic, tag: str | bytes, body: bytes,
                   peer: str | None = None) -> Verified | None:
        """:meth:`verify` from the tag string (or its bytes) and the canonical bytes (a
        message read from its CDR bytes)."""
        if self.key is None:
            return None
        return self.verifier(topic).verify(tag, body, peer)

    def alarm(self, topic: str, e: AuthError) -> str | None:
        """When ``e`` reveals something new -- another run's key on the domain (cross-talk;
        the first 8 key ids, then one line saying that more are counted only), a second
        writer with this run's key, or a live writer answering another session -- log it
        as an ERROR and return the text (for the node's /diagnostics record), else None."""
        text = self._news(topic, e)
        if text is not None:
            self._log.error(text)
        return text

    def _news(self, topic: str, e: AuthError) -> str | None:
        if e.kid:
            return self._first(e.kid, "cross-talk", "keys", topic, lambda: (
                f"cross-talk: messages on '{topic}' signed with another key ({e.kid}): "
                "another lyapet run on this ROS domain? They are rejected, never used"))
        if e.run:
            return self._first(e.run, "foreign run", "configurations", topic, lambda: (
                f"foreign run: messages on '{topic}' signed with this run's key by a run of "
                f"another configuration (run {e.run}, this one is {self.run}): another run "
                "shares the key file. They are refused (foreign_run), never used"))
        if e.conflict and e.session not in self._alarmed:
            self._alarmed.add(e.session)
            current = self.verifiers[topic].current if topic in self.verifiers else "?"
            if e.kind == "second_session":
                return (f"two writers with this run's key on '{topic}' (sessions {e.session}"
                        f" and {current}): two live runs of one configuration with one key "
                        "file on this domain?")
            return (f"a live writer with this run's key on '{topic}' answers another "
                    f"session ({e}): two live runs with one key file on this domain?")
        return None

    def _first(self, name: str, head: str, what: str, topic: str, text) -> str | None:
        """``text()`` for each of the first few other keys or configurations seen (8 of
        each), then one line saying that more are counted only; None after that."""
        seen = self._alarmed_ids.setdefault(what, set())
        if name in seen or len(seen) > _ALARMED_KEYS:
            return None
        seen.add(name)
        if len(seen) > _ALARMED_KEYS:
            return (f"{head}: more than {_ALARMED_KEYS} other {what} seen on '{topic}': "
                    "further ones are counted, not logged")
        return text()

    def stats(self) -> dict:
        """``authenticated``, this node's session, rejections by topic and kind, other
        runs' keys seen (cross-talk) and superseded sessions still sending."""
        vs = list(self.verifiers.values())
        foreign: dict[str, int] = {}
        runs: dict[str, int] = {}
        for v in vs:
            for k, n in v.foreign_keys.items():
                foreign[k] = foreign.get(k, 0) + n
            for k, n in v.foreign_runs.items():
                runs[k] = runs.get(k, 0) + n
        return {"authenticated": self.on, "session": self.session,
                "rejected": {name: dict(v.rejected) for name, v in self.verifiers.items()
                             if v.rejected},
                "foreign_keys": foreign, "run": self.run, "foreign_runs": runs,
                "second_sessions": sorted({s for v in vs for s in v.second_sessions})}
