"""Message authentication for state, control and the loop's plumbing (ROS-free).

The PyPI ROS 2 Jazzy stack has no DDS Security (Fast DDS is built without it, so SROS2
cannot be used) and rclpy's message info carries no publisher GID, so lyapet signs its
messages itself, in the spirit of MAVLink 2 message signing:

* a shared secret key per run, read from a file only its owner can read
  (:func:`load_key`; :func:`write_key` makes one);
* every message carries ``lyapet-hmac1:<kid>:<session>:<counter>:<tag>`` in a string field
  (``header.frame_id``), where ``kid`` names the key, ``session`` the writer's run (random,
  fresh at every start), ``counter`` increases strictly with every message of the writer on
  that topic, and ``tag`` is HMAC-SHA256 (truncated to 128 bits) over all of these, the
  topic and a canonical encoding of every field of the message (:func:`canonical`) -- never
  the serialised CDR bytes, whose padding is not defined;
* a receiver (:class:`Verifier`) rejects a message as ``unauthenticated`` (no tag),
  ``bad_signature`` (another key, or the tag does not match), ``replayed`` (a counter not
  after the last one of its session, or a session already superseded) or
  ``second_session`` (a superseded session that is still sending: two writers alive).

The topic inside the tag is lyapet's logical topic name (``state``, ``control``, ...), so
remapping and namespaces keep messages valid, while a message copied from one topic to
another is not. Confidentiality is not provided: messages stay plain and readable.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from .params import ParameterError

__all__ = ["PREFIX", "Key", "AuthError", "load_key", "write_key", "canonical", "Signer",
           "Verifier", "REJECTION_KINDS", "TAG_LENGTH", "new_session"]

PREFIX = "lyapet-hmac1"
REJECTION_KINDS = ("unauthenticated", "bad_signature", "replayed", "second_session")
_TAG_HEX = 32                        # HMAC-SHA256 truncated to 128 bits
#: length of the tag string: prefix, kid (8), session (16), counter (16), tag (32)
TAG_LENGTH = len(PREFIX) + 1 + 8 + 1 + 16 + 1 + 16 + 1 + _TAG_HEX
_MIN_KEY_BYTES = 16
_BLOCK = 64                          # SHA-256's block size (RFC 2104's B)
_Q = struct.Struct("<q")


class AuthError(ValueError):
    """A message that fails authentication; ``kind`` is one of :data:`REJECTION_KINDS`."""

    def __init__(self, kind: str, detail: str, kid: str = "", session: str = ""):
        self.kind, self.kid, self.session = kind, kid, session
        super().__init__(f"{kind}: {detail}")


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
        inner = self._inner.copy()
        inner.update(data)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.hexdigest()[:_TAG_HEX]


def load_key(path: str | os.PathLike, name: str = "auth_key_file") -> Key:
    """The key in the file ``path`` (its bytes, surrounding whitespace stripped).

    Raises
    ------
    ParameterError
        Named ``name``: the file is missing, not a regular file, readable or writable by
        group or others, or holds fewer than 16 bytes.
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
    try:
        secret = p.read_bytes().strip()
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


def _tag(key: Key, head: str, body: bytes) -> str:
    return key.mac(head.encode() + b"\0" + body)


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
        self.counter = 0
        self._head = f"{PREFIX}:{key.kid}:{session}:"

    def sign(self, body: bytes) -> str:
        """The tag string for the next message with canonical bytes ``body``."""
        self.counter += 1
        head = f"{self._head}{self.counter:016x}"
        return f"{head}:{_tag(self.key, self.topic + chr(0) + head, body)}"


@dataclass
class _Session:
    last: int            # the last counter accepted
    superseded: bool = False


class Verifier:
    """Verifies the messages of one topic and keeps its sessions (see the module docstring).

    A new session with a valid tag supersedes the current one (a restarted writer) unless
    it started before it (:func:`new_session`: then it is ``replayed``, a recording of an
    earlier run); from then on the old session's messages are ``replayed`` (counter not
    after its last one) or ``second_session`` (still counting: two writers alive;
    :attr:`second_sessions`).
    Rejections are counted by kind in :attr:`rejected`; keys of other runs by id in
    :attr:`foreign_keys` (cross-talk).
    """

    def __init__(self, key: Key, topic: str):
        self.key, self.topic = key, topic
        self.current: str | None = None
        self.sessions: dict[str, _Session] = {}
        self.rejected: dict[str, int] = {}
        self.foreign_keys: dict[str, int] = {}
        self.second_sessions: set[str] = set()
        self.accepted = 0

    def verify(self, tag: str, body: bytes) -> str:
        """The session of a message with tag string ``tag`` and canonical bytes ``body``.

        Raises
        ------
        AuthError
            The message fails (counted in :attr:`rejected` by kind).
        """
        try:
            return self._verify(tag, body)
        except AuthError as e:
            self.rejected[e.kind] = self.rejected.get(e.kind, 0) + 1
            if e.kid:
                self.foreign_keys[e.kid] = self.foreign_keys.get(e.kid, 0) + 1
            raise

    def _verify(self, tag: str, body: bytes) -> str:
        parts = tag.split(":")
        if len(tag) != TAG_LENGTH or len(parts) != 5 or parts[0] != PREFIX:
            raise AuthError("unauthenticated", f"no {PREFIX} tag in {tag[:40]!r}")
        _, kid, session, counter_hex, mac = parts
        if kid != self.key.kid:
            raise AuthError("bad_signature", f"signed with key {kid}, not this run's "
                            f"{self.key.kid} (another run on this domain?)", kid=kid)
        head = tag[:-_TAG_HEX - 1]
        if not hmac.compare_digest(mac, _tag(self.key, self.topic + chr(0) + head, body)):
            raise AuthError("bad_signature", "the tag does not match the message")
        counter = int(counter_hex, 16)
        s = self.sessions.get(session)
        if s is None and self.current is not None and _started(session) < _started(
                self.current):
            raise AuthError("replayed", f"session {session} started before {self.current}, "
                            "the one followed (a recording of an earlier run?)")
        if s is None:                                  # a new writer session
            if self.current is not None:
                self.sessions[self.current].superseded = True
            self.sessions[session] = _Session(counter)
            self.current = session
        elif counter <= s.last:
            raise AuthError("replayed", f"counter {counter} of session {session} not after "
                            f"{s.last}")
        elif s.superseded:
            s.last = counter
            self.second_sessions.add(session)
            raise AuthError("second_session", f"session {session} still sending after "
                            f"{self.current} started: two writers on '{self.topic}'",
                            session=session)
        else:
            s.last = counter
        self.accepted += 1
        return session
