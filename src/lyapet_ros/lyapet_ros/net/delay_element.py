"""A delay element on NFQUEUE for the test bed, where the kernel has no ``netem``.

The bed's bridge namespace sends each link's UDP packets to a netfilter queue (the xt
``NFQUEUE`` target, selected by bridge port with ``physdev``; never with
``--queue-bypass``, which would let packets pass undelayed while the element is not
there). This program, run in that namespace, reads each queued packet's metadata only
(``NFQNL_COPY_META``: no payload, no checksum), and gives its verdict ``NF_ACCEPT`` once
``arrival + delay + jitter w`` has passed, w uniform on [-1, 1] from a seeded generator
(netem's default). Verdicts are given late and, with jitter, out of order, as netem
reorders; ``--keep-order`` releases no packet before one that came earlier.

Raw netlink, standard library only (``NETLINK_NETFILTER``). The queue's length limit is
raised to hold ``rate x (delay + jitter)`` with margin and the socket's receive buffer
with it; what the kernel dropped anyway (queue full, buffer overrun) is read from
``/proc/net/netfilter/nfnetlink_queue`` and reported. On SIGTERM or SIGINT the element
accepts what it holds, writes its counts (held, released, dropped) to ``--stats`` and
exits; the bed kills it with its namespace in any case. The module is ROS-free.

Usage (as root, in the namespace)::

    python -m lyapet_ros.net.delay_element --queue 1 --delay 0.05 --jitter 0.01 \\
        --seed 7 --ready READY --stats STATS.json
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import select
import signal
import socket
import struct
import sys
import time
from pathlib import Path

__all__ = ["DelayElement", "main", "queue_counters"]

NETLINK_NETFILTER = 12
NFNL_SUBSYS_QUEUE = 3
NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG = 0, 1, 2
NFQA_CFG_CMD, NFQA_CFG_PARAMS, NFQA_CFG_QUEUE_MAXLEN = 1, 2, 3
NFQNL_CFG_CMD_BIND = 1
NFQNL_COPY_META = 1
NFQA_PACKET_HDR, NFQA_VERDICT_HDR = 1, 2
NF_ACCEPT = 1
NLM_F_REQUEST, NLM_F_ACK = 1, 4
NLMSG_ERROR = 2
_HDR = struct.Struct("=IHHII")                 # nlmsghdr
_GEN = struct.Struct("=BBH")                   # nfgenmsg (res_id big-endian, packed by hand)

#: the kernel's own queue bound is 1024 packets; the element's default, with room for a
#: 2,000 packets/s link held 1 s
QUEUE_MAXLEN = 8192
RCVBUF = 8 << 20


def _attr(kind: int, payload: bytes) -> bytes:
    n = 4 + len(payload)
    return struct.pack("=HH", n, kind) + payload + b"\0" * (-n % 4)


def _message(kind: int, queue: int, attrs: bytes, flags: int = NLM_F_REQUEST,
             seq: int = 0) -> bytes:
    body = _GEN.pack(socket.AF_UNSPEC, 0, socket.htons(queue)) + attrs
    return _HDR.pack(_HDR.size + len(body), (NFNL_SUBSYS_QUEUE << 8) | kind, flags, seq, 0
                     ) + body


def _attrs(data: bytes) -> dict[int, bytes]:
    out, i = {}, 0
    while i + 4 <= len(data):
        n, kind = struct.unpack_from("=HH", data, i)
        if n < 4:
            break
        out[kind & 0x7FFF] = data[i + 4:i + n]
        i += (n + 3) & ~3
    return out


def queue_counters(queue: int) -> dict | None:
    """The kernel's counters of ``queue`` in this namespace: packets waiting, dropped
    because the queue was full (``queue_dropped``) and because the netlink socket could not
    take them (``user_dropped``); None when the queue is not bound."""
    try:
        lines = Path("/proc/net/netfilter/nfnetlink_queue").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if f and int(f[0]) == queue:
            return {"waiting": int(f[2]), "queue_dropped": int(f[5]),
                    "user_dropped": int(f[6])}
    return None


class _Stop(Exception):
    """SIGTERM or SIGINT: raised from the handler, so that a blocking wait ends too."""


class DelayElement:
    """One bound queue and the packets it holds (see the module docstring).

    Parameters
    ----------
    queue : int
        The NFQUEUE number.
    delay, jitter : float
        Seconds; each packet is held delay + jitter w, w uniform on [-1, 1], at least 0.
    seed : int
        Seed of the jitter.
    keep_order : bool
        Release no packet before one that came earlier.
    """

    def __init__(self, queue: int, delay: float, jitter: float = 0.0, seed: int = 0,
                 keep_order: bool = False, maxlen: int = QUEUE_MAXLEN):
        self.queue, self.delay, self.jitter = queue, delay, jitter
        self.keep_order, self.maxlen = keep_order, maxlen
        self.rng = random.Random(seed)
        self.held: list[tuple[int, int, int]] = []   # heap of (release ns, arrival order, id)
        self.counts = {"held": 0, "released": 0, "max_waiting": 0, "enobufs": 0}
        self._order = 0
        self._last_release = 0
        self.sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, 33, RCVBUF)     # SO_RCVBUFFORCE
        except OSError:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        self.sock.bind((0, 0))
        self._configure()

    def _configure(self) -> None:
        cmd = struct.pack("=BxH", NFQNL_CFG_CMD_BIND, socket.htons(socket.AF_INET))
        params = struct.pack(">IB", 0, NFQNL_COPY_META)      # copy_range, copy_mode (packed)
        maxlen = struct.pack(">I", self.maxlen)
        for i, attrs in enumerate((_attr(NFQA_CFG_CMD, cmd), _attr(NFQA_CFG_PARAMS, params),
                                   _attr(NFQA_CFG_QUEUE_MAXLEN, maxlen))):
            self.sock.send(_message(NFQNL_MSG_CONFIG, self.queue, attrs,
                                    NLM_F_REQUEST | NLM_F_ACK, seq=i + 1))
            self._ack(i + 1)

    def _ack(self, seq: int) -> None:
        data = self.sock.recv(65536)
        n, kind, _, got, _ = _HDR.unpack_from(data)
        if kind == NLMSG_ERROR:
            err = struct.unpack_from("=i", data, _HDR.size)[0]
            if err != 0:
                raise OSError(-err, f"NFQUEUE {self.queue}: configuration {seq} refused: "
                              f"{os.strerror(-err)}")

    def _hold_for(self) -> int:
        d = self.delay + (self.jitter * self.rng.uniform(-1.0, 1.0) if self.jitter else 0.0)
        return round(max(d, 0.0) * 1e9)

    def _receive(self, now: int) -> None:
        try:
            data = self.sock.recv(1 << 20, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return
        except OSError as e:                        # ENOBUFS: the kernel dropped some
            if e.errno == 105:
                self.counts["enobufs"] += 1
                return
            raise
        i = 0
        while i + _HDR.size <= len(data):
            n, kind, _, _, _ = _HDR.unpack_from(data, i)
            if n < _HDR.size:
                break
            if kind & 0xFF == NFQNL_MSG_PACKET and kind >> 8 == NFNL_SUBSYS_QUEUE:
                hdr = _attrs(data[i + _HDR.size + _GEN.size:i + n]).get(NFQA_PACKET_HDR)
                if hdr is not None:
                    pid = struct.unpack_from(">I", hdr)[0]
                    release = now + self._hold_for()
                    if self.keep_order:
                        release = max(release, self._last_release)
                        self._last_release = release
                    heapq.heappush(self.held, (release, self._order, pid))
                    self._order += 1
                    self.counts["held"] += 1
            i += (n + 3) & ~3
        self.counts["max_waiting"] = max(self.counts["max_waiting"], len(self.held))

    def _release(self, now: int, everything: bool = False) -> None:
        out = []
        while self.held and (everything or self.held[0][0] <= now):
            _, _, pid = heapq.heappop(self.held)
            out.append(_message(NFQNL_MSG_VERDICT, self.queue, _attr(
                NFQA_VERDICT_HDR, struct.pack(">II", NF_ACCEPT, pid))))
        for k in range(0, len(out), 64):            # verdicts in batches of one sendmsg
            self.sock.send(b"".join(out[k:k + 64]))
        self.counts["released"] += len(out)

    def run(self) -> None:
        """Hold and release until SIGTERM or SIGINT, then release what is held."""
        try:
            while True:
                now = time.monotonic_ns()
                self._release(now)
                wait = ((self.held[0][0] - now) * 1e-9 if self.held else 0.2)
                r, _, _ = select.select([self.sock], [], [], min(max(wait, 0.0), 0.2))
                if r:
                    for _ in range(64):             # drain what is there
                        before = self.counts["held"]
                        self._receive(time.monotonic_ns())
                        if self.counts["held"] == before:
                            break
        except _Stop:
            pass
        finally:
            self._release(0, everything=True)

    def stats(self) -> dict:
        """The element's counts and the kernel's."""
        return {"queue": self.queue, "delay_s": self.delay, "jitter_s": self.jitter,
                "keep_order": self.keep_order, **self.counts,
                "kernel": queue_counters(self.queue)}


def _stop(signum, frame) -> None:
    raise _Stop


def main(argv: list[str] | None = None) -> int:
    """The element's command line (see the module docstring)."""
    p = argparse.ArgumentParser(prog="lyapet-delay-element", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--queue", type=int, required=True)
    p.add_argument("--delay", type=float, required=True)
    p.add_argument("--jitter", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--keep-order", action="store_true")
    p.add_argument("--maxlen", type=int, default=QUEUE_MAXLEN)
    p.add_argument("--ready", help="touch this file once the queue is bound")
    p.add_argument("--stats", help="write the counts here (JSON) at exit")
    a = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        el = DelayElement(a.queue, a.delay, a.jitter, a.seed, a.keep_order, a.maxlen)
    except _Stop:
        return 0
    except OSError as e:
        print(f"lyapet-delay-element: {e}", file=sys.stderr)
        return 1
    if a.ready:
        Path(a.ready).write_text("ready\n")
    try:
        el.run()
    finally:
        if a.stats:
            Path(a.stats).write_text(json.dumps(el.stats()) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
