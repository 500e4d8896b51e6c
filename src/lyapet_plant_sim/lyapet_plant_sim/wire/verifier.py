"""The receiving side of lyapet's message authentication (ROS-free): :class:`Verifier`.

A verifier checks the tags of one topic (:mod:`lyapet_plant_sim.wire.auth` has the tag's
layout and the signing side) and keeps the topic's writer sessions:

* a tag of another key is ``bad_signature`` (its key id counted: cross-talk); an
  authentic tag of another configuration of this key is ``foreign_run``: another run
  shares the key file, and its messages are never used;
* the first fresh session is followed. A new session is followed in its place only once
  the one followed has been silent (by the signing times) for the handover time
  (:data:`~lyapet_plant_sim.wire.auth.HANDOVER_S`): a restart. Until then its messages
  are held (``pending_session``: not used); when the session followed sends again,
  signed after the held one first came, both are alive: a ``second_session`` conflict;
* a session that started before the one followed while its message is fresh is alive
  too (``second_session``, a conflict), and so is a superseded session that signs again
  after it was superseded;
* with ``many`` writers (the run's peers channel, where every node of a run writes),
  each session is checked on its own: freshness and replay only.
"""
from __future__ import annotations

import hmac
import re
from collections import OrderedDict
from dataclasses import dataclass
from typing import NamedTuple

from lyapet_plant_sim.wire.auth import (
    _HEAD_END,
    _KID,
    _PEER,
    _RUN,
    _SESSION,
    _TAG,
    _TIME,
    CLOCK_SKEW_S,
    NO_RUN,
    SESSIONS_KEPT,
    TAG_LENGTH,
    AuthError,
    Key,
    Tag,
    parse_tag,
)

__all__ = ["Verifier", "Verified", "OTHER_KEYS"]

_HEX16 = re.compile(rb"[0-9a-f]{16}")
_FOREIGN_KEPT = 16                   # other runs' key ids counted one by one per topic
#: the key of :attr:`Verifier.foreign_keys` that counts the key ids beyond the first ones
OTHER_KEYS = "others"


class Verified(NamedTuple):
    """What an authentic message says of itself: its writer's session, when it was
    signed (ns of the writer's real-time clock) and the session it answers."""

    session: str
    time_ns: int
    peer: str


@dataclass
class _Session:
    last_ns: int                     # the time of the last message accepted
    superseded_ns: int | None = None  # when a newer session took over (signing time)


class _Current(NamedTuple):
    """What the fast path of :meth:`Verifier.verify` compares a tag with: the current
    session's tag up to its time field, its :class:`_Session`, the ``:peer:`` field of
    its last message and that peer."""

    prefix: bytes
    session: _Session
    peer_field: bytes
    peer: str


def _count(book: dict, name: str) -> None:
    """One more of ``name`` in a book of ids from the wire (the first 16 one by one, the
    rest under :data:`OTHER_KEYS`)."""
    k = name if name in book or len(book) < _FOREIGN_KEPT else OTHER_KEYS
    book[k] = book.get(k, 0) + 1


def _started(session: str) -> int:
    return int(session[:8], 16)


class Verifier:
    """Verifies the messages of one topic and keeps its writer sessions (see the module
    docstring).

    Rejections are counted by kind in :attr:`rejected`; keys of other runs by id in
    :attr:`foreign_keys` (cross-talk), other configurations of this key by run id in
    :attr:`foreign_runs` (the first 16 ids one by one, the rest under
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
    run : str
        The receiver's run id (:func:`~lyapet_plant_sim.wire.auth.run_id`).
    handover_s : float
        How long the session followed must have been silent before a new one is followed
        [s] (0: at once).
    many : bool
        Many writers at once (each session checked on its own).
    """

    def __init__(self, key: Key, topic: str, started_ns: int, skew_s: float = CLOCK_SKEW_S,
                 run: str = NO_RUN, handover_s: float = 0.0, many: bool = False):
        self.key, self.topic, self.run, self.many = key, topic, run, many
        self.started_ns, self.skew_ns = started_ns, int(skew_s * 1e9)
        self.handover_ns = int(handover_s * 1e9)
        self.current: str | None = None
        self.sessions: OrderedDict[str, _Session] = OrderedDict()
        self.pending: dict[str, int] = {}             # held sessions: when they first came
        self.rejected: dict[str, int] = {}
        self.foreign_keys: dict[str, int] = {}
        self.foreign_runs: dict[str, int] = {}
        self.second_sessions: set[str] = set()
        self.accepted = 0
        self._mac = key.topic_mac(topic.encode() + b"\0")
        self._kid = key.kid.encode("ascii")
        self._run = run.encode("ascii")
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
            if (t_ns > s.last_ns and s.superseded_ns is None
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
                _count(self.foreign_keys, e.kid)
            elif e.run:
                _count(self.foreign_runs, e.run)
            raise

    def _verify(self, tag: str | bytes, body: bytes, peer: str | None) -> Verified:
        if type(tag) is bytes and len(tag) == TAG_LENGTH and _TAG.fullmatch(tag):
            if tag[_KID] != self._kid:                 # a well-formed tag: sliced
                self._other_key(tag[_KID].decode())
            head = tag[:_HEAD_END]
            if not hmac.compare_digest(tag[_HEAD_END + 1:],
                                       self._mac.mac(head + b"\0" + body)):
                raise AuthError("bad_signature", "the tag does not match the message")
            t = Tag(self.key.kid, tag[_RUN].decode(), self._name(tag[_SESSION]),
                    int(tag[_TIME], 16), self._name(tag[_PEER]), b"", head)
        else:
            t = parse_tag(tag)
            if t.kid != self.key.kid:
                self._other_key(t.kid)
            if not hmac.compare_digest(t.mac, self._mac.mac(t.head + b"\0" + body)):
                raise AuthError("bad_signature", "the tag does not match the message")
        if t.run != self.run:
            raise AuthError("foreign_run", f"signed by a run of another configuration (run "
                            f"{t.run}, not this run's {self.run}): another run with this "
                            "key file", run=t.run)
        self._track(t)
        if peer is not None and t.peer != peer:
            live = t.time_ns > self.started_ns + self.skew_ns
            raise AuthError("other_session", f"answers session {t.peer}, not {peer}"
                            + (": another live run with this run's key?" if live else ""),
                            session=t.session, conflict=live)
        self.accepted += 1
        if t.session == self.current and type(tag) is bytes and not self.pending:
            self._fast = _Current(tag[:_TIME.start], self.sessions[t.session],
                                  tag[_TIME.stop:_HEAD_END + 1], t.peer)
        return Verified(t.session, t.time_ns, t.peer)

    def _other_key(self, kid: str):
        raise AuthError("bad_signature", f"signed with key {kid}, not this run's "
                        f"{self.key.kid} (another run on this domain?)", kid=kid)

    def _name(self, b: bytes) -> str:
        """A session id's text (the ids of authentic messages are few: kept)."""
        s = self._names.get(b)
        if s is None:
            s = b.decode("ascii")
            if len(self._names) < 4 * SESSIONS_KEPT:
                self._names[b] = s
        return s

    def _remember(self, session: str, s: _Session) -> None:
        self.sessions[session] = s
        while len(self.sessions) > SESSIONS_KEPT:
            self.sessions.popitem(last=False)

    def _track(self, t: Tag) -> None:
        """The session bookkeeping of a message whose MAC matched."""
        s = self.sessions.get(t.session)
        if s is None:
            self._new_session(t)
        elif t.time_ns <= s.last_ns:
            raise AuthError("replayed", f"time {t.time_ns} of session {t.session} not after "
                            f"{s.last_ns}")
        elif s.superseded_ns is not None:
            s.last_ns = t.time_ns
            if t.time_ns < s.superseded_ns:      # sent before the new one came: late
                raise AuthError("replayed", f"session {t.session} was superseded by "
                                f"{self.current}; this message of it came late")
            self.second_sessions.add(t.session)
            raise AuthError("second_session", f"session {t.session} still sending after "
                            f"{self.current} started: two writers on '{self.topic}'",
                            session=t.session, conflict=True)
        else:
            s.last_ns = t.time_ns
            alive = [p for p, first in self.pending.items() if first < t.time_ns]
            if alive and not self.many:          # held sessions are alive, and so is this
                self.second_sessions.update(alive)
                raise AuthError("second_session", f"session {alive[0]} and {t.session} "
                                f"both sending: two writers on '{self.topic}'",
                                session=alive[0], conflict=True)

    def _new_session(self, t: Tag) -> None:
        """A message of a session not seen yet (or held so far)."""
        if t.time_ns < self.started_ns - self.skew_ns:
            raise AuthError("replayed", f"signed {(self.started_ns - t.time_ns) * 1e-9:.1f}"
                            " s before this node started (a recording of an earlier run,"
                            " or clocks further apart than the allowed skew of "
                            f"{self.skew_ns * 1e-9:g} s)")
        if self.many:
            self._remember(t.session, _Session(t.time_ns))
            return
        cur = None if self.current is None else self.sessions.get(self.current)
        if cur is not None and _started(t.session) < _started(self.current):
            # fresh (signed after this receiver started), yet older: alive
            self._remember(t.session, _Session(t.time_ns, superseded_ns=t.time_ns))
            self.second_sessions.add(t.session)
            raise AuthError("second_session", f"session {t.session}, which started "
                            f"before {self.current}, is sending: two writers on "
                            f"'{self.topic}'", session=t.session, conflict=True)
        if cur is not None and t.time_ns - cur.last_ns < self.handover_ns:
            if t.session not in self.pending and len(self.pending) < SESSIONS_KEPT:
                self.pending[t.session] = t.time_ns
            self._fast = None                    # the current one must be checked in full
            raise AuthError("pending_session", f"session {t.session} is held until "
                            f"{self.current} has been silent for "
                            f"{self.handover_ns * 1e-9:g} s")
        if cur is not None:
            cur.superseded_ns = t.time_ns
        self.pending.pop(t.session, None)
        self._remember(t.session, _Session(t.time_ns))
        self.current = t.session
