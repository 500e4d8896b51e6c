"""``lyapet fleet``: its options and its command (see :mod:`lyapet_ros.tools.fleet`)."""
from __future__ import annotations

import argparse
import os
import sys

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_ros.cli.args import check_horizon, check_timeout, param_option, timeout_option
from lyapet_ros.cli.checks import check_option, checked
from lyapet_ros.cli.deadline import timeout_limit
from lyapet_ros.cli.outputs import output_path, write_output
from lyapet_ros.core.node_config import MonitorConfig
from lyapet_ros.core.result import write_json
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.wire import format_fleet

__all__ = ["fleet_parser", "cmd_fleet"]


def fleet_parser(sub) -> None:
    fleet = sub.add_parser("fleet", help="run N vehicles (plant, monitor, meter each) in ROS "
                                         "namespaces /car1 .. /carN, in realtime",
                           description="N plant_sim / trigger_monitor / traffic_meter trios, "
                                       "each in its own ROS namespace, on one DDS domain, "
                                       "in realtime; the vehicles' initial states vary "
                                       "deterministically from --seed; the nodes are grouped "
                                       "into --processes worker processes.")
    fleet.add_argument("config", metavar="CONFIG",
                       help="scenario params file (config/*.yaml) or scenario name")
    fleet.add_argument("--vehicles", type=int, default=5, metavar="N",
                       help="number of vehicles, 1 <= N <= 500 (default: 5)")
    param_option(fleet, "--t-end", RunConfig, "t_end", True, metavar="T")
    param_option(fleet, "--sigma", MonitorConfig, "sigma", True, metavar="S")
    param_option(fleet, "--strategy", MonitorConfig, "strategy", True)
    param_option(fleet, "--period", MonitorConfig, "period", True, metavar="P")
    param_option(fleet, "--wire", RunConfig, "wire", True, metavar="SETUP")
    param_option(fleet, "--real-time-factor", RunConfig, "real_time_factor", True,
                  metavar="F")
    fleet.add_argument("--processes", type=int, default=os.cpu_count() or 2, metavar="P",
                       help="worker processes the vehicles are spread over, P >= 1 "
                            "(default: the number of CPUs)")
    fleet.add_argument("--seed", type=int, default=0, metavar="S",
                       help="seed of the vehicles' initial states, S >= 0 (default: 0)")
    fleet.add_argument("--json", metavar="OUT", help="write the JSON report here (default: "
                                                     "none)")
    check_option(fleet)
    fleet.add_argument("--no-auth", action="store_true",
                       help="run unauthenticated (default: one fresh key for the fleet)")
    bed = fleet.add_argument_group(
        "across hosts", "--hosts K places the workers on K hosts of a test bed (network "
        "namespaces on a bridge, UDPv4; root): one worker per host, a vehicle's plant and "
        "meter on one host and its monitor on the next; the link options impair every "
        "host's egress")
    bed.add_argument("--hosts", type=int, metavar="K",
                     help="bed hosts, 1 <= K <= min(N, 16) (default: none, this machine)")
    bed.add_argument("--loss", type=float, metavar="P", help="drop probability per packet")
    bed.add_argument("--rate", metavar="RATE", help="link rate, e.g. 1mbit")
    bed.add_argument("--delay", metavar="D", help="link delay, e.g. 10ms")
    bed.add_argument("--jitter", metavar="J", help="link delay jitter, e.g. 2ms")
    bed.add_argument("--no-capture", action="store_true",
                     help="no captures (no per-host wire bytes in the report)")
    timeout_option(fleet)


def _bed(args: argparse.Namespace, wire: str):
    """The bed's links for ``--hosts`` (checked: root, tools, impairments), or None."""
    from lyapet_ros.net.capture import check_capture
    from lyapet_ros.net.netbed import Link, NetConfig, check_link, check_net

    link = Link(loss=args.loss or 0.0, rate=args.rate or "", delay=args.delay or "",
                jitter=args.jitter or "")
    if args.hosts is None:
        for name in ("loss", "rate", "delay", "jitter"):
            if getattr(args, name) is not None:
                raise ParameterError(f"--{name}", getattr(args, name),
                                     "a bed link: give --hosts K as well")
        return None
    if not 1 <= args.hosts <= min(args.vehicles, 16):
        raise ParameterError("--hosts", args.hosts,
                             f"1 <= K <= min(N, 16) = {min(args.vehicles, 16)}")
    check_link(link, "")
    net = NetConfig(state=link, control=link, wire=wire)
    check_net(net)
    if not args.no_capture:
        check_capture()
    return net


def cmd_fleet(args: argparse.Namespace) -> int:
    """Run the fleet, print its table, write the report; 1 when it did not finish or a
    vehicle failed, as ``lyapet run`` (ROS is loaded here, when the command runs)."""
    from lyapet_ros.net.netbed import delay_bound_warning
    from lyapet_ros.tools.fleet import FleetOptions, run_fleet
    from lyapet_ros.tools.runner import RunError, RunOptions, default_timeout

    if not 1 <= args.vehicles <= 500:
        raise ParameterError("--vehicles", args.vehicles, "1 <= N <= 500")
    if args.processes < 1:
        raise ParameterError("--processes", args.processes, "P >= 1")
    if args.seed < 0:
        raise ParameterError("--seed", args.seed, "S >= 0 (a seed of numpy's default_rng)")
    check_timeout(args.timeout)
    json_out = output_path(args.json, "--json")
    with timeout_limit(args.timeout) as limit:       # (a Python entry may never return)
        limit.phase = f"loading the scenario {args.config}"
        scen = checked(load_scenario(args.config).with_overrides(
            t_end=args.t_end, sigma=args.sigma, strategy=args.strategy, period=args.period,
            real_time_factor=args.real_time_factor, clock_mode="realtime", wire=args.wire),
            args.no_check)
    check_horizon(scen.run.t_end, scen.run.sample_period)
    net = _bed(args, scen.run.wire)
    warning = None if net is None else delay_bound_warning(net, scen.run.delay_bound)
    if warning is not None:
        print(f"lyapet: warning: {warning}", file=sys.stderr)
    fleet = FleetOptions(vehicles=args.vehicles, processes=args.processes, seed=args.seed,
                         timeout=limit.left() if args.timeout else default_timeout(scen.run),
                         hosts=args.hosts or 0, capture=not args.no_capture,
                         **({"net": net} if net else {}))
    try:
        report = run_fleet(scen, fleet, RunOptions(auth_key_file="" if args.no_auth else None),
                           progress=sys.stderr)
    except RunError as e:
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 1
    print(format_fleet(report))
    if json_out:
        write_output(json_out, lambda p: write_json(report, p))
        print(f"report: {json_out}")
    return 1 if report["aggregate"]["failed"] else 0
