"""``lyapet net``: the nodes on three emulated hosts (network namespaces joined by a bridge,
UDPv4 only), links impaired per direction, the wires captured and decoded, and nothing left
behind (issue 11, parts 1, 2 and 5)."""
import json
import os
import signal
import subprocess
import tempfile
import time
from collections import Counter
from pathlib import Path
from xml.etree import ElementTree

import pytest

from lyapet_ros.cli.main import main
from lyapet_ros.net import rtps
from lyapet_ros.net.netbed import FASTDDS_PROFILE
from lyapet_ros.report.wire import heaviest_topics

from conftest import BIN, ROOT

root = pytest.mark.root      # network namespaces (the harness skips them without root)
NODES = ("plant_sim", "trigger_monitor", "traffic_meter")


def namespaces() -> set:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


def links() -> set:
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    return {line.split(":")[1].strip() for line in out.splitlines()}


def node_processes() -> list:
    """Node and delay-element processes of this checkout's environment (another checkout's
    test run on the machine is not this test's business)."""
    out = subprocess.run(["ps", "-eww", "-o", "args"], capture_output=True,   # whole lines
                         text=True).stdout
    return [a for a in out.splitlines()
            if any(f"{BIN}/{n} --ros-args" in a for n in NODES)
            or f"{BIN}/python -m lyapet_ros.net.delay_element" in a
            or f"{BIN}/fast-discovery-server " in a]


@pytest.fixture
def clean():
    """What exists before the test; afterwards the same, no more (no namespace, no link,
    no node process left behind)."""
    before = (namespaces(), links())
    yield
    assert namespaces() == before[0] and links() == before[1]
    assert node_processes() == []


#: the RTPS submessages that name a writer (Wireshark gives them a wrEntityId, in order)
_WRITER_KINDS = {0x06: rtps.ACKNACK, 0x07: rtps.HEARTBEAT, 0x08: rtps.GAP, 0x12: 0x12,
                 0x13: 0x13, 0x15: rtps.DATA, 0x16: rtps.DATA_FRAG}


def wireshark_counts(path) -> tuple[Counter, set]:
    """Submessages by (source, kind, writer entity) and the SEDP (endpoint GUID, topic)
    pairs, as Wireshark's own RTPS dissector reads the capture (RTPS tried before the
    port-based dissectors, or a DDS port such as 7000 is decoded as AFS)."""
    out = subprocess.run(
        ["tshark", "-o", "udp.try_heuristic_first:TRUE", "-r", str(path), "-Y", "rtps",
         "-T", "fields", "-e", "ip.src", "-e", "rtps.sm.id", "-e", "rtps.sm.wrEntityId",
         "-e", "rtps.param.endpoint_guid", "-e", "rtps.param.topicName"],
        capture_output=True, text=True, check=True).stdout
    counts, topics = Counter(), set()
    for line in out.splitlines():
        src, ids, writers, guids, names = (line.split("\t") + [""] * 5)[:5]
        kinds = [int(i, 16) for i in ids.split(",") if int(i, 16) in _WRITER_KINDS]
        writers = [int(w, 16) for w in writers.split(",") if w]
        assert len(kinds) == len(writers), line
        counts.update((src, _WRITER_KINDS[k], w) for k, w in zip(kinds, writers))
        guids, names = [g for g in guids.split(",") if g], [n for n in names.split(",") if n]
        if len(guids) == len(names):
            topics.update(zip(guids, names))
    return counts, topics


def lyapet_counts(path) -> tuple[Counter, set]:
    """The same from lyapet's decoder."""
    counts, topics = Counter(), set()
    for p in rtps.read_pcap(path):
        for s in rtps.parse_rtps(p.payload):
            counts[(p.src, s.kind, s.writer_id)] += 1
            if s.kind == rtps.DATA and s.writer_id in (rtps.SEDP_PUB, rtps.SEDP_SUB):
                ep = rtps._endpoint(s.payload)
                if ep is not None:
                    topics.add((ep[0].hex(), ep[1]))
    return counts, topics


@pytest.mark.ros
@root
def test_a_lossy_bed_gives_the_offline_reference_and_the_wire_agrees(tmp_path, clean,
                                                                      domain_id, lyapet):
    out, pcaps = tmp_path / "r.json", tmp_path / "pcap"
    p = lyapet("net", "acc_distance", "--t-end", "20", "--loss", "0.05", "--rate-state",
               "1mbit", "--json", str(out), "--pcap", str(pcaps), timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["comparison"]["check"]["identical"]          # reliable DDS repaired the loss
    assert rep["status"] == "complete" and rep["dds"]["tally_complete"]
    net = rep["dds"]["net"]
    assert net["transport"] == "UDPv4 only" and set(net["namespaces"]) == {*NODES, "bridge"}
    for link, host in (("state", "plant_sim"), ("control", "trigger_monitor")):
        assert net["links"][link]["egress_of"] == host and net["links"][link]["loss"] == 0.05
        assert net["links"][link]["dropped"]["packets"] > 0   # the rule really dropped some
    assert net["links"]["state"]["rate"] == "1mbit" and net["links"]["control"]["rate"] is None
    assert all(a.startswith("10.213.0.") for a in net["addresses"].values())

    # the wire: every control sample once (first transmission), as many as the monitor
    # published and the meter received; the lost ones were repaired
    wire, n = rep["dds"]["wire"], rep["n_events"]
    assert n == 25 == rep["comparison"]["reference"]["n_events"]
    assert wire["/control"]["data_samples"] == rep["dds"]["messages"]["control"] == n
    assert rep["dds"]["nodes"]["trigger_monitor"]["published"] == n
    # (a sample the plant published again, after resend_after without an acknowledgement,
    # is a new DDS sample on the wire with the same stamp: CI saw one under 5 % loss)
    plant = rep["dds"]["nodes"]["plant_sim"]
    assert rep["dds"]["messages"]["state"] == plant["samples_published"] == 2001
    assert wire["/state"]["data_samples"] == 2001 + plant["resends"]
    # each sample goes to the monitor and to the meter, and a resent one adds at most two
    # (on a busy machine CI saw fewer than two for some of 24 resends)
    assert 2 * 2001 <= wire["/state"]["transmissions"] <= 2 * (2001 + plant["resends"])
    dropped = net["links"]["state"]["dropped"]["packets"]
    assert 0 < wire["/state"]["repairs"] <= dropped + wire["/state"]["acknacks_nacking"]
    hosts = wire["capture"]["hosts"]
    assert all(h["dropped"] == 0 for h in hosts.values())
    assert wire["discovery"]["bytes"] > 0
    # each link's bytes, topic by topic: the state stream is all on the plant's link, the
    # controls all on the monitor's, and every link's topics add up to what it carried
    assert hosts["plant_sim"]["topics"]["/state"] > 0.5 * wire["/state"]["bytes"]
    assert hosts["trigger_monitor"]["topics"]["/control"] > 0.5 * wire["/control"]["bytes"]
    for h in hosts.values():
        assert sum(h["topics"].values()) == pytest.approx(h["bytes"], abs=len(h["topics"]))
    assert f"({heaviest_topics(hosts['trigger_monitor'], 4)})" in p.stdout
    assert "on the wire" in p.stdout and (
        f"control samples: {n} on the wire (first transmissions), {n} received by the "
        f"meter, {n} published by the monitor") in p.stdout

    # lyapet's decoder reads the captures as Wireshark's dissector does
    for host in NODES:
        theirs, ours = wireshark_counts(pcaps / f"{host}.pcap"), lyapet_counts(
            pcaps / f"{host}.pcap")
        assert theirs[0] == ours[0] and theirs[1] == ours[1], host
        assert sum(ours[0].values()) > 100


@pytest.mark.ros
@root
def test_a_realtime_run_on_the_bed(tmp_path, clean, domain_id, lyapet):
    out = tmp_path / "r.json"
    p = lyapet("net", "acc_distance", "--t-end", "3", "--clock-mode", "realtime", "--json",
               str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["status"] == "complete" and rep["dds"]["messages"]["state"] == 301
    # the standard wire: event records and acknowledgements of the state stream on the
    # control link, multicast discovery, no book rebuilt
    dds, wire = rep["dds"], rep["dds"]["wire"]
    assert dds["wire_setup"] == "standard" and dds["rebuilt"] == {}
    assert dds["net"]["wire"] == "standard" and dds["net"]["discovery_server"] is None
    assert wire["/events"]["data_samples"] == dds["messages"]["control"] == rep["n_events"]
    assert wire["/control"]["transmissions"] == 2 * rep["n_events"]   # one per reader
    assert wire["capture"]["hosts"]["trigger_monitor"]["topics"]["/state"] > 0


@pytest.mark.ros
@root
@pytest.mark.slow
def test_a_lean_event_run_fits_a_20_kbit_control_link(tmp_path, clean, domain_id, lyapet):
    # issue 20's Done-when: completes (within the 120 s it is given), keeps the certificate,
    # at most 2,000 bytes per event on the control link, discovery included
    out = tmp_path / "r.json"
    p = lyapet("net", "acc_distance", "--t-end", "30", "--clock-mode", "realtime",
               "--real-time-factor", "1", "--rate-control", "20kbit", "--wire", "lean",
               "--delay-bound", "0.3", "--timeout", "120", "--json", str(out), timeout=400)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    dds, wire = rep["dds"], rep["dds"]["wire"]
    n = dds["nodes"]["trigger_monitor"]["published"]
    assert rep["status"] == "complete" and rep["decay"]["bound_ok"], rep["decay"]
    # every control on the wire once, for both readers (one multicast copy), as many as
    # the monitor published and the meter received; no event record crossed
    assert wire["/control"]["data_samples"] == dds["messages"]["control"] == n
    assert wire["/control"]["transmissions"] == n == rep["n_events"]
    assert wire.get("/events", {}).get("data_samples", 0) == 0
    assert dds["rebuilt"]["events"] and dds["tally_complete"]
    link = wire["capture"]["hosts"]["trigger_monitor"]
    assert link["bytes"] <= 2000 * n, (link, n)
    assert "/state" not in link["topics"]          # the stream is not acknowledged
    assert dds["net"]["links"]["control"]["rate"] == "20kbit"
    assert dds["net"]["discovery_server"] == f"{dds['net']['addresses']['plant_sim']}:11811"
    # best effort: every sample was taken or counted as missed (sample 0 and the final one
    # were taken: u0 answers the one, the final acknowledgement the other)
    mon = dds["nodes"]["trigger_monitor"]
    assert mon["samples"] + mon["missed_samples"] == 3001


def ns_pids(n) -> list[int]:
    out = subprocess.run(["ip", "netns", "pids", n], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def start_bed(before, *args) -> subprocess.Popen:
    """``lyapet net`` started, once its capture and its node run in each host namespace."""
    proc = subprocess.Popen([str(BIN / "lyapet"), "net", "acc_distance", "--t-end", "300",
                             *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 120

    def hosts_running() -> bool:
        new = [n for n in namespaces() - before if not n.endswith("-br")]
        # each host: its two captures (egress, ingress) and its node
        return len(new) == 3 and all(len(ns_pids(n)) >= 3 for n in new)
    while not hosts_running():
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            raise AssertionError(f"the bed never came up: {proc.communicate()[1][-500:]}")
        time.sleep(0.1)
    return proc


@pytest.mark.ros
@root
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_mid_run_tears_everything_down(clean, domain_id, sig):
    proc = start_bed(namespaces(), "--loss", "0.05", "--delay", "10ms", "--jitter", "2ms")
    try:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130 and err.strip().splitlines()[-1] == "lyapet: interrupted"


@pytest.mark.ros
@root
@pytest.mark.parametrize("then", ["lyapet net --cleanup", "the next lyapet net"])
def test_after_a_sigkill_nothing_runs_on_and_the_bed_is_removed_later(clean, domain_id,
                                                                     then, lyapet):
    """SIGKILL of lyapet net: its nodes and captures die with it (parent-death signal);
    the namespaces, which outlive every process, are removed by ``--cleanup`` or by the
    next run, which finds the bed's owner gone."""
    from lyapet_ros.net.netbed import RECORDS
    before = namespaces()
    proc = start_bed(before, "--delay-control", "20ms", "--wire", "lean")
    try:
        bed = sorted(namespaces() - before)
        tag = bed[0].split("-")[0]
        pids = [p for n in bed for p in ns_pids(n)]
        record = json.loads((RECORDS / f"{tag}.json").read_text())
        element = ns_pids(f"{tag}-br")
        server = [p for p in ns_pids(f"{tag}-plant") if b"fast-discovery-server" in
                  open(f"/proc/{p}/cmdline", "rb").read()]
    finally:
        proc.kill()                               # SIGKILL (and on a failure above)
        proc.communicate()
    # 3 nodes, 6 dumpcaps (each host's egress and ingress), the control link's delay
    # element, the lean wire's discovery server (on the plant's host)
    assert len(pids) >= 11 and record["pid"] == proc.pid and len(server) == 1
    assert len(element) == 1                      # the delay element, in the bridge
    deadline = time.monotonic() + 60
    while any(os.path.exists(f"/proc/{p}") for p in pids) or node_processes():
        assert time.monotonic() < deadline, "a child of the killed run lives on"
        time.sleep(0.05)
    assert set(bed) <= namespaces() and os.path.isdir(record["dir"])   # left behind
    if then == "lyapet net --cleanup":
        p = lyapet("net", "--cleanup")
        assert p.returncode == 0 and p.stdout.strip() == f"removed the stale beds {tag}"
    else:
        p = lyapet("net", "acc_distance", "--t-end", "1", "--no-capture", timeout=300)
        assert p.returncode == 0, p.stderr
    assert namespaces() == before and not os.path.exists(record["dir"])
    assert not (RECORDS / f"{tag}.json").exists()
    assert lyapet("net", "--cleanup").stdout.strip() == "no stale beds"


@pytest.mark.ros
@root
@pytest.mark.slow
def test_a_delayed_control_link_keeps_the_certificate_under_the_delay_aware_rule(
        tmp_path, clean, domain_id, lyapet):
    # issue 19: 50 ms +- 10 ms on the control link (netem, or here the NFQUEUE element),
    # realtime at factor 1; the delay-aware rule designed for 70 ms keeps the guarantee
    out = tmp_path / "r.json"
    p = lyapet("net", "acc_distance", "--t-end", "20", "--clock-mode", "realtime",
               "--delay-control", "50ms", "--jitter-control", "10ms", "--delay-bound", "0.07",
               "--json", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["status"] == "complete" and rep["decay"]["bound_ok"]
    assert rep["decay"]["rate_ok"] and rep["decay"]["certificate_held"]   # on every interval
    a = rep["actuation"]
    assert a["delay_bound"] == 0.07 and a["late_controls"] == 0
    assert a["applied_at"][0] == 0.0                             # u0 from t0
    d = [t_a - t for t_a, t in zip(a["applied_at"], rep["event_times"]) if t_a is not None]
    assert len(d) >= rep["n_events"] - 1 and max(abs(x - 0.07) for x in d[1:]) < 1e-9
    # what the wires saw: the control link's one-way delay, monitor to plant
    link = rep["dds"]["wire"]["link_delay_s"]["control"]["plant_sim"]
    assert link["n"] > 100 and 0.045 <= link["p50"] <= 0.056 and link["max"] <= 0.075
    assert rep["dds"]["wire"]["link_delay_s"]["state"]["trigger_monitor"]["p50"] < 0.005
    # when the controls reached the plant (sim time after their stamp): the link and the
    # monitor's own time
    lag = sorted(rep["dds"]["nodes"]["plant_sim"]["sim_lag_s"][1:])
    assert 0.045 <= lag[len(lag) // 2] <= 0.065
    el = rep["dds"]["net"]["links"]["control"]
    assert el["delay"] == "50ms" and el["jitter"] == "10ms"
    if rep["dds"]["net"]["delayer"] == "nfqueue":
        c = el["delay_element"]
        assert c["held"] == c["released"] > 100 and c["enobufs"] == 0
        assert c["kernel"]["queue_dropped"] == c["kernel"]["user_dropped"] == 0
    assert "actuation delay p50 0.07 / p99 0.07 / max 0.07 s" in p.stdout
    # every control acted at its stamp + 70 ms on the sample grid: the realtime run is the
    # offline sampled reference, event for event, and the replay of its measured delays
    ref = rep["comparison"]["reference"]["event_times"]
    assert len(ref) == rep["n_events"]
    assert max(abs(a - b) for a, b in zip(ref, rep["event_times"])) < 1e-9
    again = tmp_path / "again.json"
    q = lyapet("simulate", "acc_distance", "--t-end", "20", "--check-period", "0.01",
               "--delay-bound", "0.07", "--delay-trace", str(out), "--json", str(again))
    assert q.returncode == 0, q.stderr
    assert json.loads(again.read_text())["event_times"] == ref


@pytest.mark.ros
@root
@pytest.mark.slow
def test_the_papers_rule_on_a_delayed_link_comes_late(tmp_path, clean, domain_id, lyapet):
    out = tmp_path / "r.json"
    p = lyapet("net", "acc_distance", "--t-end", "16", "--clock-mode", "realtime",
               "--delay-control", "50ms", "--no-capture", "--json", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    a = rep["actuation"]
    acted = sum(t is not None for t in a["applied_at"])    # a last one may act after t_end
    assert a["delay_bound"] == 0.0 and a["late_controls"] == acted - 1 >= 1
    assert a["delay_s"]["p50"] >= 0.045


@pytest.mark.ros
@root
def test_a_pcap_path_that_is_a_file_is_one_line(tmp_path, clean, lyapet, one_line_exit_2):
    f = tmp_path / "file"
    f.write_text("x")
    one_line_exit_2(lyapet("net", "acc_distance", "--pcap", str(f)),
                    f"'--pcap' = '{f}': allowed a directory, not a file")


@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["--loss", "1.0"], "'--loss' = 1.0: allowed 0 <= P < 1"),
    (["--loss", "-1"], "'--loss' = -1.0: allowed 0 <= P < 1"),
    (["--loss-control", "-0.1"], "'--loss-control' = -0.1: allowed 0 <= P < 1"),
    (["--rate", "fast"], "'--rate' = 'fast': allowed a rate from 8kbit to 10gbit"),
    (["--delay-control", "soon"], "'--delay-control' = 'soon': allowed a delay like 10ms"),
    (["--jitter", "2ms"], "'--jitter' = '2ms': allowed a jitter with a --delay"),
    (["--delay", "5ms", "--jitter-state", "x"], "'--jitter-state' = 'x': allowed a jitter "
     "like 2ms"),
    (["--delay", "11s"], "'--delay' = '11s': allowed a delay of at most 10s"),
])
def test_bad_impairments_are_one_line(args, needle, lyapet, one_line_exit_2):
    one_line_exit_2(lyapet("net", "acc_distance", *args), needle)


def test_without_root_one_line(monkeypatch, capsys):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert main(["net", "acc_distance"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["lyapet: error: lyapet net needs root (network namespaces, veth links, "
                   "nftables): run it as root"]



def test_the_shipped_fast_dds_profile_is_the_beds():
    shipped = (ROOT / "config" / "fastdds_udp.xml").read_text()
    assert shipped == FASTDDS_PROFILE
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ElementTree.fromstring(shipped)
    assert root.find(".//f:transport_descriptor/f:type", ns).text == "UDPv4"
    assert root.find(".//f:heartbeatPeriod/f:nanosec", ns).text == "20000000"


@pytest.mark.ros
@root
def test_a_fleet_across_two_bed_hosts_closes_every_tally(tmp_path, clean, domain_id, lyapet):
    # issue 21's Done-when: --hosts 2, the plant and monitor of each vehicle on different
    # hosts, the same per-vehicle tallies as on one machine, each host's wire bytes by
    # topic group, and what the wire carried against what the meters booked
    out = tmp_path / "fleet.json"
    p = lyapet("fleet", "acc_distance", "--vehicles", "4", "--hosts", "2", "--t-end", "3",
               "--json", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    cars, agg, hosts = rep["vehicles"], rep["aggregate"], rep["hosts_wire"]
    assert agg["callback_errors"] == {}           # no node of either host's worker
    assert agg["hosts"] == 2 and agg["processes"] == 2
    assert agg["all_tallies_closed"] and agg["all_complete"]
    for c in cars:
        assert c["status"] == "complete" and c["tally_complete"], c
        assert c["samples_published"] == c["messages"]["state"] == 301
        assert c["monitor_published"] == c["messages"]["control"] == c["n_events"] >= 1
        assert c["hosts"]["plant"] == c["hosts"]["meter"] != c["hosts"]["monitor"]
        # every state and control the meter booked crossed the wire: the captures saw
        # each sample (first transmissions and any repairs counted apart); a sample the
        # plant published again (no acknowledgement within resend_after) may add one
        wire_state = rep["wire"][f"{c['namespace']}/state"]
        assert 301 <= wire_state["data_samples"] <= 301 + c["resends"]
        assert rep["wire"][f"{c['namespace']}/control"]["data_samples"] == c["n_events"]
    assert [c["hosts"]["plant"] for c in cars] == ["host1", "host2", "host1", "host2"]
    assert set(hosts) == {"host1", "host2"}
    for h in hosts.values():
        assert h["nodes"] == {"meter": 2, "monitor": 2, "plant": 2}
        assert h["topic_groups"]["state"] > 0 and h["topic_groups"]["control"] > 0
        assert sum(h["topic_groups"].values()) == pytest.approx(h["bytes"], abs=50)
    assert rep["net"]["transport"] == "UDPv4 only"
    assert set(rep["net"]["links"]) == {"host1", "host2"}
    assert "host1: 2 meters, 2 monitors, 2 plants; sent" in p.stdout
    assert "every vehicle complete: yes" in p.stdout
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert "lyapet_ros.tools.fleet_worker" not in ps


@pytest.mark.ros
@root
def test_after_a_sigkill_of_a_fleet_across_hosts_nothing_runs_on(clean, domain_id, lyapet):
    """SIGKILL of ``lyapet fleet --hosts 2``: its workers and captures die with it; the
    namespaces are removed by ``lyapet net --cleanup``, which finds the owner gone."""
    from lyapet_ros.net.netbed import RECORDS
    before = namespaces()
    proc = subprocess.Popen([str(BIN / "lyapet"), "fleet", "acc_distance", "--vehicles", "2",
                             "--hosts", "2", "--t-end", "300"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120

        def hosts_running() -> bool:     # each host: two captures and its worker
            new = [n for n in namespaces() - before if not n.endswith("-br")]
            return len(new) == 2 and all(len(ns_pids(n)) >= 3 for n in new)
        while not hosts_running():
            assert time.monotonic() < deadline and proc.poll() is None, "no bed came up"
            time.sleep(0.1)
        bed = sorted(namespaces() - before)
        tag = bed[0].split("-")[0]
        pids = [p for n in bed for p in ns_pids(n)]
    finally:
        proc.kill()
        proc.communicate()
    assert len(pids) >= 6 and all(n.startswith(f"{tag}-") for n in bed)
    deadline = time.monotonic() + 60
    while any(os.path.exists(f"/proc/{p}") for p in pids):
        assert time.monotonic() < deadline, "a worker or capture of the killed fleet lives on"
        time.sleep(0.05)
    p = lyapet("net", "--cleanup")
    assert p.returncode == 0 and p.stdout.strip() == f"removed the stale beds {tag}"
    assert namespaces() == before and not (RECORDS / f"{tag}.json").exists()
    # nor its key and working files (a SIGKILL left them, the cleanup found them)
    assert not list(Path(tempfile.gettempdir()).glob(f"lyapet-*-{proc.pid}-*"))


def test_a_bed_slower_than_the_delay_bound_is_said_before_the_run():
    """The delay bound covers the whole loop: state link plus control link, each its delay
    plus jitter (the README's 50 ms +- 10 ms on both links is a 120 ms loop)."""
    from lyapet_ros.net.netbed import Link, NetConfig, delay_bound_warning
    both = Link(delay="50ms", jitter="10ms")
    text = delay_bound_warning(NetConfig(state=both, control=both), 0.07)
    assert text.startswith("the bed's loop delay, 0.12 s (state link 0.06 s + control link "
                           "0.06 s, delay plus jitter), exceeds delay_bound = 0.07 s")
    assert delay_bound_warning(NetConfig(state=both, control=both), 0.12) is None
    assert delay_bound_warning(NetConfig(control=both), 0.07) is None
    assert delay_bound_warning(NetConfig(state=both, control=both), 0.0) is None
