"""Message authentication for state, control and the loop's plumbing (ROS-free).

The PyPI ROS 2 Jazzy stack has no DDS Security (Fast DDS is built without it, so SROS2
cannot be used) and rclpy's message info carries no publisher GID, so lyapet signs its
messages itself, in the spirit of MAVLink 2 message signing:

* a shared secret key per run, read from a file only its owner can read
  (:func:`load_key`; :func:`write_key` makes one);
* every message carries a tag (:class:`Tag`) in a string field (``header.frame_id``)::

      lyapet-hmac3:<kid>:<run>:<session>:<time>:<peer>:<mac>

  ``kid`` names the key, ``run`` the run's configuration (:func:`run_id`: a digest of
  every setting the nodes of one run share, so that one key file can serve several runs
  without their messages crossing), ``session`` the writer's start (its start time and
  32 random bits, fresh at every start), ``time`` the writer's real-time clock when it signed, in
  nanoseconds, strictly increasing over the writer's messages on the topic (the counter
  of the tag), ``peer`` the session the message answers (a control names the plant
  session whose state fired it; zeros: none), and ``mac`` is HMAC-SHA256 (truncated to
  128 bits) over all of these, the topic and a canonical encoding of every field of the
  message (:func:`canonical`) -- never the serialised CDR bytes, whose padding is not
  defined;
* a receiver (:class:`Verifier`) parses the tag as ASCII bytes of a fixed length before
  anything else, and rejects a message as ``unauthenticated`` (no tag),
  ``bad_signature`` (a malformed tag, another key, or a MAC that does not match),
  ``foreign_run`` (an authentic message of another configuration: another run with
  this key), ``replayed`` (a time not after the last one of its session, or a new session whose
  message was signed before this receiver started, beyond the allowed clock skew: a
  recording of an earlier run), ``second_session`` (a superseded session still sending,
  or a fresh one that started before the one followed: two writers alive),
  ``pending_session`` (a new writer session while the one followed is still sending:
  held, not used, until the old one has been silent for the handover time; if the old
  one sends again meanwhile, the two are a ``second_session`` conflict) or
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
import json
import math
import os
import re
import secrets
import stat
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.run_config import HANDOVER_S

__all__ = ["PREFIX", "Key", "AuthError", "load_key", "write_key", "canonical", "Signer",
           "Tag", "parse_tag", "REJECTION_KINDS", "TAG_LENGTH",
           "NO_PEER", "NO_RUN", "CLOCK_SKEW_S", "HANDOVER_S", "new_session", "run_id"]

PREFIX = "lyapet-hmac3"
REJECTION_KINDS = ("unauthenticated", "bad_signature", "foreign_run", "replayed",
                   "second_session", "pending_session", "other_session")
#: the peer field of a message that answers no session
NO_PEER = "0" * 16
#: the run field of a message bound to no configuration (tools, tests)
NO_RUN = "0" * 16
#: the default skew allowed between the hosts' real-time clocks [s] (``auth_clock_skew``)
CLOCK_SKEW_S = 1.0
_TAG_HEX = 32                        # HMAC-SHA256 truncated to 128 bits
#: length of the tag string: prefix, kid (8), run (16), session (16), time (16), peer
#: (16), mac (32)
TAG_LENGTH = len(PREFIX) + 1 + 8 + 1 + 16 + 1 + 16 + 1 + 16 + 1 + 16 + 1 + _TAG_HEX
_TAG = re.compile(rb"lyapet-hmac3:([0-9a-f]{8}):([0-9a-f]{16}):([0-9a-f]{16}):"
                  rb"([0-9a-f]{16}):([0-9a-f]{16}):([0-9a-f]{32})")
_FAMILY = "lyapet-hmac"              # any lyapet tag, of this version or another
_MIN_KEY_BYTES = 16
#: the largest key file read (a key is 64 hex digits; a bigger file is not a key)
_MAX_KEY_BYTES = 4096
_BLOCK = 64                          # SHA-256's block size (RFC 2104's B)
_Q = struct.Struct("<q")
SESSIONS_KEPT = 64                   # writer sessions remembered per topic


class AuthError(ValueError):
    """A message that fails authentication; ``kind`` is one of :data:`REJECTION_KINDS`.

    ``conflict`` marks evidence of a second live run with this run's key and
    configuration on the topic: a superseded session still sending, a held one while the
    one followed goes on (``second_session``), or a message signed after the receiver
    started that answers another session (``other_session``). ``kid`` names another key
    (cross-talk), ``run`` another configuration (``foreign_run``).
    """

    def __init__(self, kind: str, detail: str, kid: str = "", session: str = "",
                 conflict: bool = False, run: str = ""):
        self.kind, self.kid, self.session, self.conflict = kind, kid, session, conflict
        self.detail, self.run = detail, run
        super().__init__(f"{kind}: {detail}")

    def __reduce__(self):
        return type(self), (self.kind, self.detail, self.kid, self.session, self.conflict,
                            self.run)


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


def _canonical_value(v):
    """A parameter value as the run id hashes it: numbers as floats (``40`` and ``40.0``
    are one value), sequences as lists, everything else as its text."""
    if isinstance(v, bool) or v is None:
        return v
    if isinstance(v, (int, float)):
        f = float(v)
        return repr(f) if math.isfinite(f) else str(f)
    if isinstance(v, str):
        return v
    try:
        return [_canonical_value(x) for x in v]
    except TypeError:
        return str(v)


def run_id(shared: Mapping[str, object]) -> str:
    """The run's id (16 hex digits): a digest of the settings every node of the run
    reads (``shared``: parameter name to value), which every tag carries and covers.

    Two nodes given the same shared settings (the same params file's ``/**`` section and
    the same ``-p`` overrides) compute the same id; a node of another configuration --
    another model, x0, sigma, design, strategy, sample period, delay bound, ... -- signs
    with another one, and its messages are refused as ``foreign_run``.
    """
    text = json.dumps({str(k): _canonical_value(v) for k, v in shared.items()},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(b"lyapet-run\0" + text.encode()).hexdigest()[:16]


def new_session(now_s: float) -> str:
    """A writer session id: 8 hex digits of its start time ``now_s`` (whole seconds of the
    host's real-time clock, the one clock that orders runs of a node across restarts) and
    8 random ones. A verifier refuses a session that started before the one it follows."""
    return f"{int(now_s) & 0xFFFFFFFF:08x}{secrets.token_hex(4)}"


def _mac(key: Key, topic: str, head: bytes, body: bytes) -> bytes:
    return key.topic_mac(topic.encode() + b"\0").mac(head + b"\0" + body)


# where the fields of a tag sit (the tag is of fixed length: its fields are sliced, not split)
_KID = slice(len(PREFIX) + 1, len(PREFIX) + 9)
_RUN = slice(_KID.stop + 1, _KID.stop + 17)
_SESSION = slice(_RUN.stop + 1, _RUN.stop + 17)
_TIME = slice(_SESSION.stop + 1, _SESSION.stop + 17)
_PEER = slice(_TIME.stop + 1, _TIME.stop + 17)
_HEAD_END = _PEER.stop


class Tag(NamedTuple):
    """A parsed tag (see the module docstring); ``head`` is everything the MAC follows."""

    kid: str
    run: str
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
    return Tag(tag[_KID].decode(), tag[_RUN].decode(), tag[_SESSION].decode(),
               int(tag[_TIME], 16), tag[_PEER].decode(), tag[_HEAD_END + 1:],
               tag[:_HEAD_END])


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
    run : str
        The run's id (:func:`run_id`; :data:`NO_RUN`: none).
    """

    def __init__(self, key: Key, topic: str, session: str, run: str = NO_RUN):
        if len(session) != 16 or len(run) != 16:
            raise ValueError("a session id and a run id have 16 hex digits")
        self.key, self.topic, self.session, self.run = key, topic, session, run
        self.last_ns = 0                 # the time field of the last message signed
        self._head = f"{PREFIX}:{key.kid}:{run}:{session}:".encode("ascii")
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
            if len(self._peers) < SESSIONS_KEPT:
                self._peers[peer] = p
        self.last_ns = t = max(self.last_ns + 1, now_ns)
        head = b"%s%016x:%s" % (self._head, t, p)
        return b"%s:%s" % (head, self._mac.mac(head + b"\0" + body))
