"""The ``lyapet`` command line: ``simulate`` (offline), ``run`` (over DDS), ``net`` (on
emulated hosts), ``fleet`` (:mod:`.fleet`), ``compare``, ``plot``, ``topic`` and
``keygen``.

User errors (a missing file, an unknown scenario, a parameter out of range) print one
line and exit with code 2, never a traceback. Defaults, choices and ranges in ``--help``
come from the parameter dataclasses. Commands that need ROS load it when they run, so the
offline commands never import rclpy.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from lyapet_plant_sim.core.flow import IntegrationError
from lyapet_plant_sim.core.numerics import quiet_overflow
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.params_file import ConfigError
from lyapet_plant_sim.core.process import return_large_buffers
from lyapet_plant_sim.core.run_config import PlantConfig, RunConfig
from lyapet_plant_sim.wire.auth import load_key, write_key
from lyapet_ros.cli.args import check_horizon, check_timeout, delay_trace, timeout_option
from lyapet_ros.cli.args import param_option as _param_option
from lyapet_ros.cli.checks import check_option, checked, warn_limits
from lyapet_ros.cli.deadline import DeadlinePassed, timeout_limit
from lyapet_ros.cli.fleet import cmd_fleet, fleet_parser
from lyapet_ros.cli.margin import cmd_margin, margin_parser
from lyapet_ros.cli.net import cmd_net, net_parser
from lyapet_ros.cli.outputs import PLOT_SUFFIXES, output_path, write_output
from lyapet_ros.cli.robustness import cmd_robustness, robustness_parser
from lyapet_ros.core.node_config import MonitorConfig
from lyapet_ros.core.result import RunResult, write_json
from lyapet_ros.core.trigger import CheckedRule, OutOfDomain
from lyapet_ros.offline.recorder import SimConfig
from lyapet_ros.offline.scenario import OFFLINE_SECTION, Scenario, load_scenario
from lyapet_ros.report.compare import compare, format_markdown, format_text
from lyapet_ros.report.parallel import WorkerFailed
from lyapet_ros.report.plot import plot_compare, plot_report
from lyapet_ros.report.text import (
    actuation_lines,
    compare_with_reference,
    format_comparison,
    format_summary,
)
from lyapet_ros.report.wire import format_wire
from lyapet_ros.tools import interrupt

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


#: the plant's departures from the model (lyapet's own): flag, PlantConfig field, metavar
PERTURBATION_OPTIONS = (("--noise", "measurement_noise", "B1,B2,..."),
                        ("--noise-kind", "noise_kind", None),
                        ("--noise-seed", "noise_seed", "S"),
                        ("--disturbance", "disturbance", "NAME:P1:..."),
                        ("--disturbance-seed", "disturbance_seed", "S"),
                        ("--mismatch", "plant_model_params", "KEY=VALUE,..."))


#: the bounds the robust rule is told (lyapet's own): flag, MonitorConfig field, metavar
DECLARED_OPTIONS = (("--noise-bound", "noise_bound", "B1,B2,..."),
                    ("--disturbance-bound", "disturbance_bound", "W"),
                    ("--mismatch-bound", "mismatch_bound", "M"),
                    ("--robust-dwell", "robust_dwell", "J"))


def _scenario_args(p: argparse.ArgumentParser, optional: bool = False) -> None:
    p.add_argument("config", metavar="CONFIG", nargs="?" if optional else None,
                   help="scenario params file (config/*.yaml) or scenario name, "
                        "e.g. acc_distance")
    _param_option(p, "--t-end", RunConfig, "t_end", True, metavar="T")
    _param_option(p, "--sigma", MonitorConfig, "sigma", True, metavar="S")
    _param_option(p, "--strategy", MonitorConfig, "strategy", True)
    _param_option(p, "--sampling", MonitorConfig, "sampling", True)
    _param_option(p, "--period", MonitorConfig, "period", True, metavar="P")
    _param_option(p, "--tau-scale", MonitorConfig, "tau_scale", True, metavar="C")
    _param_option(p, "--delay-bound", RunConfig, "delay_bound", True, metavar="B")
    for flag, name, meta in PERTURBATION_OPTIONS:
        _param_option(p, flag, PlantConfig, name, True, metavar=meta, dest=name)
    for flag, name, meta in DECLARED_OPTIONS:
        _param_option(p, flag, MonitorConfig, name, True, metavar=meta, dest=name)
    p.add_argument("--json", metavar="OUT", help="write the JSON report here (default: none)")
    p.add_argument("--plot", metavar="OUT.png", help="write a PNG plot here (default: none)")
    check_option(p)


def _simulate_parser(sub) -> None:
    sim = sub.add_parser("simulate", help="offline run of a triggering strategy",
                         description="Offline run: exact event localisation, or the trigger "
                                     "checked every H seconds (--check-period H; the DDS "
                                     "run's sample period gives its reference).")
    _scenario_args(sim)
    for flag, name, meta in (("--check-period", "check_period", "H"),
                             ("--max-step", "max_step", "D"), ("--locator", "locator", None),
                             ("--max-events", "max_events", "N"),
                             ("--zeno-gap", "zeno_gap", "T"), ("--delay", "delay", "D"),
                             ("--jitter", "jitter", "J"), ("--delay-seed", "delay_seed", "S")):
        _param_option(sim, flag, SimConfig, name, section=OFFLINE_SECTION, metavar=meta)
    sim.add_argument("--delay-trace", metavar="REPORT.json",
                     help="replay the delays a DDS run measured: each control's arrival at "
                          "the plant after its stamp (plant_sim's sim_lag_s in a lyapet run "
                          "or lyapet net report), in order (default: none)")


def _run_parser(sub) -> None:
    run = sub.add_parser("run", help="run plant_sim, trigger_monitor and traffic_meter over DDS",
                         description="Launch-free DDS run of the scenario: the three nodes in "
                                     "one process on one executor (default) or as three OS "
                                     "processes (--processes), with the DDS-measured traffic "
                                     "printed next to the offline sampled reference.")
    _scenario_args(run)
    _param_option(run, "--wire", RunConfig, "wire", True, metavar="SETUP")
    run.add_argument("--processes", action="store_true",
                     help="start the nodes as three processes from their console scripts "
                          "(default: one process, one executor)")
    _param_option(run, "--clock-mode", RunConfig, "clock_mode", True)
    _param_option(run, "--real-time-factor", RunConfig, "real_time_factor", True, metavar="F")
    _param_option(run, "--sample-period", RunConfig, "sample_period", True, metavar="H")
    run.add_argument("--executor", choices=("events", "single"), default="events",
                     help="in-process executor: rclpy's experimental C++ EventsExecutor or "
                          "the SingleThreadedExecutor (default: events)")
    run.add_argument("--rt-priority", type=int, default=0, metavar="N",
                     help="run the nodes in SCHED_RR at priority N (1-99, as chrt -r N; "
                          "needs root): keeps the pace on a busy machine (default: 0, the "
                          "normal scheduler)")
    timeout_option(run)
    run.add_argument("--record", metavar="RUN.mcap",
                     help="record state, control, events and /clock to an MCAP file (ROS 2 "
                          "profile, as ros2 bag record -s mcap writes) (default: none)")
    auth = run.add_mutually_exclusive_group()
    auth.add_argument("--auth-key-file", metavar="FILE",
                      help="sign and verify state and control with this key file (mode "
                           "0600 or stricter) (default: a fresh key for this run, deleted "
                           "afterwards)")
    auth.add_argument("--no-auth", action="store_true",
                      help="run unauthenticated: any writer on the domain can steer the "
                           "plant (default: authenticated)")


def _topic_parser(sub) -> None:
    topic = sub.add_parser("topic", help="inspect ROS 2 topics (with the PyPI packages alone)",
                           description="list, echo, hz and events for any ROS 2 topic.")
    verbs = topic.add_subparsers(dest="verb", required=True, parser_class=_Parser)
    tl = verbs.add_parser("list", help="topics in the graph")
    tl.add_argument("-t", "--show-types", action="store_true", help="show the types")
    tl.add_argument("--wait", type=float, default=2.0,
                    help="discovery time [s] (default: 2.0)")
    for verb, text in (("echo", "print messages as YAML"),
                       ("hz", "rate from arrival times, like ros2 topic hz"),
                       ("events", "sparse event traffic: count, inter-arrival times by "
                                  "stamp and by arrival, histogram")):
        v = verbs.add_parser(verb, help=text, description=text)
        v.add_argument("topic", metavar="TOPIC")
        v.add_argument("--duration", type=float, default=float("inf"), metavar="S",
                       help="stop after S seconds (default: until Ctrl-C)")
        if verb == "echo":
            v.add_argument("--once", action="store_true", help="print one message and exit")
        if verb == "hz":
            v.add_argument("--window", type=int, default=10000, metavar="N",
                           help="intervals in the rate window (default: 10000)")
        if verb == "events":
            v.add_argument("--quiet", action="store_true", help="no live histogram")
    for v in verbs.choices.values():
        v.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None,
                       dest="ros_args", help="ROS arguments, e.g. -r __ns:=/car1 "
                                             "(default: none)")


def _compare_parser(sub) -> None:
    cmp_ = sub.add_parser("compare", help="every strategy on one scenario, side by side",
                          description="Run every registered strategy (guaranteed and "
                                      "practical variants) on the scenario and print one "
                                      "table.")
    _scenario_args(cmp_)
    cmp_.add_argument("--dds", action="store_true",
                      help="also run each strategy through the nodes (lockstep)")
    cmp_.add_argument("--markdown", metavar="OUT",
                      help="write a Markdown table (default: none)")
    cmp_.add_argument("--executor", choices=("events", "single"), default="events",
                      help="executor of the --dds runs (default: events)")
    cmp_.add_argument("--max-events", type=int, default=5000, metavar="N",
                      help="cap for guaranteed variants with tiny periods (default: 5000)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lyapet`` (``--help`` lists every option with its default)."""
    parser = _Parser(prog="lyapet",
                     description="Lyapunov event-triggered control with a known convergence "
                                 "rate (Proskurnikov & Mazo): offline simulation and ROS 2 runs.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _simulate_parser(sub)
    _run_parser(sub)
    margin_parser(sub, _scenario_args)
    robustness_parser(sub, _scenario_args)
    plot = sub.add_parser("plot", help="plot a JSON report as one PNG",
                          description="States, V against its bound (log scale), control, an "
                                      "event raster and an inter-event histogram.")
    plot.add_argument("report", metavar="REPORT.json", help="report of simulate or run")
    plot.add_argument("--out", metavar="OUT.png",
                      help="output file (default: the report's name with .png)")
    net_parser(sub, _scenario_args)
    fleet_parser(sub)
    _topic_parser(sub)
    _compare_parser(sub)
    key = sub.add_parser("keygen", help="write a fresh key file for auth_key_file",
                         description="A random 256-bit key (64 hex digits) in a new file of "
                                     "mode 0600, for nodes started by hand (ros2 run ... -p "
                                     "auth_key_file:=FILE); lyapet run makes its own.")
    key.add_argument("file", metavar="FILE", help="the key file to create (never overwritten)")
    return parser


def _load(args: argparse.Namespace, **more: Any) -> Scenario:
    """The scenario with the command line's overrides; its output paths checked first."""
    args.json = output_path(args.json, "--json")
    args.plot = output_path(args.plot, "--plot", PLOT_SUFFIXES)
    scen = load_scenario(args.config)
    for w in scen.warnings:
        print(f"lyapet: warning: {w}", file=sys.stderr)
    return checked(scen.with_overrides(
        t_end=args.t_end, sigma=args.sigma, strategy=args.strategy, sampling=args.sampling,
        period=args.period,
        tau_scale=args.tau_scale, delay_bound=args.delay_bound,
        **{name: getattr(args, name) for _, name, _ in PERTURBATION_OPTIONS + DECLARED_OPTIONS},
        **more),
        args.no_check)


def _outputs(args: argparse.Namespace, result: RunResult) -> None:
    if args.json:
        write_output(args.json, lambda p: write_json(result.to_json(), p))
        print(f"report: {args.json}")
    if args.plot:
        write_output(args.plot, lambda p: plot_report(result, p))
        print(f"plot: {args.plot}")


def _check_budget(scen: Scenario, cfg: SimConfig, rule=None) -> None:
    """Refuse a horizon that would not fit in memory, and a checked rule (petc) whose
    period would spend the sample budget on a sliver of the horizon, before the run."""
    step, what = ((cfg.check_period, "t_end / check_period") if cfg.mode == "sampled"
                  else (cfg.max_step, "t_end / max_step"))
    if scen.run.t_end / step > cfg.max_samples:
        raise ParameterError("--t-end", scen.run.t_end, f"{what} <= {cfg.max_samples} "
                             f"(at most {cfg.max_samples * step:g} s)")
    if isinstance(rule, CheckedRule) and cfg.mode == "exact" and (
            scen.run.t_end / rule.period > cfg.max_samples):
        raise ParameterError("--period", rule.period, f"a {rule.name} check period of at "
                             f"least t_end / max_samples = "
                             f"{scen.run.t_end / cfg.max_samples:.3g} s (the theory's period "
                             f"on B(x0) is {rule.period:.3g} s: give --period)")


def _cmd_simulate(args: argparse.Namespace) -> int:
    scen = _load(args)
    cfg = scen.simulate_config(check_period=args.check_period, max_step=args.max_step,
                               locator=args.locator, max_events=args.max_events,
                               zeno_gap=args.zeno_gap, delay=args.delay, jitter=args.jitter,
                               delay_seed=args.delay_seed,
                               delay_trace=delay_trace(args.delay_trace))
    _check_budget(scen, cfg)
    rule = scen.strategy()
    _check_budget(scen, cfg, rule)
    result = scen.simulate(cfg, rule)
    warn_limits(scen)
    print(f"strategy {rule.name}: {rule.note}")
    print(format_summary(result))
    _outputs(args, result)
    return 0


def _progress_wanted() -> bool:
    """Progress lines only on a terminal, never in CI or when piped."""
    return sys.stderr.isatty() and not os.environ.get("CI")


def _cmd_run(args: argparse.Namespace) -> int:
    from lyapet_ros.tools.runner import RunOptions

    if not 0 <= args.rt_priority <= 99:
        raise ParameterError("--rt-priority", args.rt_priority, "0 <= N <= 99")
    if args.auth_key_file is not None and not args.auth_key_file.strip():
        raise ParameterError("--auth-key-file", args.auth_key_file, "a key file (lyapet "
                             "keygen FILE makes one); --no-auth runs unauthenticated")
    if args.auth_key_file and not args.no_auth:
        load_key(args.auth_key_file)             # a bad key file: one line, before anything
    record = output_path(args.record, "--record", (".mcap",))
    extra = {"record": str(record.resolve())} if record else {}
    return _run_and_report(args, RunOptions(
        processes=args.processes, timeout=args.timeout, overrides=extra,
        executor=args.executor, progress=_progress_wanted(), rt_priority=args.rt_priority,
        auth_key_file="" if args.no_auth else args.auth_key_file),
        "3 processes" if args.processes else "one process, one executor")


def _run_and_report(args: argparse.Namespace, options, mode: str,
                    more: Callable[[], dict] = dict) -> int:
    """Run the scenario over DDS, print the traffic next to the offline reference, write the
    outputs (``more()``: entries for the report's ``dds`` after the run); 1 when the run did
    not finish or failed (a node died, the loop stalled, a conflict: the report says why)."""
    from lyapet_ros.tools.runner import RunError, run_dds

    check_timeout(args.timeout)
    with timeout_limit(args.timeout) as limit:
        limit.phase = f"loading the scenario {args.config}"
        scen = _load(args, clock_mode=args.clock_mode, real_time_factor=args.real_time_factor,
                     sample_period=args.sample_period, wire=args.wire)
        check_horizon(scen.run.t_end, scen.run.sample_period)
        _check_budget(scen, scen.sim_config(check_period=scen.run.sample_period))
        limit.phase = "computing the offline reference"
        ref = scen.reference()
    warn_limits(scen)
    if args.timeout:                     # the run has what loading and the reference left
        options = replace(options, timeout=limit.left())
    try:
        result = run_dds(scen, options)
    except RunError as e:
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 1
    check = compare_with_reference(result, ref) if scen.run.clock_mode == "lockstep" else None
    ref_json = ref.to_json()
    result = result.with_(dds=replace(result.dds, **more()), comparison={
        "reference": {k: ref_json[k] for k in ("source", "sample_period", "n_events",
                                               "event_times", "inter_event", "decay")},
        "check": check})
    print(f"scenario {scen.name}: {scen.run.t_end:g} s of sim time over DDS ({mode}, "
          f"{scen.run.clock_mode}) in {result.dds.wall_time_s:.2f} s wall")
    print(format_comparison(result, ref, check))
    for line in actuation_lines(result):
        print(line)
    if result.dds.wire is not None:
        print(format_wire(result))
    _outputs(args, result)
    return 1 if result.status == "failed" else 0


def _cmd_compare(args: argparse.Namespace) -> int:
    if args.max_events < 1:
        raise ParameterError("--max-events", args.max_events, "N >= 1")
    markdown = output_path(args.markdown, "--markdown")
    scen = _load(args)
    check_horizon(scen.run.t_end, scen.run.sample_period)
    dds = None
    if args.dds:
        from lyapet_ros.tools.runner import RunOptions, run_dds
        options = RunOptions(executor=args.executor)
        dds = (lambda s: run_dds(s, options))
    result = compare(scen, max_events=args.max_events, dds=dds)
    warn_limits(scen)
    print(format_text(result))
    if args.json:
        write_output(args.json, lambda p: write_json(result, p))
        print(f"report: {args.json}")
    if args.plot:
        write_output(args.plot, lambda p: plot_compare(result, p))
        print(f"plot: {args.plot}")
    if markdown:
        write_output(markdown, lambda p: p.write_text(format_markdown(result)))
        print(f"markdown: {markdown}")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    path = Path(args.report)
    out = output_path(args.out or str(path.with_suffix(".png")), "--out", PLOT_SUFFIXES)
    try:
        result = RunResult.from_json(json.loads(path.read_text(encoding="utf-8")))
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a JSON report (not UTF-8 text)") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}:{e.lineno}: not a JSON report: {e.msg}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not a JSON report (nested too deeply)") from None
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ConfigError(f"{path}: not a lyapet run report (keys or values of another "
                          f"schema: " + " ".join(str(e).split())[:200] + ")") from None
    try:
        write_output(out, lambda p: plot_report(result, p))
    except (TypeError, ValueError, IndexError, OverflowError) as e:
        raise ConfigError(f"{path}: a report that cannot be plotted ({type(e).__name__}: "
                          + " ".join(str(e).split())[:200] + ")") from None
    print(f"plot: {out}")
    return 0


def _cmd_keygen(args: argparse.Namespace) -> int:
    try:
        key = write_key(args.file)
    except FileExistsError:
        raise ParameterError("FILE", args.file, "a file that does not exist yet") from None
    except OSError as e:
        raise ParameterError("FILE", args.file, f"a writable path ({e.strerror})") from None
    print(f"key {key.kid} written to {args.file} (mode 0600)")
    return 0


def _cmd_topic(args: argparse.Namespace) -> int:
    from lyapet_ros.tools.topic import main_topic
    return main_topic(args)


COMMANDS = {"simulate": _cmd_simulate, "margin": lambda a: cmd_margin(a, _load),
            "robustness": lambda a: cmd_robustness(a, _load),
            "run": _cmd_run, "net": lambda a: cmd_net(a, _run_and_report), "fleet": cmd_fleet,
            "compare": _cmd_compare,
            "plot": _cmd_plot, "topic": _cmd_topic, "keygen": _cmd_keygen}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lyapet`` console script: 0, 1 for a run that failed (a timeout,
    a compare worker that died), 2 for a user error (one line; a model whose run cannot go
    on, a user's function that raises), 130 when interrupted (Ctrl-C or SIGTERM)."""
    args = build_parser().parse_args(argv)
    interrupt.install()
    quiet_overflow()
    return_large_buffers()
    try:
        return COMMANDS[args.command](args)
    except (ParameterError, ConfigError) as e:
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 2
    except DeadlinePassed as e:
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 1
    except WorkerFailed as e:                 # lyapet compare: a row's worker, named
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 2 if e.user else 1
    except (IntegrationError, OutOfDomain) as e:    # the model left the finite numbers
        print("lyapet: error: the run cannot go on: " + " ".join(str(e).split()),
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lyapet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
