"""``lyapet net``: the nodes on three emulated hosts (network namespaces, root only). The
bed and the run load when the command runs."""
from __future__ import annotations

import argparse
import shutil
import sys
from collections.abc import Callable
from typing import Any

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_ros.cli.args import param_option, timeout_option
from lyapet_ros.cli.outputs import output_dir
from lyapet_ros.offline.scenario import load_scenario

__all__ = ["net_parser", "cmd_net"]


def net_parser(sub, scenario_args: Callable) -> None:
    """The ``net`` command's parser (``scenario_args(p, optional)``: the scenario options
    every running command shares)."""
    net = sub.add_parser("net", help="run the nodes on three emulated hosts (network "
                                     "namespaces, root only)",
                         description="plant_sim, trigger_monitor and traffic_meter each in a "
                                     "network namespace of its own, joined by veth links to a "
                                     "bridge; Fast DDS over UDPv4 only; the state link (plant "
                                     "egress) and the control link (monitor egress) impaired "
                                     "per direction. Everything is removed at the end.")
    scenario_args(net, optional=True)             # (none with --cleanup)
    param_option(net, "--wire", RunConfig, "wire", True, metavar="SETUP")
    param_option(net, "--clock-mode", RunConfig, "clock_mode", True)
    param_option(net, "--real-time-factor", RunConfig, "real_time_factor", True, metavar="F")
    param_option(net, "--sample-period", RunConfig, "sample_period", True, metavar="H")
    for what, kw, help_ in (
            ("loss", {"type": float, "metavar": "P"}, "drop probability of UDP packets, "
             "0 <= P < 1"),
            ("rate", {"metavar": "R"}, "link rate limit (tc tbf), 8kbit to 10gbit, like "
             "1mbit or 20kbit"),
            ("delay", {"metavar": "D"}, "link delay, like 50ms (tc netem where the kernel has "
             "it, else lyapet's NFQUEUE delay element in the bridge)"),
            ("jitter", {"metavar": "J"}, "uniform jitter of the delay, like 10ms (each packet "
             "held D +- J; reorders, as netem does)")):
        net.add_argument(f"--{what}", help=f"{help_}, both links (default: none)", **kw)
        for d in ("state", "control"):
            net.add_argument(f"--{what}-{d}", help=f"{what} of the {d} link only (default: "
                             f"--{what})", **kw)
    net.add_argument("--keep-order", action="store_true",
                     help="a jittered link releases no packet before one that came earlier "
                          "(default: reorder, as netem does)")
    net.add_argument("--delay-seed", type=int, default=0, metavar="S",
                     help="seed of the delay element's jitter, S >= 0 (default: 0)")
    net.add_argument("--heartbeat", type=float, default=20.0, metavar="MS",
                     help="Fast DDS reliable writers' heartbeat period, 1 <= MS <= 10000 "
                          "(default: 20; Fast DDS's own is 3000)")
    net.add_argument("--no-capture", action="store_true",
                     help="do not capture the wires (default: dumpcap on every host, RTPS "
                          "decoded into the report's dds.wire)")
    net.add_argument("--pcap", metavar="DIR",
                     help="keep the captures (one pcap per host) in DIR (default: deleted)")
    net.add_argument("--cleanup", action="store_true",
                     help="only remove the beds of runs whose owner is gone (a SIGKILLed "
                          "lyapet net), then exit; every run does this first anyway")
    timeout_option(net)


def cmd_net(args: argparse.Namespace, run_and_report: Callable) -> int:
    """Run the scenario on a test bed of three hosts (``run_and_report(args, options, mode,
    more)``: the run, its comparison with the offline reference and its outputs)."""
    from lyapet_plant_sim.core.process import remove_stale_dirs
    from lyapet_ros.net.capture import Capture, check_capture
    from lyapet_ros.net.netbed import (
        Link,
        NetBed,
        NetConfig,
        check_link,
        check_net,
        remove_stale_beds,
    )
    from lyapet_ros.tools.runner import RunOptions

    if args.cleanup:
        check_net(NetConfig())                         # root, ip
        removed = remove_stale_beds()
        remove_stale_dirs()                            # (their keys and working files)
        print("removed the stale beds " + ", ".join(removed) if removed else
              "no stale beds")
        return 0
    if args.config is None:
        raise ParameterError("CONFIG", None, "a scenario params file or name (or --cleanup)")

    def link(d: str) -> Link:
        return Link(loss=_either(args, "loss", d, 0.0), rate=_either(args, "rate", d, ""),
                    delay=_either(args, "delay", d, ""), jitter=_either(args, "jitter", d, ""))
    check_link(Link(loss=args.loss or 0.0, rate=args.rate or "", delay=args.delay or "",
                    jitter=args.jitter or ""),
               "")                                     # --loss, --rate, --delay by name
    net = NetConfig(state=link("state"), control=link("control"),
                    heartbeat_ms=args.heartbeat, keep_order=args.keep_order,
                    delay_seed=args.delay_seed, wire=RunConfig(wire=args.wire).wire if (
                        args.wire) else load_scenario(args.config).run.wire)
    check_net(net)
    if not args.no_capture:
        check_capture()
    pcap = output_dir(args.pcap, "--pcap")
    _warn_delay_bound(args, net)
    with NetBed(net) as bed:
        options = RunOptions(processes=True, timeout=args.timeout, env=bed.env,
                             node_prefix={h: bed.prefix(h) for h in bed.ns})
        cap = None if args.no_capture else Capture(bed, bed.dir)
        if cap is not None:
            cap.start()

        def more() -> dict:
            out = {"net": bed.describe()}
            if cap is not None:
                out["wire"] = cap.report()
                if pcap is not None:
                    for f in cap.files.values():
                        shutil.copy(f, pcap / f.name)
            return out
        return run_and_report(args, options, "3 network namespaces, UDPv4 over a bridge",
                               more)


def _warn_delay_bound(args: argparse.Namespace, net) -> None:
    """One line before the run when the bed's loop delay exceeds the delay bound."""
    from lyapet_ros.net.netbed import delay_bound_warning
    bound = (args.delay_bound if args.delay_bound is not None
             else load_scenario(args.config).run.delay_bound)
    warning = delay_bound_warning(net, bound)
    if warning is not None:
        print(f"lyapet: warning: {warning}", file=sys.stderr)


def _either(args: argparse.Namespace, what: str, direction: str, default: Any) -> Any:
    """``--WHAT-DIRECTION``, else ``--WHAT``, else ``default``."""
    v = getattr(args, f"{what}_{direction}")
    v = getattr(args, what) if v is None else v
    return default if v is None else v
