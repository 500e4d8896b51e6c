"""The ``lyapet`` command line: ``simulate`` (offline) and ``run`` (over DDS).

User errors (a missing file, an unknown scenario, a parameter out of range) print one
line and exit with code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from lyapet_plant_sim.params import ParameterError

from .scenario import ConfigError, Scenario, load_scenario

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
    return parser


def _load(args: argparse.Namespace) -> Scenario:
    scen = load_scenario(args.config)
    return scen.with_overrides(t_end=args.t_end, sigma=args.sigma)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .report import format_summary, sim_report, write_json
    from .simulate import SimConfig, simulate

    if args.sample_period is not None and not args.sample_period > 0:
        raise ParameterError("--sample-period", args.sample_period, "H > 0")
    scen = _load(args)
    cfg = SimConfig(sigma=scen.monitor.sigma, t_end=scen.plant.t_end,
                    sample_period=args.sample_period or 0.0, max_step=args.max_step,
                    locator=args.locator, v_zero=scen.monitor.v_zero)
    result = simulate(scen.make_design(), scen.x0, cfg)
    report = sim_report(result, scen)
    print(format_summary(report))
    if args.json:
        print(f"report: {write_json(report, args.json)}")
    if args.plot:
        from .plot import plot_report
        print(f"plot: {plot_report(report, args.plot)}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from .report import sim_report, write_json
    from .runner import RunError, RunOptions, compare_with_reference, format_comparison, run_dds
    from .simulate import SimConfig, simulate

    scen = _load(args).with_overrides(clock_mode=args.clock_mode,
                                      real_time_factor=args.real_time_factor,
                                      sample_period=args.sample_period)
    overrides = {"t_end": scen.plant.t_end, "sigma": scen.monitor.sigma,
                 "sample_period": scen.plant.sample_period,
                 "clock_mode": scen.plant.clock_mode,
                 "real_time_factor": scen.plant.real_time_factor}
    ref = sim_report(simulate(scen.make_design(), scen.x0, SimConfig(
        sigma=scen.monitor.sigma, t_end=scen.plant.t_end,
        sample_period=scen.plant.sample_period, v_zero=scen.monitor.v_zero)), scen)
    try:
        report = run_dds(scen, RunOptions(processes=args.processes, timeout=args.timeout,
                                          overrides=overrides, executor=args.executor))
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
        return {"simulate": _cmd_simulate, "run": _cmd_run}[args.command](args)
    except (ParameterError, ConfigError) as e:
        print(f"lyapet: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
