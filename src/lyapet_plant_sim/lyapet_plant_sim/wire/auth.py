"""Message authentication for state, control and the loop's plumbing (ROS-free).

The PyPI ROS 2 Jazzy stack has no DDS Security (Fast DDS is built without it, so SROS2
cannot be used) and rclpy's message info carries no publisher GID, so lyapet signs its
messages itself, in the spirit of MAVLink 2 message signing:

* a shared secret key per run, read from a file only its owner can read
  (:func:`load_key`; :func:`write_key` makes one);
* every message carries a tag (:class:`Tag`) in a string field (``header.frame_id``)::

      lyapet-hmac2:<kid>:<session>:<time>:<peer>:<mac>

  ``kid`` names the key, ``session`` the writer's run (its start time and 32 random bits,
  fresh at every start), ``time`` the writer's real-time clock when it signed, in
  nanoseconds, strictly increasing over the writer's messages on the topic (the counter
  of the tag), ``peer`` the session the message answers (a control names the plant
  session whose state fired it; zeros: none), and ``mac`` is HMAC-SHA256 (truncated to
  128 bits) over all of these, the topic and a canonical encoding of every field of the
  message (:func:`canonical`) -- never the serialised CDR bytes, whose padding is not
  defined;
* a receiver (:class:`Verifier`) parses the tag as ASCII bytes of a fixed length before
  anything else, and rejects a message as ``unauthenticated`` (no tag),
  ``bad_signature`` (a malformed tag, another key, or a MAC that does not match),
  ``replayed`` (a time not after the last one of its session, or a new session whose
  message was signed before this receiver started, beyond the allowed clock skew: a
  recording of an earlier run), ``second_session`` (a superseded session still sending,
  or a fresh one that started before the one followed: two writers alive) or
  ``other_session`` (a valid message that answers another session than the one asked
  for).

Freshness rests on one assumption about clocks: the hosts' real-time clocks agree to
within the allowed skew (``auth_clock_skew``, 1 s by default; NTP keeps hosts within
milliseconds). A message that opens a new session must have been signed after the
receiver started, less that skew, as MAVLink 2 refuses timestamps older than its clock
allows; within a session the time must increase.

The topic inside the tag is lyapet's logical topic name (``state``, ``control``, ...), so
remapping keeps messages valid, while a message copied from one topic to another is not.
Confidentiality is not provided: messages stay plain and readable.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
import stat
import struct
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from lyapet_plant_sim.core.params import ParameterError

__all__ = ["PREFIX", "Key", "AuthError", "load_key", "write_key", "canonical", "Signer",
           "Verifier", "Verified", "Tag", "parse_tag", "REJECTION_KINDS", "TAG_LENGTH",
           "NO_PEER", "CLOCK_SKEW_S", "new_session"]

PREFIX = "lyapet-hmac2"
REJECTION_KINDS = ("unauthenticated", "bad_signature", "replayed", "second_session",
                   "other_session")
#: the peer field of a message that answers no session
NO_PEER = "0" * 16
#: the default skew allowed between the hosts' real-time clocks [s] (``auth_clock_skew``)
CLOCK_SKEW_S = 1.0
_TAG_HEX = 32                        # HMAC-SHA256 truncated to 128 bits
#: length of the tag string: prefix, kid (8), session (16), time (16), peer (16), mac (32)
TAG_LENGTH = len(PREFIX) + 1 + 8 + 1 + 16 + 1 + 16 + 1 + 16 + 1 + _TAG_HEX
_TAG = re.compile(rb"lyapet-hmac2:([0-9a-f]{8}):([0-9a-f]{16}):([0-9a-f]{16}):"
                  rb"([0-9a-f]{16}):([0-9a-f]{32})")
_HEX16 = re.compile(rb"[0-9a-f]{16}")
_FAMILY = "lyapet-hmac"              # any lyapet tag, of this version or another
_MIN_KEY_BYTES = 16
#: the largest key file read (a key is 64 hex digits; a bigger file is not a key)
_MAX_KEY_BYTES = 4096
_BLOCK = 64                          # SHA-256's block size (RFC 2104's B)
_Q = struct.Struct("<q")
_SESSIONS_KEPT = 64                  # writer sessions remembered per topic
_FOREIGN_KEPT = 16                   # other runs' key ids counted one by one per topic
#: the key of :attr:`Verifier.foreign_keys` that counts the key ids beyond the first ones
OTHER_KEYS = "others"


class AuthError(ValueError):
    """A message that fails authentication; ``kind`` is one of :data:`REJECTION_KINDS`.

    ``conflict`` marks evidence of a second live run with this run's key on the topic:
    a superseded session still sending (``second_session``), or a message signed after
    the receiver started that answers another session (``other_session``).
    """

    def __init__(self, kind: str, detail: str, kid: str = "", session: str = "",
                 conflict: bool = False):
        self.kind, self.kid, self.session, self.conflict = kind, kid, session, conflict
        self.detail = detail
        super().__init__(f"{kind}: {detail}")

    def __reduce__(self):
        return type(self), (self.kind, self.detail, self.kid, self.session, self.conflict)


@dataclass(frozen=True)
class Key:
    """A shared secret and its public id (the first 4 bytes of a hash of it, in hex)."""

    secret: bytes = field(repr=False)
    kid: str = field(init=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kid", hashlib.sha256(b"lyapet-kid\0" + self.secret)
                           .hexdigest()[:8])
        # HMAC (RFC 2104) with the keyed inner and outer states computed once: a tag costs
        # two hash copies instead of a fresh HMAC (a third of the time here)
        k = self.secret if len(self.secret) <= _BLOCK else hashlib.sha256(self.secret).digest()
        k = k.ljust(_BLOCK, b"\0")
        object.__setattr__(self, "_inner", hashlib.sha256(bytes(b ^ 0x36 for b in k)))
        object.__setattr__(self, "_outer", hashlib.sha256(bytes(b ^ 0x5C for b in k)))

    def mac(self, data: bytes) -> str:
        """HMAC-SHA256(secret, data) in hex, truncated to 128 bits."""
        return self.topic_mac(b"").mac(data).decode()

    def topic_mac(self, prefix: bytes) -> _PrefixedMac:
        """The MAC of messages whose bytes all start with ``prefix`` (a topic's name),
        the prefix hashed once."""
        inner = self._inner.copy()
        inner.update(prefix)
        return _PrefixedMac(inner, self._outer)


class _PrefixedMac:
    """HMAC-SHA256 of ``prefix + data``, hex, truncated to 128 bits, with the keyed inner
    state after the prefix computed once (:meth:`Key.topic_mac`)."""

    __slots__ = ("_inner", "_outer")

    def __init__(self, inner, outer):
        self._inner, self._outer = inner, outer

    def mac(self, data: bytes) -> bytes:
        """The MAC of ``prefix + data`` as 32 ASCII hex digits."""
        inner = self._inner.copy()
        inner.update(data)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.hexdigest()[:_TAG_HEX].encode("ascii")


def load_key(path: str | os.PathLike, name: str = "auth_key_file") -> Key:
    """The key in the file ``path`` (its bytes, surrounding whitespace stripped).

    Raises
    ------
    ParameterError
        Named ``name``: the file is missing, not a regular file, readable or writable by
        group or others, or holds fewer than 16 bytes or more than 4096.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as e:
        raise ParameterError(name, str(path), f"a readable key file ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ParameterError(name, str(path), "a regular file holding the key")
    if st.st_mode & 0o077:
        raise ParameterError(name, str(path), f"a key file only its owner can read or write "
                             f"(mode {stat.S_IMODE(st.st_mode):04o}; chmod 600 it)")
    if st.st_size > _MAX_KEY_BYTES:
        raise ParameterError(name, str(path), f"a key file of at most {_MAX_KEY_BYTES} bytes "
                             f"(this one has {st.st_size})")
    try:
        with p.open("rb") as f:
            secret = f.read(_MAX_KEY_BYTES + 1).strip()
    except OSError as e:
        raise ParameterError(name, str(path), f"a readable key file ({e.strerror})") from None
    if len(secret) < _MIN_KEY_BYTES:
        raise ParameterError(name, str(path), f"a key of at least {_MIN_KEY_BYTES} bytes "
                             f"(this one has {len(secret)})")
    return Key(secret)


def write_key(path: str | os.PathLike) -> Key:
    """Write a fresh random key (64 hex digits) to ``path``, readable by its owner only."""
    text = secrets.token_hex(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text + "\n")
    return Key(text.encode())


def canonical(stamp_ns: int, strings: Iterable[str] = (), arrays: Iterable[bytes] = (),
              ints: Iterable[int] = ()) -> bytes:
    """The bytes a tag covers: every field of a message, each with its length, in a fixed
    order (the stamp, then the strings, the float64 arrays as little-endian bytes and the
    integers), so that no two different messages encode alike."""
    parts = [_Q.pack(stamp_ns)]
    for s in strings:
        b = s.encode()
        parts += (b"s", _Q.pack(len(b)), b)
    for a in arrays:
        parts += (b"f", _Q.pack(len(a)), a)
    for i in ints:
        parts += (b"i", _Q.pack(i))
    return b"".join(parts)


def new_session(now_s: float) -> str:
    """A writer session id: 8 hex digits of its start time ``now_s`` (whole seconds of the
    host's real-time clock, the one clock that orders runs of a node across restarts) and
    8 random ones. A verifier refuses a session that started before the one it follows."""
    return f"{int(now_s) & 0xFFFFFFFF:08x}{secrets.token_hex(4)}"


def _started(session: str) -> int:
    return int(session[:8], 16)


def _mac(key: Key, topic: str, head: bytes, body: bytes) -> bytes:
    return key.topic_mac(topic.encode() + b"\0").mac(head + b"\0" + body)


# where the fields of a tag sit (the tag is of fixed length: its fields are sliced, not split)
_KID = slice(len(PREFIX) + 1, len(PREFIX) + 9)
_SESSION = slice(_KID.stop + 1, _KID.stop + 17)
_TIME = slice(_SESSION.stop + 1, _SESSION.stop + 17)
_PEER = slice(_TIME.stop + 1, _TIME.stop + 17)
_HEAD_END = _PEER.stop


class Tag(NamedTuple):
    """A parsed tag (see the module docstring); ``head`` is everything the MAC follows."""

    kid: str
    session: str
    time_ns: int
    peer: str
    mac: bytes
    head: bytes


def parse_tag(tag: str | bytes) -> Tag:
    """The fields of a tag string, read as ASCII bytes of exactly :data:`TAG_LENGTH`
    (the length is checked before anything is split or decoded).

    Raises
    ------
    AuthError
        ``unauthenticated`` when there is no lyapet tag, ``bad_signature`` when the tag
        is malformed (wrong length, not ASCII, not lowercase hex where hex belongs).
    """
    family = tag[:len(_FAMILY)]
    if family not in (_FAMILY, _FAMILY.encode()):
        raise AuthError("unauthenticated", f"no {PREFIX} tag in {tag[:40]!r}")
    if len(tag) != TAG_LENGTH:
        raise AuthError("bad_signature", f"a malformed tag ({len(tag)} characters, not "
                        f"{TAG_LENGTH})")
    if isinstance(tag, str):
        if not tag.isascii():
            raise AuthError("bad_signature", "a malformed tag (not ASCII)")
        tag = tag.encode("ascii")
    if _TAG.fullmatch(tag) is None:
        raise AuthError("bad_signature", f"a malformed tag ({tag[:40]!r}...)")
    return Tag(tag[_KID].decode(), tag[_SESSION].decode(), int(tag[_TIME], 16),
               tag[_PEER].decode(), tag[_HEAD_END + 1:], tag[:_HEAD_END])


class Signer:
    """Signs the messages one writer publishes on one topic (see the module docstring).

    Parameters
    ----------
    key : Key
        The run's key.
    topic : str
        lyapet's logical topic name.
    session : str
        The writer's session id (16 hex digits).
    """

    def __init__(self, key: Key, topic: str, session: str):
        if len(session) != 16:
            raise ValueError("a session id has 16 hex digits")
        self.key, self.topic, self.session = key, topic, session
        self.last_ns = 0                 # the time field of the last message signed
        self._head = f"{PREFIX}:{key.kid}:{session}:".encode("ascii")
        self._mac = key.topic_mac(topic.encode() + b"\0")
        self._peers: dict[str, bytes] = {}           # the peers answered, as bytes

    def sign(self, body: bytes, now_ns: int, peer: str = NO_PEER) -> str:
        """The tag string for the next message with canonical bytes ``body``, signed at
        ``now_ns`` (the real-time clock; the tag's time never repeats nor goes back),
        answering the session ``peer``."""
        return self.sign_bytes(body, now_ns, peer).decode("ascii")

    def sign_bytes(self, body: bytes, now_ns: int, peer: str = NO_PEER) -> bytes:
        """:meth:`sign` as the ASCII bytes of the tag (what a frame carries)."""
        p = self._peers.get(peer)
        if p is None:
            if len(peer) != 16 or not peer.isascii():
                raise ValueError("a peer session id has 16 hex digits")
            p = peer.encode("ascii")
            if len(self._peers) < _SESSIONS_KEPT:
                self._peers[peer] = p
        self.last_ns = t = max(self.last_ns + 1, now_ns)
        head = b"%s%016x:%s" % (self._head, t, p)
        return b"%s:%s" % (head, self._mac.mac(head + b"\0" + body))


class Verified(NamedTuple):
    """What an authentic message says of itself: its writer's session, when it was
    signed (ns of the writer's real-time clock) and the session it answers."""

    session: str
    time_ns: int
    peer: str


@dataclass
class _Session:
    last_ns: int         # the time of the last message accepted
    superseded: bool = False


class _Current(NamedTuple):
    """What the fast path of :meth:`Verifier.verify` compares a tag with: the current
    session's tag up to its time field, its :class:`_Session`, the ``:peer:`` field of
    its last message and that peer."""

    prefix: bytes
    session: _Session
    peer_field: bytes
    peer: str


class Verifier:
    """Verifies the messages of one topic and keeps its sessions (see the module docstring).

    A new session with a valid tag supersedes the current one (a restarted writer), unless
    its message was signed before this verifier started, less the clock skew
    (``replayed``: a recording of an earlier run), or the session started before the
    current one while its message is fresh (``second_session``: two writers alive). From
    then on the superseded session's messages are ``replayed`` (time not after its last
    one) or ``second_session`` (still sending; :attr:`second_sessions`).
    Rejections are counted by kind in :attr:`rejected`; keys of other runs by id in
    :attr:`foreign_keys` (cross-talk; the first 16 ids one by one, the rest under
    :data:`OTHER_KEYS`). At most 64 sessions are remembered: a forgotten one started
    before the one followed, so it can never come back.

    Parameters
    ----------
    key : Key
        The run's key.
    topic : str
        lyapet's logical topic name (as the writers sign it).
    started_ns : int
        When the receiver started (ns of its real-time clock).
    skew_s : float
        How far the writers' clocks may be behind the receiver's [s].
    """

    def __init__(self, key: Key, topic: str, started_ns: int, skew_s: float = CLOCK_SKEW_S):
        self.key, self.topic = key, topic
        self.started_ns, self.skew_ns = started_ns, int(skew_s * 1e9)
        self.current: str | None = None
        self.sessions: OrderedDict[str, _Session] = OrderedDict()
        self.rejected: dict[str, int] = {}
        self.foreign_keys: dict[str, int] = {}
        self.second_sessions: set[str] = set()
        self.accepted = 0
        self._mac = key.topic_mac(topic.encode() + b"\0")
        self._kid = key.kid.encode("ascii")
        self._names: dict[bytes, str] = {}           # session ids seen, bytes to text
        self._fast: _Current | None = None           # (the fast path's comparands)

    def verify(self, tag: str | bytes, body: bytes, peer: str | None = None) -> Verified:
        """What the message with tag ``tag`` and canonical bytes ``body`` says of itself.

        ``peer``, when given, is the session the message must answer (the receiver's
        own): a valid message answering another one is ``other_session``.

        Raises
        ------
        AuthError
            The message fails (counted in :attr:`rejected` by kind).
        """
        f = self._fast
        if (f is not None and type(tag) is bytes and len(tag) == TAG_LENGTH
                and tag[:_TIME.start] == f.prefix and _HEX16.fullmatch(tag, _TIME.start,
                                                                        _TIME.stop)):
            # the current session's next message, answering the peer of the last one: the
            # MAC and the time are all that is left to check (anything else: the full path)
            t_ns = int(tag[_TIME], 16)
            s = f.session
            if (t_ns > s.last_ns and not s.superseded
                    and tag[_TIME.stop:_HEAD_END + 1] == f.peer_field
                    and (peer is None or peer == f.peer)
                    and hmac.compare_digest(tag[_HEAD_END + 1:],
                                            self._mac.mac(tag[:_HEAD_END] + b"\0" + body))):
                s.last_ns = t_ns
                self.accepted += 1
                return Verified(self.current, t_ns, f.peer)
        try:
            return self._verify(tag, body, peer)
        except AuthError as e:
            self.rejected[e.kind] = self.rejected.get(e.kind, 0) + 1
            if e.kid:
                k = e.kid if (e.kid in self.foreign_keys or len(self.foreign_keys)
                              < _FOREIGN_KEPT) else OTHER_KEYS
                self.foreign_keys[k] = self.foreign_keys.get(k, 0) + 1
            raise

    def _verify(self, tag: str | bytes, body: bytes, peer: str | None) -> Verified:
        if type(tag) is bytes and len(tag) == TAG_LENGTH and _TAG.fullmatch(tag):
            if tag[_KID] != self._kid:                 # a well-formed tag: sliced
                raise AuthError("bad_signature", f"signed with key {tag[_KID].decode()}, "
                                f"not this run's {self.key.kid} (another run on this "
                                "domain?)", kid=tag[_KID].decode())
            head = tag[:_HEAD_END]
            if not hmac.compare_digest(tag[_HEAD_END + 1:],
                                       self._mac.mac(head + b"\0" + body)):
                raise AuthError("bad_signature", "the tag does not match the message")
            t = Tag(self.key.kid, self._name(tag[_SESSION]), int(tag[_TIME], 16),
                    self._name(tag[_PEER]), b"", head)
        else:
            t = parse_tag(tag)
            if t.kid != self.key.kid:
                raise AuthError("bad_signature", f"signed with key {t.kid}, not this "
                                f"run's {self.key.kid} (another run on this domain?)",
                                kid=t.kid)
            if not hmac.compare_digest(t.mac, self._mac.mac(t.head + b"\0" + body)):
                raise AuthError("bad_signature", "the tag does not match the message")
        self._track(t)
        if peer is not None and t.peer != peer:
            live = t.time_ns > self.started_ns + self.skew_ns
            raise AuthError("other_session", f"answers session {t.peer}, not {peer}"
                            + (": another live run with this run's key?" if live else ""),
                            session=t.session, conflict=live)
        self.accepted += 1
        if t.session == self.current and type(tag) is bytes:
            self._fast = _Current(tag[:_TIME.start], self.sessions[t.session],
                                  tag[_TIME.stop:_HEAD_END + 1], t.peer)
        return Verified(t.session, t.time_ns, t.peer)

    def _name(self, b: bytes) -> str:
        """A session id's text (the ids of authentic messages are few: kept)."""
        s = self._names.get(b)
        if s is None:
            s = b.decode("ascii")
            if len(self._names) < 4 * _SESSIONS_KEPT:
                self._names[b] = s
        return s

    def _track(self, t: Tag) -> None:
        """The session bookkeeping of a message whose MAC matched."""
        s = self.sessions.get(t.session)
        if s is None:
            if t.time_ns < self.started_ns - self.skew_ns:
                raise AuthError("replayed", f"signed {(self.started_ns - t.time_ns) * 1e-9:.1f}"
                                " s before this node started (a recording of an earlier run,"
                                " or clocks further apart than the allowed skew of "
                                f"{self.skew_ns * 1e-9:g} s)")
            older = self.current is not None and _started(t.session) < _started(self.current)
            if not older and self.current is not None:
                self.sessions[self.current].superseded = True
            self.sessions[t.session] = _Session(t.time_ns, superseded=older)
            while len(self.sessions) > _SESSIONS_KEPT:
                self.sessions.popitem(last=False)
            if older:      # fresh (signed after this receiver started), yet older: alive
                self.second_sessions.add(t.session)
                raise AuthError("second_session", f"session {t.session}, which started "
                                f"before {self.current}, is sending: two writers on "
                                f"'{self.topic}'", session=t.session, conflict=True)
            self.current = t.session
        elif t.time_ns <= s.last_ns:
            raise AuthError("replayed", f"time {t.time_ns} of session {t.session} not after "
                            f"{s.last_ns}")
        elif s.superseded:
            s.last_ns = t.time_ns
            self.second_sessions.add(t.session)
            raise AuthError("second_session", f"session {t.session} still sending after "
                            f"{self.current} started: two writers on '{self.topic}'",
                            session=t.session, conflict=True)
        else:
            s.last_ns = t.time_ns
