"""The benchmarks' instruments (``scripts/py``), run small: they keep measuring what they
say they measure. Their figures are the bench's (``scripts/bench``), never asserted here."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts" / "py"))

import bench_auth  # noqa: E402
import bench_dds  # noqa: E402
import bench_floor  # noqa: E402


def test_the_auth_bench_signs_and_checks_frames_tags_and_text_tags():
    """Every tag it makes is checked (a failed check raises): as frames carry them and as
    a message's frame_id carries them."""
    r = bench_auth.per_message(n=300, repeat=2)
    assert r["messages"] == 300
    for k in ("encode_us", "sign_us", "verify_us", "verify_text_tag_us"):
        assert len(r[k]) == 2 and 0 < r[k][0] <= r[k][1]


@pytest.mark.ros
@pytest.mark.parametrize("keyed", [True, False])
def test_the_loop_without_transport_fires_the_offline_reference_events(domain_id, keyed):
    """The plant's and the monitor's callbacks called in turn on the frames they publish
    (none written to DDS) run the whole loop: the offline reference's 25 events (the
    sample-aware rule)."""
    r = bench_dds.without_transport(domain_id, keyed, t_end=20.0, runs=1)
    assert r["authenticated"] is keyed
    assert r["events"] == r["reference_events"] == 25
    assert r["us_per_sample"] > 0


@pytest.mark.ros
@pytest.mark.parametrize("executor", ["single", "events"])
def test_the_bare_loop_delivers_its_closed_form_trajectory(domain_id, executor):
    """The bare plant and monitor (the bench's floor of a lockstep sample) really run the
    loop over DDS: every state and acknowledgement is checked and accepted, the last state
    is the cached transition applied n times to x0, bit for bit, and the monitor's
    verdicts are the offline ones on that trajectory."""
    n = 1500                       # (the rule's condition first holds after 12 s)
    r = bench_floor.bare_loop(n, domain_id, executor)
    last, fired = bench_floor.offline(n)
    assert r["samples"] == n + 1
    assert r["accepted"] == {"state": n + 1, "sim_sync": n + 1}
    assert r["rejected"] == {"state": {}, "sim_sync": {}}
    assert r["last_state"] == last
    assert r["fired"] == fired and 0 < fired < n + 1
    assert r["monitor_us"] > 0 and r["plant_us"] > 0
