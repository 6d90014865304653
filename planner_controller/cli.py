"""Command line: `python -m planner_controller run|replay|tune ...`.

Exit codes (exits.py): 0 the run completed; 1 it ended without completing (time limit, collision); 2 bad input (a
scenario, an FMU, an argument); 3 a fault (the plant was lost or failed); 130 interrupted (Ctrl-C, SIGINT;
the run folder is kept, its metrics.json says "interrupted"). Every error a user can cause is one line on
stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

import planner_controller
from planner_controller.bounded import CapExceeded
from planner_controller.exits import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_OK, exit_code
from planner_controller.flight import plant_spawn
from planner_controller.flight.figure_style import DEFAULT_DPI, FORMATS, FigureStyle
from plant_fmu.contract import CONTRACT_NAMES, describe_names, parse_map

if TYPE_CHECKING:
    from planner_controller.scenario import Scenario

MAP_HELP = (f"bind a contract name to an FMU variable of another name, over the scenario's [plant.variables] "
            f"(repeatable). Mappable: the {len(CONTRACT_NAMES)} contract names, {describe_names()}; every other FMU "
            "parameter is set by its own name. `python -m plant_fmu inspect FMU` proposes a map")


def plant_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, found {text!r}")
    return host, int(port)


class VersionAction(argparse.Action):
    """--version: the package's version, read from its metadata only when asked for (importlib.metadata is
    ~20 ms of a run's start-up otherwise)."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="show program's version number and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        print(f"{parser.prog} {planner_controller.version()}")  # on stdout, as argparse's own version action
        parser.exit()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m planner_controller", description=__doc__.splitlines()[0])
    p.add_argument("--version", action=VersionAction)
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fly a scenario")
    run.add_argument("scenario", type=Path, help="the scenario file (TOML; docs/scenarios.md lists its keys)")
    run.add_argument("--fmu", type=Path, help="plant FMU (default: the scenario's)")
    run.add_argument("--mode", choices=["lockstep", "realtime"], help="clock mode (default: the scenario's)")
    run.add_argument("--plant", type=plant_address, metavar="HOST:PORT",
                     help="use a running plant (`make plant`) instead of starting one")
    run.add_argument("--out", type=Path, default=Path("runs"), help="where run folders go (default: runs/)")
    run.add_argument("--link", choices=["udp", "inproc"], default="udp",
                     help="udp: a plant process (default); inproc: the FMU stepped in this process (lockstep)")
    run.add_argument("--key", type=Path, metavar="FILE",
                     help="link key, a 32-byte file of mode 0600 (the plant's --key); default: a fresh key for a "
                          "plant started here, none (unauthenticated, with a warning) for --plant")
    run.add_argument("--no-recording", action="store_true", help="do not write the Rerun recording recording.rrd")
    run.add_argument("--view", action="store_true", help="open the Rerun viewer and stream the run to it live")
    run.add_argument("--figure-format", choices=FORMATS, default="png", help="format of the run's figures (png)")
    run.add_argument("--dpi", type=int, default=DEFAULT_DPI, help=f"resolution of the figures ({DEFAULT_DPI})")
    run.add_argument("--gif", action="store_true", help="also write trajectory.gif, the flight seen from above")
    run.add_argument("--no-figures", action="store_true", help="write no figures (they are drawn after metrics.json)")
    run.add_argument("--map", action="append", default=[], metavar="CONTRACT=NAME", help=MAP_HELP)
    replay = sub.add_parser("replay", help="re-send a run's recorded commands to a plant, open loop")
    replay.add_argument("run_dir", type=Path, help="the folder of the run to replay (runs/<scenario>-<stamp>)")
    replay.add_argument("--fmu", type=Path, help="plant FMU (default: the one the run used)")
    replay.add_argument("--map", action="append", default=[], metavar="CONTRACT=NAME",
                        help=MAP_HELP.replace("the scenario's [plant.variables]", "the run's name map where the "
                                              "target FMU has those names"))
    tune = sub.add_parser("tune", help="tune the controller's gains on the FMU")
    tune.add_argument("--controller", required=True, help="the law to tune: a registered controller kind (asr, pd)")
    tune.add_argument("--objective", default="ramp", help="ramp (thesis section 6.2, default) or route")
    tune.add_argument("--scenario", type=Path, help="plant, u_max, start gains and, for route, the route")
    tune.add_argument("--fmu", type=Path, help="plant FMU (default: the scenario's)")
    tune.add_argument("--map", action="append", default=[], metavar="CONTRACT=NAME", help=MAP_HELP)
    tune.add_argument("--out", type=Path, default=Path("runs"), help="where the tuning folder goes (runs/)")
    tune.add_argument("--seed", type=int, default=1, help="optimizer seed (default 1)")
    tune.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                      help="worker processes (default: one per core)")
    tune.add_argument("--max-evals", type=int, help="evaluation budget (default: the objective's)")
    experiments = sub.add_parser("experiments", help="the thesis's chapter-6 experiments and ours: report.md")
    experiments.add_argument("--quick", action="store_true", help="a reduced grid (2 speeds, 2 routes)")
    experiments.add_argument("--out", type=Path, help="its folder (default: runs/experiments-<UTC stamp>/)")
    experiments.add_argument("--workers", type=int, default=2, help="worker processes (2)")
    experiments.add_argument("--link", choices=["inproc", "udp"], default="inproc",
                             help="inproc: each worker steps the FMU in its own process (default); udp: a plant "
                                  "process per FMU and worker")
    experiments.add_argument("--schedule", choices=["pooled", "phased"], default="pooled",
                             help="pooled: every experiment's runs in one pool, the figures drawn by the workers "
                                  "(default); phased: E7 after E1-E6, the figures drawn at the end (the scheduling "
                                  "before, to measure against)")
    experiments.add_argument("--only", metavar="E1,E3,...",
                             help="these experiments alone (and those they need: E6 needs E1), comma-separated")
    experiments.add_argument("--run-figures", action="store_true",
                             help="the runs behind the thesis's figures (E1's figure speeds, E3-E5) write their own "
                                  "PNGs too (the report draws its figures either way)")
    sub.add_parser("limits", help="the ranges of the scenario's numbers and the caps on a mission's automata")
    export = sub.add_parser("export", help="a run folder's trace and message log as CSV files, beside them")
    export.add_argument("run_dir", type=Path, help="the run folder (runs/<scenario>-<stamp>)")
    export.add_argument("--csv", action="store_true", help="trace.csv, commands.csv and states.csv")
    sweep = sub.add_parser("sweep", help="fly a scenario over a grid of overrides on Dask (resumable)")
    sweep.add_argument("scenario", type=Path)
    sweep.add_argument("--set", action="append", default=[], metavar="KEY=VALUES",
                       help="a:b:step or a,b,c for any scenario key, e.g. vehicle.v_max=0.4:1.6:0.2 (repeatable)")
    sweep.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="a running Dask scheduler (default: a local "
                       "cluster)")
    sweep.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    sweep.add_argument("--out", type=Path, help="the sweep folder; a rerun into it flies only the missing runs "
                       "(default: runs/sweep-<scenario>-<digest of the grid>)")
    sweep.add_argument("--until-unsafe", metavar="KEY", help="stop each series of KEY's values at its first unsafe "
                       "run")
    sweep.add_argument("--figures", action="store_true", help="each run writes its own PNGs")
    sweep.add_argument("--link", choices=["inproc", "udp"], default="inproc",
                       help="inproc: each worker steps the FMU in its own process (default); udp: a plant process "
                            "per FMU and worker")
    return p


def limits() -> str:
    """The table of scenario ranges (scenario.RANGES) and of construction caps (bounded.CAPS), as in force."""
    from planner_controller.bounded import CAPS
    from planner_controller.scenario import MAX_FILE_BYTES, RANGES

    lines = [f"scenario and gains files: regular files of at most {MAX_FILE_BYTES} bytes", "ranges:"]
    lines += [f"  {key:<26} {limits.expected()}" for key, limits in RANGES.items()]
    lines.append("caps (environment variable = value in force):")
    lines += [f"  {cap.variable}={cap.shown()}  {cap.unit} of {cap.what}" for cap in CAPS]
    return "\n".join(lines)


def summary(result, metrics: dict) -> str:
    def fmt(key: str, unit: str = "", digits: int = 3) -> str:
        value = metrics.get(key)
        if value is None:
            return "n/a"
        return f"{value:.{digits}f}{unit}" if isinstance(value, float) else f"{value}{unit}"

    lines = [
        f"run folder: {result.folder}",
        f"  status      {result.status.value}   completed: {metrics['completed']}",
        f"  controller  {metrics['controller']}   v_max {metrics['v_max']} m/s   mode {metrics['mode']}",
        f"  plant       {(metrics.get('fmu') or {}).get('model_name', 'n/a')}",
        f"  sim time    {fmt('sim_time_s', ' s', 2)}   wall time {fmt('wall_time_s', ' s', 2)}",
        f"  error       max {fmt('max_tracking_error_m', ' m')}   mean {fmt('mean_tracking_error_m', ' m')}"
        f"   bound {fmt('bound_m', ' m')}   violated {metrics.get('bound_violated')}",
        f"  safety      left cells {metrics['left_assigned_cells']}   max excursion "
        f"{fmt('max_excursion_m', ' m')}   collided {metrics['collided']}",
    ]
    if "mission_consistent" in metrics:
        served = ", ".join(f"{s['name']} at {s['t']:.1f} s" for s in metrics["local_requests_served"]) or "none"
        lines.append(f"  mission     consistent {metrics['mission_consistent']}   satisfied "
                     f"{metrics['mission_satisfied']}   plan verified {metrics['plan_verified']}   cycles "
                     f"{metrics['cycles']}")
        lines.append(f"  local       served {served}   in priority order {metrics['local_requests_in_priority_order']}"
                     f"   replan p99 {fmt('replan_latency_p99_ms', ' ms')}")
    if any(metrics.get("frame_offset_m") or ()):
        dx, dy, dz = metrics["frame_offset_m"]
        lines.append(f"  frame       the FMU cannot be placed at the start (no x0, y0 or z0): flown in a frame shifted "
                     f"by ({dx:.3f}, {dy:.3f}, {dz:.3f}) m; the trace is in world coordinates")
    if metrics.get("lateness_p99_ms") is not None:
        lines.append(f"  lateness    p50 {fmt('lateness_p50_ms', ' ms')}   p99 {fmt('lateness_p99_ms', ' ms')}")
    if result.fault:
        lines.append(f"  fault       {result.fault}")
    return "\n".join(lines)


MAX_CELLS_SHOWN = 6  # live-lock cells named in the summary


def duration_source(scenario: Scenario) -> str:
    """Where the run's duration came from: the scenario's [run] duration, or the default."""
    from planner_controller.scenario import DEFAULT_DURATION

    run = tomllib.loads(scenario.text).get("run")
    if isinstance(run, dict) and "duration" in run:
        return f"[run] duration of {scenario.path.name}"
    return f"the default {DEFAULT_DURATION:g} s: {scenario.path.name} sets no [run] duration"


def explanation(scenario: Scenario, result, metrics: dict) -> list[str]:
    """The summary lines that say why a run ended as it did, each problem with a one-line hint."""
    from planner_controller.exits import ExitStatus

    lines = []
    duration = f"{scenario.run.duration:g} s ({duration_source(scenario)})"
    if result.status is ExitStatus.TIMEOUT:
        lines.append(f"  timeout     the duration {duration} ended before the mission completed")
        lines.append("  hint        raise [run] duration in the scenario")
    elif result.status is ExitStatus.HELD_SAFE:
        lines.append(f"  held        only a safety obligation was left: the vehicle held until the duration {duration}")
    count = metrics.get("livelocks_detected") or 0
    if count:
        cells = [str(tuple(c)) for c in metrics.get("livelock_cells", [])]
        shown = ", ".join(cells[:MAX_CELLS_SHOWN]) + (", ..." if len(cells) > MAX_CELLS_SHOWN else "")
        lines.append(f"  livelock    {count} episode{'s' if count > 1 else ''} at {shown}   fallback switches "
                     f"{metrics.get('fallback_switches', 0)}")
        lines.append("  hint        something the map does not show (local requests, fine regions) trapped the "
                     "receding horizon: check [mission] sensor_range and [planner] fallback")
    return lines


def main(argv: list[str] | None = None) -> int:
    try:
        args = parser().parse_args(argv)  # --help and a bad argument exit here: the finally discards the spare
        if args.command == "run" and args.plant is None and args.link == "udp":
            plant_spawn.spawn_spare()  # the plant's interpreter boots while this one imports and loads (plant_spawn.py)
        else:
            plant_spawn.discard_spare()  # one that __main__ started on a guess, for a command that needs none
        return command(args)
    except KeyboardInterrupt:  # before a run folder exists (importing, loading, translating) or after it is written
        print("planner_controller: interrupted by the user", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        plant_spawn.discard_spare()  # unused if the run never got to its plant (bad input, say)


def local_cluster(args: argparse.Namespace) -> bool:
    """Whether the command flies on a local cluster of worker processes: experiments, a sweep without a
    scheduler, a tune on more than one worker (one tunes in this process)."""
    if args.command == "tune":
        return args.workers > 1
    return args.command == "experiments" or (args.command == "sweep" and args.scheduler is None)


def command(args: argparse.Namespace) -> int:
    """The parsed command, run; its exit code."""
    if local_cluster(args):
        from planner_controller.studies import forkserver

        forkserver.start()  # a local cluster's workers: their server imports while this process does
    # imported after the spare plant is on its way: numpy and the rest are most of this process's start-up
    from planner_controller import api
    from planner_controller.exits import ExitStatus
    from planner_controller.scenario import ScenarioError, load
    from protocol.auth import KeyFileError, load_key

    try:
        if args.command == "run":
            if args.fmu is not None and not args.fmu.is_file():
                print(f"{args.fmu}: --fmu: expected an existing FMU file, found no such file", file=sys.stderr)
                return EXIT_BAD_INPUT
            try:
                key = load_key(args.key) if args.key is not None else None
            except KeyFileError as exc:
                print(str(exc), file=sys.stderr)
                return EXIT_BAD_INPUT
            scenario = load(args.scenario)
            try:
                names = parse_map(args.map)
            except ValueError as exc:
                print(f"planner_controller run: --map: {exc}", file=sys.stderr)
                return EXIT_BAD_INPUT
            if names:
                plant = dataclasses.replace(scenario.plant, variables={**scenario.plant.variables, **names})
                scenario = dataclasses.replace(scenario, plant=plant)
            try:
                FigureStyle(args.figure_format, args.dpi, args.gif)
            except ValueError as exc:
                print(f"planner_controller: {exc}", file=sys.stderr)
                return EXIT_BAD_INPUT
            try:
                result = api.fly(scenario, fmu=args.fmu, mode=args.mode, out=args.out, plant=args.plant,
                                 recording=not args.no_recording, view=args.view, progress=True,
                                 figure_format=args.figure_format, dpi=args.dpi, gif=args.gif, key=key,
                                 link=args.link, figures=not args.no_figures)
            except OSError as exc:  # e.g. a run folder that cannot be made
                print(f"planner_controller: {exc}", file=sys.stderr)
                return EXIT_BAD_INPUT
            print("\n".join([summary(result, result.metrics), *explanation(scenario, result, result.metrics)]))
            if result.fault or result.status in (ExitStatus.BAD_INPUT, ExitStatus.INTERRUPTED):
                print(f"planner_controller: {result.fault}", file=sys.stderr)
            return exit_code(result.status, result.fault)
        if args.command == "tune":
            from planner_controller.studies import tune_report

            return tune_report.main(args)
        if args.command == "experiments":
            from planner_controller.studies import experiments

            return experiments.main(args)
        if args.command == "limits":
            print(limits())
            return EXIT_OK
        if args.command == "export":
            from planner_controller.flight import export

            return export.main(args.run_dir, args.csv)
        if args.command == "sweep":
            from planner_controller.studies import sweep

            return sweep.main(args)
        from planner_controller.flight import replay

        return replay.main(args.run_dir, args.fmu, args.map)
    except (ScenarioError, CapExceeded) as exc:  # CapExceeded: a cap variable that is no number
        print(str(exc), file=sys.stderr)
        return EXIT_BAD_INPUT
