"""Packet capture on the test bed's wires for ``lyapet net``.

Two ``dumpcap`` (Wireshark's capture engine, the one ``tshark`` runs) per host, in the
host's namespace on its ``eth0``: one keeps the packets that host sends (``udp and src host
ADDR``): each packet once, as it left the host's queue (after the rate limit, before the
link's loss and delay, which are in the bridge); the other the packets it receives. A
datagram sent by one host and received by another is the same bytes in both files, so
their capture times give the link's one-way delay (:meth:`Capture.link_delays`; one clock,
the hosts share the kernel). The bridge itself is not the place: it forwards unicast
between ports without any of its own interfaces seeing the packets. Files are bounded
(``-a filesize``) and live in the bed's temporary directory.
"""
from __future__ import annotations

import bisect
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

from lyapet_plant_sim.core.numerics import percentiles
from lyapet_plant_sim.core.params_file import ConfigError
from lyapet_plant_sim.core.process import child_setup
from lyapet_ros.net.netbed import NetBed
from lyapet_ros.net.rtps import Packet, read_pcap, tally

__all__ = ["Capture", "check_capture"]

_MAX_KB = 256 * 1024                    # per host: a run's capture never exceeds 256 MB
_STATS = re.compile(r"Packets received/dropped on interface '[^']+': (\d+)/(\d+)")


def check_capture() -> None:
    """Refuse, with one line, a capture without dumpcap and tshark.

    Raises
    ------
    ConfigError
    """
    missing = [t for t in ("dumpcap", "tshark") if shutil.which(t) is None]
    if missing:
        raise ConfigError(f"lyapet net: {', '.join(missing)} not found (scripts/setup "
                          "installs tshark as root; or run with --no-capture)")


class Capture:
    """The captures of one bed (``start`` before the nodes, ``stop`` after them)."""

    def __init__(self, bed: NetBed, directory: str | Path):
        self.bed = bed
        self.dir = Path(directory)
        self.files = {h: self.dir / f"{h}.pcap" for h in bed.hosts}
        self.received = {h: self.dir / f"{h}.in.pcap" for h in bed.hosts}
        self._procs: dict[str, subprocess.Popen] = {}
        self.stats: dict[str, dict] = {}

    def start(self, timeout: float = 15.0) -> None:
        """Start one capture per host and wait until each is capturing.

        Raises
        ------
        ConfigError
            When a capture does not start within ``timeout`` s (its message included).
        """
        for host in self.bed.hosts:
            for key, filt, out in ((host, "", self.files[host]),
                                   (f"{host}.in", "not ", self.received[host])):
                err = open(self.dir / f"{key}.dumpcap.log", "w")
                self._procs[key] = subprocess.Popen(
                    [*self.bed.prefix(host), "dumpcap", "-i", "eth0", "-f",
                     f"udp and {filt}src host {self.bed.addr[host]}", "-P", "-a",
                     f"filesize:{_MAX_KB}", "-w", str(out)],
                    stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL,
                    preexec_fn=child_setup())
                err.close()
        deadline = time.monotonic() + timeout
        for host, proc in self._procs.items():
            while "Capturing on" not in self._log(host):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise ConfigError(f"lyapet net: the capture on {host} did not start: "
                                      f"{self._log(host).strip()[-300:]}")
                time.sleep(0.02)

    def _log(self, host: str) -> str:
        try:
            return (self.dir / f"{host}.dumpcap.log").read_text(errors="replace")
        except OSError:
            return ""

    def stop(self) -> None:
        """Stop every capture (SIGINT: dumpcap flushes its file and prints its counts)."""
        for proc in self._procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for host, proc in self._procs.items():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            m = _STATS.search(self._log(host))
            if host in self.bed.hosts:
                self.stats[host] = ({"received": int(m.group(1)), "dropped": int(m.group(2))}
                                    if m else {"received": None, "dropped": None})

    def packets(self) -> Iterator[Packet]:
        """Every captured datagram, host by host (each host's egress totals, frames and
        bytes, counted into :attr:`stats` on the way)."""
        for host in self.bed.hosts:
            st = self.stats.setdefault(host, {})
            st["frames"] = st["bytes"] = 0
            if self.files[host].exists():
                for p in read_pcap(self.files[host]):
                    st["frames"] += p.frames
                    st["bytes"] += p.wire_len
                    yield p

    def link_delays(self) -> dict:
        """Each link's one-way delay as the wires saw it: for the datagrams a host sent
        (its egress capture) that another host received (that host's ingress capture, the
        same bytes), ``{link: {receiver: {n, p50, p99, max}}}`` in seconds (bytes sent
        more than once, such as discovery announcements, count from the latest copy sent
        before they came)."""
        out = {}
        for link, sender, _ in self.bed.links():
            sent: dict[bytes, list[float]] = {}
            if self.files[sender].exists():
                for p in read_pcap(self.files[sender]):
                    sent.setdefault(p.payload, []).append(p.t)
            addr = self.bed.addr[sender]
            per = {}
            for host in self.bed.hosts:
                if host == sender or not self.received[host].exists():
                    continue
                d = []
                for p in read_pcap(self.received[host]):
                    ts = sent.get(p.payload) if p.src == addr else None
                    i = bisect.bisect_right(ts, p.t) if ts else 0
                    if i:                          # the latest copy sent before it came
                        d.append(p.t - ts[i - 1])
                per[host] = percentiles(d)
            out[link] = per
        return out

    def report(self) -> dict:
        """Stop, decode and tally: the report's ``wire`` (topics, ``discovery``, and
        ``capture``: per host, what it sent -- frames and bytes, its link's load -- and
        the packets the capture itself received and dropped)."""
        self.stop()
        sources: dict = {}
        wire = tally(self.packets(), sources)
        for host, addr in self.bed.addr.items():
            topics = sources.get(addr, {})
            self.stats.setdefault(host, {})["topics"] = {
                k: round(v) for k, v in sorted(topics.items(), key=lambda kv: -kv[1])}
        return {**wire, "link_delay_s": self.link_delays(), "capture": {
            "tool": "dumpcap", "point": "each host's eth0, its own egress (and, for the link "
            "delays, its ingress)", "hosts": self.stats}}
