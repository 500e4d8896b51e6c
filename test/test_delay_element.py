"""The NFQUEUE delay element (issue 19, item 1) on a bridge of its own: two namespaces, a
bridge namespace, UDP between them held delay +- jitter, counted, released in or out of
order, and nothing left behind (SIGTERM releases what it holds)."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from lyapet_ros.net.netbed import has_netem

pytestmark = [pytest.mark.root, pytest.mark.slow]

PROBE = r"""
import socket, struct, sys, time, json
mode = sys.argv[1]
if mode == "recv":
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("0.0.0.0", 9999))
    s.settimeout(float(sys.argv[2]))
    got = []
    open(sys.argv[3], "w").write("ready")
    try:
        while True:
            data, _ = s.recvfrom(2048)
            i, t = struct.unpack("qq", data[:16])
            got.append((i, (time.monotonic_ns() - t) * 1e-9))
    except socket.timeout:
        pass
    print(json.dumps(got))
else:
    n, rate = int(sys.argv[2]), float(sys.argv[3])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.monotonic()
    for i in range(n):
        s.sendto(struct.pack("qq", i, time.monotonic_ns()) + b"x" * 100, ("10.214.0.2", 9999))
        time.sleep(max(t0 + (i + 1) / rate - time.monotonic(), 0))
"""


def sh(*cmd, ns=None):
    subprocess.run((["ip", "netns", "exec", ns] if ns else []) + list(cmd), check=True,
                   capture_output=True)


@pytest.fixture
def bridge(tmp_path):
    """Hosts a (10.214.0.1) and b (10.214.0.2) on a bridge; a's UDP into queue 7."""
    tag = f"lyq{os.getpid() % 100000}"
    ns = {k: f"{tag}-{k}" for k in ("a", "b", "br")}
    try:
        for n in ns.values():
            sh("ip", "netns", "add", n)
        sh("ip", "link", "add", "br0", "type", "bridge", ns=ns["br"])
        sh("ip", "link", "set", "br0", "up", ns=ns["br"])
        for i, h in enumerate(("a", "b")):
            sh("ip", "link", "add", f"{tag}{h}", "netns", ns[h], "type", "veth", "peer",
               "name", f"{tag}p{h}", "netns", ns["br"])
            sh("ip", "link", "set", f"{tag}p{h}", "master", "br0", "up", ns=ns["br"])
            sh("ip", "addr", "add", f"10.214.0.{i + 1}/24", "dev", f"{tag}{h}", ns=ns[h])
            sh("ip", "link", "set", f"{tag}{h}", "up", ns=ns[h])
        sh("iptables", "-A", "FORWARD", "-m", "physdev", "--physdev-in", f"{tag}pa", "-p",
           "udp", "-j", "NFQUEUE", "--queue-num", "7", ns=ns["br"])
        (tmp_path / "probe.py").write_text(PROBE)
        yield ns, tmp_path
    finally:
        for n in ns.values():
            subprocess.run(["ip", "netns", "pids", n], capture_output=True)
            subprocess.run(["ip", "netns", "del", n], capture_output=True)


def element(ns, tmp_path, *args):
    ready, stats = tmp_path / "ready", tmp_path / "stats.json"
    p = subprocess.Popen(["ip", "netns", "exec", ns["br"], sys.executable, "-m",
                          "lyapet_ros.net.delay_element", "--queue", "7", "--ready",
                          str(ready), "--stats", str(stats), *args],
                         stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 20
    while not ready.exists():
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()[1]
        time.sleep(0.01)
    return p, stats


def exchange(ns, tmp_path, n, rate):
    """Send ``n`` datagrams a -> b at ``rate``/s; (index, one-way delay) as b got them."""
    probe, up = str(tmp_path / "probe.py"), tmp_path / "recv.ready"
    recv = subprocess.Popen(["ip", "netns", "exec", ns["b"], sys.executable, probe, "recv",
                             "2", str(up)], stdout=subprocess.PIPE, text=True)
    while not up.exists():
        time.sleep(0.01)
    subprocess.run(["ip", "netns", "exec", ns["a"], sys.executable, probe, "send", str(n),
                    str(rate)], check=True)
    return json.loads(recv.communicate(timeout=60)[0])


def stop(p, stats):
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=10) == 0
    return json.loads(stats.read_text())


@pytest.mark.skipif(has_netem(), reason="the bed uses netem where the kernel has it")
def test_the_element_holds_every_packet_its_delay_and_jitter_and_loses_none(bridge):
    ns, tmp = bridge
    p, stats = element(ns, tmp, "--delay", "0.02", "--jitter", "0.005", "--seed", "3")
    got = exchange(ns, tmp, 1000, 1000.0)
    s = stop(p, stats)
    d = sorted(x for _, x in got)
    assert len(got) == 1000 == s["held"] == s["released"]
    assert s["kernel"]["queue_dropped"] == s["kernel"]["user_dropped"] == s["enobufs"] == 0
    assert 0.0195 <= d[500] <= 0.0225                       # the median: 20 ms
    assert 0.0149 <= d[0] and d[-1] <= 0.035                # 20 +- 5 ms (+ a busy machine)
    assert [i for i, _ in got] != sorted(i for i, _ in got)  # jitter reorders (netem does)


@pytest.mark.skipif(has_netem(), reason="the bed uses netem where the kernel has it")
def test_keep_order_releases_no_packet_before_an_earlier_one(bridge):
    ns, tmp = bridge
    p, stats = element(ns, tmp, "--delay", "0.01", "--jitter", "0.008", "--keep-order")
    got = exchange(ns, tmp, 300, 500.0)
    stop(p, stats)
    assert [i for i, _ in got] == list(range(300))
    assert min(x for _, x in got) >= 0.0019


@pytest.mark.skipif(has_netem(), reason="the bed uses netem where the kernel has it")
def test_sigterm_releases_what_the_element_holds(bridge):
    ns, tmp = bridge
    p, stats = element(ns, tmp, "--delay", "5.0")             # holds everything 5 s
    probe, up = str(tmp / "probe.py"), tmp / "recv.ready"
    recv = subprocess.Popen(["ip", "netns", "exec", ns["b"], sys.executable, probe, "recv",
                             "3", str(up)], stdout=subprocess.PIPE, text=True)
    while not up.exists():
        time.sleep(0.01)
    subprocess.run(["ip", "netns", "exec", ns["a"], sys.executable, probe, "send", "50",
                    "1000"], check=True)
    s = stop(p, stats)
    got = json.loads(recv.communicate(timeout=60)[0])
    assert s["held"] == s["released"] == 50 == len(got)
    assert max(x for _, x in got) < 4.0                       # released, not held 5 s
