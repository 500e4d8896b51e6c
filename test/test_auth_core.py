"""Message authentication without ROS: tags, keys, sessions, replay (lyapet_plant_sim.auth)."""
import os

import pytest

from lyapet_plant_sim.auth import (
    TAG_LENGTH,
    AuthError,
    Key,
    Signer,
    Verifier,
    canonical,
    load_key,
    new_session,
    write_key,
)
from lyapet_plant_sim.params import ParameterError

KEY = Key(b"0123456789abcdef0123456789abcdef")
T0 = 1_797_000_000                       # a session start, seconds


def body(u=1.5, stamp=10_000_000, names=("u",)):
    import struct
    return canonical(stamp, names, [struct.pack("<d", u)])


def rejected_as(v, tag, b, kind):
    with pytest.raises(AuthError) as e:
        v.verify(tag, b)
    assert e.value.kind == kind
    return e.value


def test_a_signed_message_verifies_and_every_change_is_a_bad_signature():
    s, v = Signer(KEY, "control", new_session(T0)), Verifier(KEY, "control")
    tag = s.sign(body())
    assert len(tag) == TAG_LENGTH and tag.startswith(f"lyapet-hmac1:{KEY.kid}:")
    assert v.verify(tag, body()) == s.session
    t2 = s.sign(body())
    for changed in (body(u=1.5000000000000002), body(stamp=10_000_001), body(names=("v",))):
        rejected_as(v, t2, changed, "bad_signature")
    # the topic is signed too: a control copied onto state does not verify there
    rejected_as(Verifier(KEY, "state"), t2, body(), "bad_signature")
    flipped = t2[:-1] + ("0" if t2[-1] != "0" else "1")
    rejected_as(v, flipped, body(), "bad_signature")
    assert v.verify(t2, body()) == s.session          # the genuine one still passes
    assert v.rejected == {"bad_signature": 4} and v.accepted == 2


def test_no_tag_is_unauthenticated_and_another_key_is_foreign():
    v = Verifier(KEY, "control")
    for tag in ("", "map", "lyapet-hmac1:" + "0" * 80):
        rejected_as(v, tag, body(), "unauthenticated")
    other = Key(b"another run's key, 32 bytes long")
    e = rejected_as(v, Signer(other, "control", new_session(T0)).sign(body()), body(),
                    "bad_signature")
    assert e.kid == other.kid != KEY.kid
    assert v.rejected == {"unauthenticated": 3, "bad_signature": 1}
    assert v.foreign_keys == {other.kid: 1}


def test_canonical_encoding_has_no_two_messages_alike():
    assert canonical(0, ("ab", "c")) != canonical(0, ("a", "bc"))
    assert canonical(0, ("a",), [b""]) != canonical(0, ("a", ""))
    assert canonical(0, (), [b"\x00" * 8, b""]) != canonical(0, (), [b"", b"\x00" * 8])
    assert canonical(0, (), (), (1,)) != canonical(1, (), (), ())


def test_a_replay_is_rejected_and_a_restart_is_accepted():
    v = Verifier(KEY, "control")
    a = Signer(KEY, "control", new_session(T0))
    tags = [a.sign(body(u)) for u in (1.0, 2.0, 3.0)]
    for t, u in zip(tags, (1.0, 2.0, 3.0)):
        v.verify(t, body(u))
    rejected_as(v, tags[1], body(2.0), "replayed")           # an old message again
    b = Signer(KEY, "control", new_session(T0 + 5))           # the writer restarted
    assert v.verify(b.sign(body(4.0)), body(4.0)) == b.session == v.current
    rejected_as(v, tags[2], body(3.0), "replayed")           # the old session's last one
    # the old session still sending new messages: two writers alive, not followed
    e = rejected_as(v, a.sign(body(5.0)), body(5.0), "second_session")
    assert e.session == a.session and v.second_sessions == {a.session}
    assert v.current == b.session
    assert v.rejected == {"replayed": 2, "second_session": 1}


def test_a_recording_of_an_earlier_run_never_supersedes_the_current_writer():
    old = Signer(KEY, "state", new_session(T0))
    recorded = [(old.sign(body(u)), body(u)) for u in (1.0, 2.0)]
    v = Verifier(KEY, "state")                               # a receiver started later
    now = Signer(KEY, "state", new_session(T0 + 60))
    v.verify(now.sign(body(9.0)), body(9.0))
    for tag, b in recorded:
        rejected_as(v, tag, b, "replayed")
    assert v.current == now.session and v.rejected == {"replayed": 2}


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

    head = "lyapet-hmac1:" + KEY.kid + ":" + "ab" * 8 + ":" + "0" * 15 + "1"
    ref = hmac.new(KEY.secret, ("control\0" + head).encode() + b"\0" + body(),
                   "sha256").hexdigest()[:32]
    assert Signer(KEY, "control", "ab" * 8).sign(body()) == f"{head}:{ref}"
    long_key = Key(b"k" * 100)                                # longer than a block
    assert long_key.mac(b"m") == hmac.new(b"k" * 100, b"m", "sha256").hexdigest()[:32]


def test_the_cached_joint_encoding_is_the_canonical_one():
    import array

    from lyapet_plant_sim.ros.signing import joint_body
    for names in (("d", "v", "a"), ("u",), (), ("ab", "c")):
        pos = array.array("d", [1.5, -2.0, 3e300][:len(names)])
        for _ in range(2):                                    # uncached, then cached
            assert joint_body(7, list(names), pos, b"", [0.25]) == canonical(
                7, names, [pos.tobytes(), b"", array.array("d", [0.25]).tobytes()])
