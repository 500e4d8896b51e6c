"""The ``lyapet`` command line: ``simulate`` (offline) and ``run`` (over DDS).

User errors (a missing file, an unknown scenario, a parameter out of range) print one
line and exit with code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Sequence

from lyapet_plant_sim.params import ParameterError

from .scenario import ConfigError, Scenario, load_scenario
from .strategies import STRATEGIES

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def _scenario_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", metavar="CONFIG",
                   help="scenario params file (config/*.yaml) or scenario name, "
                        "e.g. acc_distance")
    p.add_argument("--t-end", type=float, default=None, metavar="T",
                   help="horizon [s] (default: the scenario's t_end)")
    p.add_argument("--sigma", type=float, default=None, metavar="S",
                   help="decay fraction sigma in (0, 1) (default: the scenario's)")
    p.add_argument("--json", default=None, metavar="OUT", help="write the JSON report here")
    p.add_argument("--strategy", default=None, choices=STRATEGIES,
                   help="triggering strategy (default: the scenario's)")
    p.add_argument("--period", type=float, default=None, metavar="P",
                   help="periodic / petc period [s]; 0 = from the theory")
    p.add_argument("--tau-scale", type=float, default=None, metavar="C",
                   help="self-triggered: update at t_n + C tau(x_n)")
    p.add_argument("--plot", default=None, metavar="OUT.png", help="write a PNG plot here")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lyapet`` (``--help`` lists every option with its default)."""
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = _Parser(prog="lyapet", formatter_class=fmt,
                     description="Lyapunov event-triggered control with a known convergence "
                                 "rate (Proskurnikov & Mazo): offline simulation and ROS 2 runs.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sim = sub.add_parser("simulate", formatter_class=fmt,
                         help="offline run of the event-triggered algorithm, eq. (alg1)",
                         description="Offline run of eq. (alg1): exact event localisation, or "
                                     "the trigger checked every H seconds (--sample-period).")
    _scenario_arg(sim)
    sim.add_argument("--sample-period", type=float, default=None, metavar="H",
                     help="check the trigger only at t = k H (the DDS reference); "
                          "default: exact (continuous monitoring)")
    sim.add_argument("--max-step", type=float, default=0.01, metavar="D",
                     help="event scan / integration step bound [s] of the exact mode")
    sim.add_argument("--locator", choices=("scan", "ivp"), default="scan",
                     help="exact-event locator: ZOH flow scan + brentq, or solve_ivp events")
    sim.add_argument("--max-events", type=int, default=100000, metavar="N",
                     help="Zeno guard: end the run (status max_events) after N events")
    sim.add_argument("--min-inter-event", type=float, default=0.0, metavar="T",
                     help="Zeno guard: end the run (status min_inter_event) when two events "
                          "are closer than T seconds; 0 = off")
    run = sub.add_parser("run", formatter_class=fmt,
                         help="run plant_sim, trigger_monitor and traffic_meter over DDS",
                         description="Launch-free DDS run of the scenario: the three nodes in "
                                     "one process on one executor (default) or as three OS "
                                     "processes (--processes), with the DDS-measured traffic "
                                     "printed next to the offline sampled reference.")
    _scenario_arg(run)
    run.add_argument("--processes", action="store_true",
                     help="start the nodes as three processes from their console scripts")
    run.add_argument("--clock-mode", choices=("lockstep", "realtime"), default=None,
                     help="override the scenario's clock_mode")
    run.add_argument("--real-time-factor", type=float, default=None, metavar="F",
                     help="sim seconds per wall second in realtime mode")
    run.add_argument("--sample-period", type=float, default=None, metavar="H",
                     help="override the scenario's sample_period (the reference uses it too)")
    run.add_argument("--executor", choices=("single", "events"), default="single",
                     help="in-process executor: rclpy's SingleThreadedExecutor or the "
                          "experimental C++ EventsExecutor (about 3x the throughput)")
    run.add_argument("--timeout", type=float, default=900.0, metavar="S",
                     help="give up after this many wall seconds")
    run.add_argument("--record", default=None, metavar="RUN.mcap",
                     help="record state, control, events and /clock to an MCAP file "
                          "(ROS 2 profile, as ros2 bag record -s mcap writes)")

    plot = sub.add_parser("plot", formatter_class=fmt, help="plot a JSON report as one PNG",
                          description="States, V against its bound (log scale), control, an "
                                      "event raster and an inter-event histogram.")
    plot.add_argument("report", metavar="REPORT.json", help="report of simulate or run")
    plot.add_argument("--out", default=None, metavar="OUT.png",
                      help="output file (default: the report's name with .png)")

    topic = sub.add_parser("topic", formatter_class=fmt,
                           help="inspect ROS 2 topics (ros2 topic is not on PyPI)",
                           description="list, echo, hz and events for any ROS 2 topic.")
    verbs = topic.add_subparsers(dest="verb", required=True, parser_class=_Parser)
    tl = verbs.add_parser("list", formatter_class=fmt, help="topics in the graph")
    tl.add_argument("-t", "--show-types", action="store_true", help="show the types")
    tl.add_argument("--wait", type=float, default=2.0, help="discovery time [s]")
    for verb, text in (("echo", "print messages as YAML"),
                       ("hz", "rate from arrival times, like ros2 topic hz"),
                       ("events", "sparse event traffic: count, inter-arrival times by "
                                  "stamp and by arrival, histogram")):
        v = verbs.add_parser(verb, formatter_class=fmt, help=text, description=text)
        v.add_argument("topic", metavar="TOPIC")
        v.add_argument("--duration", type=float, default=float("inf"), metavar="S",
                       help="stop after S seconds (default: until Ctrl-C)")
        if verb == "echo":
            v.add_argument("--once", action="store_true", help="print one message and exit")
        if verb == "hz":
            v.add_argument("--window", type=int, default=10000, metavar="N",
                           help="intervals in the rate window")
        if verb == "events":
            v.add_argument("--quiet", action="store_true", help="no live histogram")
    for v in verbs.choices.values():
        v.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None,
                       dest="ros_args", help="ROS arguments (e.g. -r __ns:=/car1)")

    cmp_ = sub.add_parser("compare", formatter_class=fmt,
                          help="every strategy on one scenario, side by side",
                          description="Run event, self, periodic, petc (guaranteed and "
                                      "practical), predictive, the Tabuada and Seuret "
                                      "baselines and the continuous controller on the "
                                      "scenario and print one table.")
    _scenario_arg(cmp_)
    cmp_.add_argument("--dds", action="store_true",
                      help="also run each strategy through the nodes (lockstep)")
    cmp_.add_argument("--markdown", default=None, metavar="OUT", help="write a Markdown table")
    cmp_.add_argument("--executor", choices=("single", "events"), default="single",
                      help="executor of the --dds runs")
    cmp_.add_argument("--max-events", type=int, default=5000, metavar="N",
                      help="cap for guaranteed variants with tiny periods")
    return parser


def _cmd_compare(args: argparse.Namespace) -> int:
    from .compare import compare, format_markdown, format_text
    from .report import write_json

    if args.max_events < 1:
        raise ParameterError("--max-events", args.max_events, "N >= 1")
    scen = _load(args)
    from .runner import RunOptions
    result = compare(scen, max_events=args.max_events, dds=args.dds,
                     dds_options=RunOptions(executor=args.executor))
    print(format_text(result))
    if args.json:
        print(f"report: {write_json(result, args.json)}")
    if args.plot:
        from .plot import plot_compare
        print(f"plot: {plot_compare(result, args.plot)}")
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(format_markdown(result))
        print(f"markdown: {args.markdown}")
    return 0


def _load(args: argparse.Namespace) -> Scenario:
    scen = load_scenario(args.config)
    return scen.with_overrides(t_end=args.t_end, sigma=args.sigma,
                               strategy=getattr(args, "strategy", None),
                               period=getattr(args, "period", None),
                               tau_scale=getattr(args, "tau_scale", None))


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .report import format_summary, sim_report, write_json
    from .scenario import strategy_for
    from .simulate import SimConfig, simulate

    if args.sample_period is not None and not args.sample_period > 0:
        raise ParameterError("--sample-period", args.sample_period, "H > 0")
    scen = _load(args)
    cfg = SimConfig(sigma=scen.monitor.sigma, t_end=scen.plant.t_end,
                    sample_period=args.sample_period or 0.0, max_step=args.max_step,
                    locator=args.locator, v_zero=scen.monitor.v_zero,
                    max_events=args.max_events, min_inter_event=args.min_inter_event)
    design = scen.make_design()
    strategy = strategy_for(design, scen.x0, scen.monitor, scen.plant.t_end)
    result = simulate(design, scen.x0, cfg, strategy)
    report = sim_report(result, scen)
    print(f"strategy {strategy.name}: {strategy.note}")
    print(format_summary(report))
    if args.json:
        print(f"report: {write_json(report, args.json)}")
    if args.plot:
        from .plot import plot_report
        print(f"plot: {plot_report(report, args.plot)}")
    return 0


def _progress_wanted() -> bool:
    """Progress lines only on a terminal, never in CI or when piped."""
    return sys.stderr.isatty() and not os.environ.get("CI")


def _cmd_plot(args: argparse.Namespace) -> int:
    import json

    from .plot import plot_report

    path = Path(args.report)
    try:
        report = json.loads(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}:{e.lineno}: not a JSON report: {e.msg}") from None
    if "trajectory" not in report:
        raise ConfigError(f"{path}: not a lyapet run report (no trajectory)")
    print(f"plot: {plot_report(report, args.out or path.with_suffix('.png'))}")
    return 0


def _cmd_topic(args: argparse.Namespace) -> int:
    from .topic_tool import main_topic
    return main_topic(args)


def _cmd_run(args: argparse.Namespace) -> int:
    from .report import sim_report, write_json
    from .runner import RunError, RunOptions, compare_with_reference, format_comparison, run_dds
    from .scenario import strategy_for
    from .simulate import SimConfig, simulate

    scen = _load(args).with_overrides(clock_mode=args.clock_mode,
                                      real_time_factor=args.real_time_factor,
                                      sample_period=args.sample_period)
    overrides = {"t_end": scen.plant.t_end, "sigma": scen.monitor.sigma,
                 "sample_period": scen.plant.sample_period,
                 "strategy": scen.monitor.strategy, "period": scen.monitor.period,
                 "tau_scale": scen.monitor.tau_scale,
                 "clock_mode": scen.plant.clock_mode,
                 "real_time_factor": scen.plant.real_time_factor}
    design = scen.make_design()
    ref = sim_report(simulate(design, scen.x0, SimConfig(
        sigma=scen.monitor.sigma, t_end=scen.plant.t_end,
        sample_period=scen.plant.sample_period, v_zero=scen.monitor.v_zero),
        strategy_for(design, scen.x0, scen.monitor, scen.plant.t_end)), scen)
    try:
        if args.record:
            overrides["record"] = str(Path(args.record).resolve())
        report = run_dds(scen, RunOptions(processes=args.processes, timeout=args.timeout,
                                          overrides=overrides, executor=args.executor,
                                          progress=_progress_wanted()))
    except RunError as e:
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 1
    check = compare_with_reference(report, ref) if scen.plant.clock_mode == "lockstep" else None
    report["reference"] = {k: ref[k] for k in ("source", "sample_period", "n_events",
                                               "event_times", "inter_event", "decay")}
    report["reference_check"] = check
    print(f"scenario {scen.name}: {scen.plant.t_end:g} s of sim time over DDS "
          f"({'3 processes' if args.processes else 'one process, one executor'}, "
          f"{scen.plant.clock_mode}) in {report.get('wall_time_s', float('nan')):.2f} s wall")
    print(format_comparison(report, ref, check))
    if args.json:
        print(f"report: {write_json(report, args.json)}")
    if args.plot:
        from .plot import plot_report
        print(f"plot: {plot_report(report, args.plot)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lyapet`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return {"simulate": _cmd_simulate, "run": _cmd_run, "compare": _cmd_compare,
                "plot": _cmd_plot, "topic": _cmd_topic}[args.command](args)
    except (ParameterError, ConfigError) as e:
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
