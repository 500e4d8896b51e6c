"""Message authentication without ROS: tags, keys, sessions, replay, freshness, binding
(lyapet_plant_sim.wire.auth)."""
import os

import pytest

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.wire.auth import (
    NO_PEER,
    NO_RUN,
    TAG_LENGTH,
    AuthError,
    Key,
    Signer,
    canonical,
    load_key,
    new_session,
    parse_tag,
    run_id,
    write_key,
)
from lyapet_plant_sim.wire.verifier import OTHER_KEYS, Verifier

KEY = Key(b"0123456789abcdef0123456789abcdef")
T0 = 1_797_000_000                       # a session start, seconds
NS = 1_000_000_000


def signer(topic="control", start=T0, key=KEY):
    return Signer(key, topic, new_session(start))


def verifier(topic="control", started=T0):
    """A receiver that started at ``started`` seconds (1 s of clock skew allowed)."""
    return Verifier(KEY, topic, started * NS)


def sign(s, b, at=T0 + 1, peer=NO_PEER):
    return s.sign(b, int(at * NS), peer)


def body(u=1.5, stamp=10_000_000, names=("u",)):
    import struct
    return canonical(stamp, names, [struct.pack("<d", u)])


def rejected_as(v, tag, b, kind, peer=None):
    with pytest.raises(AuthError) as e:
        v.verify(tag, b, peer)
    assert e.value.kind == kind
    return e.value


def test_a_signed_message_verifies_and_every_change_is_a_bad_signature():
    s, v = signer(), verifier()
    tag = sign(s, body())
    assert len(tag) == TAG_LENGTH and tag.startswith(f"lyapet-hmac3:{KEY.kid}:{NO_RUN}:")
    assert v.verify(tag, body()) == (s.session, (T0 + 1) * NS, NO_PEER)
    t2 = sign(s, body())
    for changed in (body(u=1.5000000000000002), body(stamp=10_000_001), body(names=("v",))):
        rejected_as(v, t2, changed, "bad_signature")
    # the topic is signed too: a control copied onto state does not verify there
    rejected_as(verifier("state"), t2, body(), "bad_signature")
    flipped = t2[:-1] + ("0" if t2[-1] != "0" else "1")
    rejected_as(v, flipped, body(), "bad_signature")
    assert v.verify(t2, body()).session == s.session   # the genuine one still passes
    assert v.rejected == {"bad_signature": 4} and v.accepted == 2


def test_no_tag_is_unauthenticated_a_malformed_one_a_bad_signature_another_key_foreign():
    v = verifier()
    for tag in ("", "map", "x" * 10_000_000):
        rejected_as(v, tag, body(), "unauthenticated")
    good = sign(signer(), body())
    head = good[:-32]
    for bad in ("lyapet-hmac1:" + "0" * 80,                  # another version's tag
                "lyapet-hmac3:" + "0" * 10_000_000,           # 10 MB: refused by length
                head + "é" * 32,                              # non-ASCII, right length
                head + good[-32:].upper(),                    # not lowercase hex
                head + "g" * 32, good[:-1] + "\n", good.encode("latin-1")[:-1] + b"\xe9"):
        rejected_as(v, bad, body(), "bad_signature")
    other = Key(b"another run's key, 32 bytes long")
    e = rejected_as(v, sign(signer(key=other), body()), body(), "bad_signature")
    assert e.kid == other.kid != KEY.kid
    assert v.rejected == {"unauthenticated": 3, "bad_signature": 8}
    assert v.foreign_keys == {other.kid: 1}
    assert v.verify(good, body()).session == good.split(":")[3]    # nothing was broken


def test_a_tag_is_parsed_as_ascii_bytes_of_one_length_before_any_comparison():
    good = sign(signer(), body())
    t = parse_tag(good)
    assert parse_tag(good.encode()) == t and len(t.mac) == 32 and t.time_ns == (T0 + 1) * NS
    assert t.head == good[:-33].encode() and t.peer == NO_PEER
    with pytest.raises(AuthError, match="not ASCII"):
        parse_tag(good[:-32] + "é" * 32)          # once hmac.compare_digest's TypeError
    with pytest.raises(AuthError, match="10000122 characters"):
        parse_tag(good + "0" * 10_000_000)


def test_other_runs_key_ids_are_counted_in_a_bounded_book():
    v = verifier()
    for i in range(1000):                            # a flood of random key ids
        rejected_as(v, sign(signer(key=Key(b"%032d" % i)), body()), body(), "bad_signature")
    assert len(v.foreign_keys) == 17 and v.foreign_keys[OTHER_KEYS] == 1000 - 16
    assert sum(v.foreign_keys.values()) == 1000 == v.rejected["bad_signature"]


def test_canonical_encoding_has_no_two_messages_alike():
    assert canonical(0, ("ab", "c")) != canonical(0, ("a", "bc"))
    assert canonical(0, ("a",), [b""]) != canonical(0, ("a", ""))
    assert canonical(0, (), [b"\x00" * 8, b""]) != canonical(0, (), [b"", b"\x00" * 8])
    assert canonical(0, (), (), (1,)) != canonical(1, (), (), ())


def test_a_replay_is_rejected_and_a_restart_is_accepted():
    v = verifier()
    a = signer()
    tags = [sign(a, body(u)) for u in (1.0, 2.0, 3.0)]       # one clock reading: the
    assert len({t.split(":")[4] for t in tags}) == 3          # time field still increases
    for t, u in zip(tags, (1.0, 2.0, 3.0)):
        v.verify(t, body(u))
    rejected_as(v, tags[1], body(2.0), "replayed")           # an old message again
    b = signer(start=T0 + 5)                                  # the writer restarted
    assert v.verify(sign(b, body(4.0), T0 + 5), body(4.0)).session == b.session == v.current
    rejected_as(v, tags[2], body(3.0), "replayed")           # the old session's last one
    # the old session still sending new messages: two writers alive, a conflict
    e = rejected_as(v, sign(a, body(5.0), T0 + 6), body(5.0), "second_session")
    assert e.session == a.session and v.second_sessions == {a.session} and e.conflict
    assert v.current == b.session
    assert v.rejected == {"replayed": 2, "second_session": 1}


def test_a_recording_of_an_earlier_run_never_supersedes_the_current_writer():
    old = signer("state")
    recorded = [(sign(old, body(u)), body(u)) for u in (1.0, 2.0)]
    v = verifier("state", T0 + 30)                           # a receiver started later
    now = signer("state", T0 + 60)
    v.verify(sign(now, body(9.0), T0 + 60), body(9.0))
    for tag, b in recorded:
        rejected_as(v, tag, b, "replayed")
    assert v.current == now.session and v.rejected == {"replayed": 2}


def test_a_live_writer_that_started_before_the_one_followed_is_a_second_session():
    v = verifier("state", T0)
    first, second = signer("state", T0), signer("state", T0 + 2)
    v.verify(sign(second, body(), T0 + 3), body())          # the newer one seen first
    e = rejected_as(v, sign(first, body(), T0 + 4), body(), "second_session")
    assert e.conflict and v.current == second.session and v.second_sessions == {
        first.session}
    rejected_as(v, sign(first, body(), T0 + 5), body(), "second_session")   # and so on


def test_a_recording_is_replayed_even_when_it_is_the_first_session_a_receiver_sees():
    # run A signs at T0 + 1 ... T0 + 3; run B's receiver starts at T0 + 10 and sees the
    # recording before any genuine message: refused, however much of it comes
    run_a = signer("state")
    recording = [(sign(run_a, body(u), T0 + 1 + u), body(u)) for u in (0.0, 1.0, 2.0)]
    v = verifier("state", T0 + 10)
    for tag, b in recording:
        e = rejected_as(v, tag, b, "replayed")
    assert "before this node started" in str(e) and v.current is None
    # within the allowed skew (1 s) a writer whose clock is behind is still accepted
    late_clock = signer("state", T0 + 9)
    assert v.verify(sign(late_clock, body(), T0 + 9.2), body()).session == late_clock.session
    assert v.rejected == {"replayed": 3}


def test_a_message_answering_another_session_is_refused_and_a_live_one_is_a_conflict():
    plant_a, plant_b = new_session(T0), new_session(T0)
    v = verifier("control", T0)                  # plant_a's control reader
    monitor = signer("control", T0)
    assert v.verify(sign(monitor, body(), T0 + 0.5, plant_a), body(), plant_a).peer == plant_a
    # within the skew of the receiver's start: the tail of an earlier run (not a conflict)
    e = rejected_as(v, sign(monitor, body(), T0 + 0.9, plant_b), body(), "other_session",
                    peer=plant_a)
    assert not e.conflict
    # signed well after it started: a live controller answering another plant
    e = rejected_as(v, sign(monitor, body(), T0 + 5, plant_b), body(), "other_session",
                    peer=plant_a)
    assert e.conflict and "another live run" in str(e)
    assert v.rejected == {"other_session": 2} and v.accepted == 1


class FullPathOnly(Verifier):
    """A verifier that never takes the fast path (the reference)."""

    _fast = property(lambda self: None, lambda self, value: None)


def _verdict(v, tag, b, peer):
    try:
        return v.verify(tag, b, peer)
    except AuthError as e:
        return e.kind


def test_the_fast_path_of_a_session_gives_the_full_paths_verdict_on_every_message():
    """Frames carry tags as bytes; the current session's next ones take a fast path (MAC
    and time only). Replays, tampering, a non-hex time under a valid MAC, another peer,
    a restart and the superseded writer still sending: each verdict as the full path's."""
    a, b2 = signer("state"), signer("state", T0 + 5)
    peer, other = new_session(T0), new_session(T0)

    def raw(s, u, at, p=peer):
        return s.sign_bytes(body(u), int(at * NS), p), body(u)
    m1, m2, m3 = raw(a, 1.0, T0 + 1), raw(a, 2.0, T0 + 2), raw(a, 3.0, T0 + 3)
    head = m3[0][:TAG_LENGTH - 33]
    t_at = len("lyapet-hmac3:") + 9 + 17 + 17               # kid, run, session
    t_field = slice(t_at, t_at + 16)
    upper = head[:t_field.start] + b"7000000000000ABC" + head[t_field.stop:]
    forged = upper + b":" + KEY.topic_mac(b"state\0").mac(upper + b"\0" + m3[1])
    sequence = [(*m1, peer), (*m2, peer), (m2[0], m2[1], peer),          # a replay
                (m3[0], body(3.5), peer),                                # tampered body
                (forged, m3[1], peer),                                   # non-hex time
                (*m3, other),                 # another peer (the time is taken: then a replay)
                (*m3, None), (*raw(a, 4.0, T0 + 4), peer),
                (*raw(b2, 5.0, T0 + 5, other), peer),         # a restart, answering another
                (*raw(a, 6.0, T0 + 6), peer),                            # the old writer
                (*raw(b2, 7.0, T0 + 7), peer), (*raw(b2, 8.0, T0 + 8), None)]
    fast, full = verifier("state"), FullPathOnly(KEY, "state", T0 * NS)
    verdicts = [_verdict(fast, *m) for m in sequence]
    assert verdicts == [_verdict(full, *m) for m in sequence]
    assert [v if isinstance(v, str) else v.session for v in verdicts] == [
        a.session, a.session, "replayed", "bad_signature", "bad_signature", "other_session",
        "replayed", a.session, "other_session", "second_session", b2.session, b2.session]
    assert (fast.rejected, fast.accepted, fast.current) == (full.rejected, full.accepted,
                                                            full.current)
    # and the fast path is the one taken: with the full path gone, the session goes on
    fast._verify = None
    assert fast.verify(*raw(b2, 9.0, T0 + 9), peer).time_ns == (T0 + 9) * NS


def test_session_ids_carry_their_start_and_differ():
    s1, s2 = new_session(T0), new_session(T0)
    assert len(s1) == 16 and s1[:8] == f"{T0:08x}" == s2[:8] and s1 != s2


def test_key_files_only_their_owner_can_read(tmp_path):
    f = tmp_path / "k"
    key = write_key(f)
    assert os.stat(f).st_mode & 0o777 == 0o600
    assert load_key(f) == key and len(key.kid) == 8
    with pytest.raises(FileExistsError):
        write_key(f)                                          # never overwritten
    os.chmod(f, 0o640)
    with pytest.raises(ParameterError, match="auth_key_file.*only its owner.*0640"):
        load_key(f)
    short = tmp_path / "short"
    short.write_text("abc")
    os.chmod(short, 0o600)
    with pytest.raises(ParameterError, match="at least 16 bytes"):
        load_key(short)
    with pytest.raises(ParameterError, match="auth_key_file"):
        load_key(tmp_path / "missing")
    with pytest.raises(ParameterError, match="auth_key_file"):
        load_key(tmp_path)                                    # a directory


def test_the_tag_is_standard_hmac_sha256():
    import hmac

    head = f"lyapet-hmac3:{KEY.kid}:{'ef' * 8}:{'ab' * 8}:{(T0 * NS):016x}:{'cd' * 8}"
    ref = hmac.new(KEY.secret, ("control\0" + head).encode() + b"\0" + body(),
                   "sha256").hexdigest()[:32]
    assert Signer(KEY, "control", "ab" * 8, "ef" * 8).sign(body(), T0 * NS,
                                                           "cd" * 8) == f"{head}:{ref}"
    long_key = Key(b"k" * 100)                                # longer than a block
    assert long_key.mac(b"m") == hmac.new(b"k" * 100, b"m", "sha256").hexdigest()[:32]


def test_the_cached_joint_encoding_is_the_canonical_one():
    import array

    from lyapet_plant_sim.wire.signing import joint_body
    for names in (("d", "v", "a"), ("u",), (), ("ab", "c")):
        pos = array.array("d", [1.5, -2.0, 3e300][:len(names)])
        for _ in range(2):                                    # uncached, then cached
            assert joint_body(7, list(names), pos, b"", [0.25]) == canonical(
                7, names, [pos.tobytes(), b"", array.array("d", [0.25]).tobytes()])


def test_a_run_of_another_configuration_with_this_key_is_a_foreign_run():
    """One key, two configurations: each run's messages carry and cover its run id, so
    another run's authentic messages are refused as ``foreign_run`` (counted by run id),
    never followed, and a forged run id is a bad signature."""
    mine, theirs = run_id({"x0": [40.0, 20.0, 0.0]}), run_id({"x0": [80.0, 20.0, 0.0]})
    v = Verifier(KEY, "state", T0 * NS, run=mine)
    other = Signer(KEY, "state", new_session(T0), theirs)
    for u in (1.0, 2.0):
        e = rejected_as(v, sign(other, body(u)), body(u), "foreign_run")
        assert e.run == theirs and not e.conflict and not e.kid
    assert v.current is None and v.foreign_runs == {theirs: 2}
    own = Signer(KEY, "state", new_session(T0), mine)
    tag = sign(own, body())
    assert v.verify(tag, body()).session == own.session
    forged = tag.replace(mine, theirs)                     # the run id is covered by the MAC
    rejected_as(v, forged, body(), "bad_signature")
    assert v.rejected == {"foreign_run": 2, "bad_signature": 1}


def test_the_run_id_is_a_digest_of_the_shared_values_numbers_as_numbers():
    a = run_id({"sigma": 0.9, "x0": [40.0, 20.0, 0.0], "model": "acc"})
    assert len(a) == 16 and int(a, 16) >= 0
    assert run_id({"model": "acc", "x0": (40, 20, 0), "sigma": 0.9}) == a   # order, ints
    assert run_id({"model": "acc", "x0": [40.0, 20.0, 0.0], "sigma": 0.5}) != a
    assert run_id({"model": "acc", "x0": [40.0, 20.0], "sigma": 0.9}) != a
    assert run_id({}) != a and run_id({"model": "acc"}) != run_id({"model": "'acc'"})


def test_a_new_session_is_held_while_the_one_followed_is_alive():
    """Handover: a restart is followed once the session it replaces has been silent for
    the handover time; a new session that comes sooner is held (``pending_session``),
    and the old one sending again afterwards makes the two a conflict."""
    v = Verifier(KEY, "state", T0 * NS, handover_s=0.5)
    a, b = signer("state"), signer("state", T0 + 1)
    v.verify(sign(a, body(1.0), T0 + 1.0), body(1.0))
    rejected_as(v, sign(b, body(2.0), T0 + 1.2), body(2.0), "pending_session")
    assert v.current == a.session and not v.second_sessions
    rejected_as(v, sign(b, body(2.0), T0 + 1.4), body(2.0), "pending_session")
    # the old writer goes on, signed after the new one came: both alive
    e = rejected_as(v, sign(a, body(3.0), T0 + 1.45), body(3.0), "second_session")
    assert e.conflict and e.session == b.session and v.second_sessions == {b.session}
    # a restart: the old writer silent for the handover time
    w = Verifier(KEY, "state", T0 * NS, handover_s=0.5)
    a, b = signer("state"), signer("state", T0 + 1)
    last = sign(a, body(1.0), T0 + 1.0)
    w.verify(last, body(1.0))
    rejected_as(w, sign(b, body(2.0), T0 + 1.3), body(2.0), "pending_session")
    assert w.verify(sign(b, body(2.0), T0 + 1.6), body(2.0)).session == b.session == w.current
    assert w.pending == {}
    # the old writer's last message, delivered late, is no evidence it lives
    rejected_as(w, sign(a, body(0.5), T0 + 1.1), body(0.5), "replayed")
    assert not w.second_sessions


def test_a_superseded_session_is_alive_only_if_it_signs_after_it_was_superseded():
    v = verifier("state")
    a, b = signer("state"), signer("state", T0 + 1)
    v.verify(sign(a, body(1.0), T0 + 1.0), body(1.0))
    v.verify(sign(b, body(2.0), T0 + 2.0), body(2.0))          # no handover time: at once
    rejected_as(v, sign(a, body(1.5), T0 + 1.5), body(1.5), "replayed")     # came late
    e = rejected_as(v, sign(a, body(3.0), T0 + 3.0), body(3.0), "second_session")
    assert e.conflict


def test_the_peers_channel_has_many_writers_each_checked_on_its_own():
    v = Verifier(KEY, "sim_peers", T0 * NS, handover_s=0.5, many=True)
    writers = [signer("sim_peers") for _ in range(3)]
    for i, w in enumerate(writers):
        assert v.verify(sign(w, body(i), T0 + 1 + i / 10), body(i)).session == w.session
    again = sign(writers[0], body(5.0), T0 + 2)
    assert v.verify(again, body(5.0)).session == writers[0].session
    rejected_as(v, again, body(5.0), "replayed")
    old = Signer(KEY, "sim_peers", new_session(T0 - 10))
    rejected_as(v, sign(old, body(), T0 - 5), body(), "replayed")        # a recording
    assert not v.second_sessions and v.rejected == {"replayed": 2}


def test_the_run_id_leaves_out_exactly_each_nodes_own_settings():
    """NODE_LOCAL_PARAMETERS (what the run id leaves out) is every setting of one node
    alone -- the plant's, the meter's, the relay's, the key's, rclpy's -- and nothing
    the nodes share."""
    from dataclasses import fields

    from lyapet_plant_sim.core.run_config import NODE_LOCAL_PARAMETERS, PlantConfig
    from lyapet_ros.core.node_config import ROS_PARAMETERS, MeterConfig, RelayConfig
    own = {f.name for c in (PlantConfig, MeterConfig, RelayConfig) for f in fields(c)}
    assert NODE_LOCAL_PARAMETERS == own | {"auth_key_file", "auth_clock_skew",
                                           "exit_when_complete"} | ROS_PARAMETERS
