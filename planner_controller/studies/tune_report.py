"""The `tune` command's input and output: the progress bar, the tuning folder and the summary.

The objectives and the optimizer are in `planner_controller.studies.tune`; this module only reads and writes. A
tuning folder, `runs/tune-<controller>-<objective>-<UTC timestamp>/`, holds `gains.toml` (loadable by a
scenario's ``[controller] gains = "..."``), `report.md`, `result.json` and the figures `convergence.png`,
`ramp_response.png` and `error_envelope.png` (after thesis figure 24).
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import TextIO

import numpy as np

from planner_controller.control.laws import PD_TABLE_1, PdLaw
from planner_controller.exits import EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK
from planner_controller.flight.figure_style import file_figure, tight
from planner_controller.flight.runlog import dump_json, new_run_dir
from planner_controller.scenario import Scenario, ScenarioError, load
from planner_controller.studies import bars
from planner_controller.studies.tune import (
    Evaluation,
    Generation,
    Plan,
    PlantFailure,
    Problem,
    RampResponse,
    TuneError,
    TuneOptions,
    TuneResult,
    close_plants,
    fly_ramp,
    plan_for,
    problem_for,
    tune,
)
from plant_fmu.contract import parse_map
from plant_fmu.plant import FmuCallError, PlantError

THESIS_TUNING_S = 2 * 3600.0  # s: "It took about 2 hours to converge" (thesis section 6.2)
GAINS_FILE = "gains.toml"
ENVELOPE_LINES = 8  # generations drawn in the figure-24 plot
AT_EDGE_RTOL = 0.02  # a gain this close to its upper bound counts as stopped by the box
AXES = ((0, "x (and y)"), (2, "z"))  # x and y have the same gains and the same reference
TABLE_1_KIND = PdLaw.name  # the law whose defaults are the thesis's Table 1 (the Table 1 check)

WHY_TABLE_1_DIFFERS = """\
- **The objective.** Simulink Design Optimization's signal-bound check is a feasibility search: it stops at
  the first gains whose response lies inside the bounds. Table 1 is {table_inside} our envelope too, so by
  that criterion it is as good as our optimum; minimizing the integral of the squared error goes on until
  the response is as fast as the limits allow (here {cost_ratio}x lower cost).
- **The model.** Our FMU's attitude loop is the feedback-linearized one of MATH.md (natural frequency
  39.9 rad/s, damping 1, 0.11 s settling), with thrust commanded directly up to 2 m g. The thesis's Simulink
  simulator, from Corke's Robotics Toolbox, commands four rotors whose speed range there (5 to 1000 rad/s)
  allows a thrust-to-weight of only about 1.35 (MATH.md). A faster, less saturated inner loop tolerates much
  stiffer outer gains, above all on z, where thrust acts without waiting for a tilt.
- **The limits.** With |u_a| <= u_max = {u_max:g} m/s² (a norm clamp) and tilt <= 35°, the response to the
  ramp's initial velocity step ({slope:g} m/s per axis) is close to minimum-time once kd |v| exceeds u_max;
  beyond that the cost barely falls, and the search stops where its box does ({edge}).
- **The envelope.** Figure 24's numbers are not in the thesis's text; ours ({start_width:g} m before
  {settle_time:g} s, {final_width:g} m after) is the tightest round one that Table 1 meets here. Other bounds
  would move SDO's stopping point, not our minimum.
"""


class ProgressBar:
    """The tune command's bar (`progress.bar`): DE's evaluations out of the most its plan allows, moved after
    each generation, with the generation and the best cost so far. A search that meets its tolerance first
    ends short of the total and says so."""

    def __init__(self, how: Plan, stream: TextIO | None = None):
        self.bar = bars.bar(how.members * (how.maxiter + 1), "eval", "tune", stream)

    def __call__(self, gen: Generation, plan: Plan) -> None:
        self.bar.n = min(gen.nfev, self.bar.total)
        self.bar.set_postfix_str(f"generation {gen.index}, best {gen.cost:.5g}", refresh=False)
        self.bar.refresh()

    def finish(self, converged: bool = False) -> None:
        if converged:
            self.bar.set_postfix_str(f"{self.bar.postfix}: converged, the rest of the budget not needed",
                                     refresh=False)
        self.bar.close()


# ---- the gains file ----------------------------------------------------------------------------------------


def gains_toml(result: TuneResult, command: str) -> str:
    """The gains file: a [controller] table of scenario keys, at full float precision, so a scenario that
    includes it flies exactly the tuned law."""
    problem = result.problem
    lines = [f"# Tuned by: {command}",
             f"# objective {problem.objective}: cost {result.best.cost:.6g} (start {result.start.cost:.6g}), "
             f"{result.nfev} evaluations, seed {result.options.seed}"]
    if result.best.v_max is not None:
        lines.append(f"# the route flies inside its cells up to v_max = {result.best.v_max:.4g} m/s")
    lines += ["[controller]", f'kind = "{problem.controller}"', f"u_max = {problem.u_max!r}"]
    lines += [f"{key} = {value!r}" for key, value in result.gains.items()]
    return "\n".join(lines) + "\n"


def command_line(args: argparse.Namespace) -> str:
    """The command that made a tuning folder, for its report and gains file."""
    words = ["python", "-m", "planner_controller", "tune", "--controller", args.controller,
             "--objective", args.objective, "--seed", str(args.seed), "--workers", str(args.workers)]
    for flag, value in (("--scenario", args.scenario), ("--fmu", args.fmu), ("--max-evals", args.max_evals)):
        if value is not None:
            words += [flag, str(value)]
    for item in args.map:
        words += ["--map", item]
    return shlex.join(words)


# ---- figures -----------------------------------------------------------------------------------------------


def ramp_run(problem: Problem, x) -> RampResponse:
    """The ramp flown with the law of point x (for the figures, whatever the objective)."""
    return fly_ramp(problem.law(x), problem.ramp, problem.stepper())


def generation_points(result: TuneResult) -> list[tuple[str, tuple[float, ...]]]:
    """The start and up to ENVELOPE_LINES distinct generation bests, spread over the search."""
    points = [("start", result.start_x)]
    gens = result.generations
    picks = np.unique(np.linspace(0, len(gens) - 1, min(len(gens), ENVELOPE_LINES)).astype(int))
    for i in picks if gens else ():
        if gens[i].x != points[-1][1]:
            points.append((f"generation {gens[i].index}", gens[i].x))
    if points[-1][1] != result.x:
        points.append(("tuned", result.x))
    return points


def plot_convergence(path: Path, result: TuneResult) -> None:
    """Every evaluation's cost (grey) and the best so far (blue), against evaluations and wall time; on a
    route the value drawn is v_max = -cost."""
    route = result.problem.objective == "route"
    sign = -1.0 if route else 1.0
    costs = sign * np.array([result.start.cost] + [e.cost for e in result.evaluations])
    wall = np.array([0.0] + [e.wall_time for e in result.evaluations])
    best = np.maximum.accumulate(costs) if route else np.minimum.accumulate(costs)
    fig = file_figure(figsize=(10, 3.8))
    axes = fig.subplots(1, 2)
    for ax, x, label in ((axes[0], np.arange(len(costs)), "evaluations (0: the start point)"),
                         (axes[1], wall, "wall time (s)")):
        ax.plot(x, costs, ".", color="0.65", markersize=2.5, label="each evaluation")
        ax.step(x, best, where="post", color="tab:blue", linewidth=1.5, label="best so far")
        ax.set_xlabel(label)
        ax.set_ylabel("safe v_max (m/s)" if route else "cost (m² s)")
        if not route and costs.min() > 0.0:
            ax.set_yscale("log")
        ax.grid(True, linewidth=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{result.problem.controller} on the {result.problem.objective} objective: convergence "
                 f"({result.nfev} evaluations, {result.wall_time:.1f} s)")
    tight(fig)
    fig.savefig(path, dpi=110)


def _envelope_lines(ax, problem: Problem) -> None:
    t = problem.ramp.times()
    width = problem.ramp.envelope.width(t)
    ax.step(t, width, where="post", color="black", linewidth=2.2, label="envelope")
    ax.step(t, -width, where="post", color="black", linewidth=2.2)


def plot_ramp_response(path: Path, problem: Problem, before: RampResponse, after: RampResponse) -> None:
    """Positions and errors on the x (= y) and z axes, with the start gains and the tuned ones."""
    fig = file_figure(figsize=(11, 6.5))
    axes = fig.subplots(2, 2, sharex=True)
    for col, (axis, name) in enumerate(AXES):
        top, bottom = axes[0, col], axes[1, col]
        top.plot(after.t, after.z[:, axis], color="green", linewidth=1.6, label="reference z")
        for run, label, color in ((before, "start gains", "tab:orange"), (after, "tuned gains", "red")):
            top.plot(run.t, run.r[:, axis], color=color, linewidth=1.1, label=label)
            bottom.plot(run.t, run.error[:, axis], color=color, linewidth=1.1, label=label)
        _envelope_lines(bottom, problem)
        top.set_ylabel(f"{name} position (m)")
        bottom.set_ylabel(f"{name} error r - z (m)")
        bottom.set_xlabel("t (s)")
        for ax in (top, bottom):
            ax.grid(True, linewidth=0.3)
            ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"Ramp response ({problem.ramp.slope:g} m/s per axis), {problem.controller}: "
                 "start gains and tuned gains")
    tight(fig)
    fig.savefig(path, dpi=110)


def plot_error_envelope(path: Path, problem: Problem, runs: list[tuple[str, RampResponse]]) -> None:
    """Thesis figure 24: the tracking error at successive stages of the search (blue, darker later) between
    the envelope's upper and lower bounds (bold black)."""
    from matplotlib import colormaps

    fig = file_figure(figsize=(11, 4))
    axes = fig.subplots(1, 2)
    shades = np.linspace(0.3, 1.0, len(runs))
    lim = 1.6 * problem.ramp.envelope.start_width
    for ax, (axis, name) in zip(axes, AXES, strict=True):
        for (label, run), shade in zip(runs, shades, strict=True):
            ax.plot(run.t, run.error[:, axis], color=colormaps["Blues"](shade), linewidth=1.0, label=label)
        _envelope_lines(ax, problem)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{name} error r - z (m)")
        ax.grid(True, linewidth=0.3)
    axes[1].legend(loc="upper right", fontsize=7)
    fig.suptitle("Tracking error on the ramp during the search, and the envelope (cf. thesis figure 24)")
    tight(fig)
    fig.savefig(path, dpi=110)


# ---- report ------------------------------------------------------------------------------------------------


def _fmt(value: float) -> str:
    return f"{value:.4g}"


def _peak(run: RampResponse) -> float:
    return float(np.max(np.abs(run.error))) if len(run.t) else math.inf


def _inside(evaluation: Evaluation) -> bool:
    return evaluation.ramp.penalty == 0.0 and not evaluation.ramp.diverged


def table_1_section(result: TuneResult, tuned: RampResponse) -> list[str]:
    """The Table 1 check: our PD optimum beside the thesis's on our objective, and why they differ."""
    problem = result.problem
    table_x = problem.point(PD_TABLE_1)
    table, table_run = problem.evaluate(table_x), ramp_run(problem, table_x)
    gains = result.gains
    lines = ["## Table 1 check", "",
             "| gains | kp_xy | kd_xy | kp_z | kd_z | cost (m² s) | ISE (m² s) | penalty "
             "| peak abs(r_i - z_i) (m) | inside the envelope |", "|---|---|---|---|---|---|---|---|---|---|"]
    for label, values, ev, run in (("Table 1 (thesis)", PD_TABLE_1, table, table_run),
                                   ("tuned here", gains, result.best, tuned)):
        cells = [_fmt(values[k]) for k in problem.names]
        cells += [_fmt(ev.cost), _fmt(ev.ramp.ise), _fmt(ev.ramp.penalty), _fmt(_peak(run)),
                  "yes" if _inside(ev) else "no"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    upper = {name: hi for name, (_, hi) in zip(problem.names, problem.bounds, strict=True)}
    at_edge = [k for k, v in gains.items() if v >= upper[k] * (1.0 - AT_EDGE_RTOL)]
    edge = (f"{', '.join(at_edge)} at the bound of the time-scale separation from the attitude loop, "
            "sqrt(kp) <= 39.9/5 rad/s" if at_edge else "no gain reached the box's bound")
    env = problem.ramp.envelope
    ratio = ", ".join(f"{k} {gains[k] / PD_TABLE_1[k]:.1f}x" for k in problem.names)
    text = WHY_TABLE_1_DIFFERS.format(
        table_inside="inside" if _inside(table) else "outside",
        cost_ratio=_fmt(table.cost / result.best.cost),
        u_max=problem.u_max, slope=problem.ramp.slope, edge=edge, start_width=env.start_width,
        settle_time=env.settle_time, final_width=env.final_width)
    return [*lines, "", f"Tuned over Table 1: {ratio}. Why they differ:", "", text]


def _objective_text(problem: Problem) -> str:
    if problem.objective == "ramp":
        ramp, env = problem.ramp, problem.ramp.envelope
        return (f"The vehicle starts at rest at z0 = {list(ramp.z0)} m and tracks z(t) = z0 + "
                f"{ramp.slope:g} t on each axis for {ramp.duration:g} s (dt = {ramp.dt:g} s). Cost = "
                f"integral of |r - z|² dt + {ramp.penalty_weight:g} x integral of the squared excess of "
                f"each axis's error over the envelope (|r_i - z_i| <= {env.start_width:g} m before "
                f"{env.settle_time:g} s, <= {env.final_width:g} m after); a run whose error passes "
                f"{ramp.divergence:g} m stops and scores the rest at that error.")
    task, search = problem.route, problem.route.search
    return (f"The largest v_max at which the scenario's route ({len(task.cells)} cells of {task.h:g} m) "
            f"flies to its goal and holds it {task.hold:g} s, the vehicle never within {search.margin:g} m "
            f"of a cell outside the route: bisection over [{search.v_lo:g}, {search.v_hi:g}] m/s to "
            f"{search.tolerance:g} m/s, returning a speed that was flown and passed. Cost = -v_max.")


def report_md(result: TuneResult, command: str, scenario: Scenario | None, folder: Path,
              table_1: list[str]) -> str:
    problem, options, how = result.problem, result.options, result.plan
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    plant = f"`{problem.fmu}`" + (f", parameters {dict(problem.parameters)}" if problem.parameters else "")
    box = ", ".join(f"{name} [{lo:.4g}, {hi:.4g}]"
                    for name, (lo, hi) in zip(problem.names, problem.bounds, strict=True))
    lines = [f"# Gain tuning: {problem.controller} on the {problem.objective} objective", "",
             f"`{command}` ({stamp})", "", "| | |", "|---|---|",
             f"| plant | {plant} |",
             f"| scenario | `{scenario.path}` |" if scenario else "| scenario | none: the defaults |",
             f"| optimizer | scipy.optimize.differential_evolution: best1bin, {how.members} members "
             f"({how.popsize} per parameter), seed {options.seed}, tol {options.tol:g}, deferred updating, "
             f"no polish; search box {box} |",
             f"| evaluations | {result.nfev} of a budget of {how.budget}, {len(result.generations)} "
             f"generations; {'converged' if result.converged else 'not converged'} ({result.message}) |",
             f"| workers | {options.workers} process(es), each stepping the FMU in-process with "
             "`plant_fmu.plant.Plant`, the fastest of the three ways measured (`python -m bench.tune`) |",
             f"| wall time | {result.wall_time:.1f} s; the thesis's Simulink Design Optimization took about "
             f"2 h, {THESIS_TUNING_S / result.wall_time:.0f}x longer |",
             "", "## Objective", "", _objective_text(problem)]
    constraint = problem.space.constraint()
    if constraint is not None:
        at = (f"v_max = {problem.bound_speed:g} m/s (the larger of the scenario's and the ramp's speed)"
              if problem.objective == "ramp" else "every speed the bisection flies")
        lines += ["", f"{problem.controller.upper()} constraint: {constraint}, at {at}."]
    start, tuned = problem.gains(result.start_x), result.gains
    lines += ["", "## Result", "", "| | start | tuned |", "|---|---|---|"]
    lines += [f"| {key} | {_fmt(start[key])} | {_fmt(tuned[key])} |" for key in tuned]
    if problem.objective == "ramp":
        penalties = (_fmt(result.start.ramp.penalty), _fmt(result.best.ramp.penalty))
        lines += [f"| cost (m² s) | {_fmt(result.start.cost)} | {_fmt(result.best.cost)} |",
                  f"| of which penalty | {penalties[0]} | {penalties[1]} |"]
    else:
        lines.append(f"| largest safe v_max (m/s) | {_fmt(result.start.v_max)} | {_fmt(result.best.v_max)} |")
    if result.bound is not None:
        lines += ["", f"Input bound at the tuned point: {result.bound.summary()}."]
    lines += ["", *table_1, "## Figures", "", "![convergence](convergence.png)", "",
              "![ramp response](ramp_response.png)", "", "![error envelope](error_envelope.png)", "",
              "## Using the gains", "", "In a scenario file:", "", "```toml", "[controller]",
              f'gains = "{folder.resolve() / GAINS_FILE}"', "```", ""]
    if problem.objective == "route":
        bound = " (and the input bound holds up to there)" if constraint is not None else ""
        lines.append(f"The route stayed inside its cells up to [vehicle] v_max = {_fmt(result.best.v_max)} "
                     f"m/s{bound}.")
    elif constraint is not None:
        lines.append(f"The input bound holds up to [vehicle] v_max = {problem.bound_speed:g} m/s.")
    return "\n".join(lines) + "\n"


def write_outputs(folder: Path, result: TuneResult, command: str, scenario: Scenario | None) -> None:
    """gains.toml, result.json, the figures and report.md of one tuning run."""
    problem = result.problem
    (folder / GAINS_FILE).write_text(gains_toml(result, command))
    before, after = ramp_run(problem, result.start_x), ramp_run(problem, result.x)
    stages = [(label, ramp_run(problem, x)) for label, x in generation_points(result)]
    plot_convergence(folder / "convergence.png", result)
    plot_ramp_response(folder / "ramp_response.png", problem, before, after)
    plot_error_envelope(folder / "error_envelope.png", problem, stages)
    thesis = problem.controller == TABLE_1_KIND and problem.objective == "ramp"
    table_1 = table_1_section(result, after) if thesis else []
    (folder / "report.md").write_text(report_md(result, command, scenario, folder, table_1))
    dump_json(folder / "result.json", {
        "controller": problem.controller, "objective": problem.objective, "fmu": problem.fmu,
        "gains": result.gains, "start_gains": problem.gains(result.start_x), "cost": result.best.cost,
        "start_cost": result.start.cost, "v_max": result.best.v_max, "start_v_max": result.start.v_max,
        "nfev": result.nfev, "budget": result.plan.budget, "converged": result.converged,
        "message": result.message, "seed": result.options.seed, "workers": result.options.workers,
        "wall_time_s": result.wall_time, "thesis_ratio": THESIS_TUNING_S / result.wall_time,
        "bound": result.bound.as_dict() if result.bound else None,
        "generations": [{"index": g.index, "nfev": g.nfev, "cost": g.cost, "x": g.x,
                         "wall_time_s": g.wall_time} for g in result.generations]})


def summary(result: TuneResult, folder: Path) -> str:
    problem = result.problem
    gains = "  ".join(f"{k} {v:.4g}" for k, v in result.gains.items())
    speeds = (f"   (v_max {result.start.v_max:.4g} -> {result.best.v_max:.4g} m/s)"
              if result.best.v_max is not None else "")
    lines = [f"tune folder: {folder}",
             f"  {problem.controller} on {problem.objective}: {gains}",
             f"  cost        {result.start.cost:.5g} -> {result.best.cost:.5g}{speeds}",
             f"  search      {result.nfev} evaluations, {len(result.generations)} generations, "
             f"{'converged' if result.converged else 'budget spent'}, {result.options.workers} worker(s)",
             f"  wall time   {result.wall_time:.1f} s   (thesis: about 2 h, "
             f"{THESIS_TUNING_S / result.wall_time:.0f}x longer)",
             f"  gains file  {folder / GAINS_FILE}"]
    if result.bound is not None:
        lines.append(f"  bound       {result.bound.summary()}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """`python -m planner_controller tune ...`: 0 done, 2 bad input, 3 the plant failed or was stopped."""
    try:
        options = TuneOptions(seed=args.seed, workers=args.workers, max_evals=args.max_evals)
        if args.fmu is not None and not args.fmu.is_file():
            raise TuneError(f"{args.fmu}: --fmu: expected an existing FMU file, found no such file")
        scenario = load(args.scenario) if args.scenario is not None else None
        try:
            names = parse_map(args.map)
        except ValueError as exc:
            raise TuneError(f"--map: {exc}") from None
        problem = problem_for(args.controller, args.objective, scenario, args.fmu, names=names)
        bar = ProgressBar(plan_for(problem, options))
        result = None
        try:
            result = tune(problem, options, bar)
        finally:
            bar.finish(result is not None and result.converged)
        folder = new_run_dir(args.out, f"tune-{problem.controller}-{problem.objective}")
        write_outputs(folder, result, command_line(args), scenario)
        print(summary(result, folder))
        return EXIT_OK
    except (TuneError, ScenarioError) as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_BAD_INPUT
    except PlantFailure as exc:
        print(f"tune: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except FmuCallError as exc:
        print(f"tune: the plant failed: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except PlantError as exc:  # an FMU that cannot load, or lacks what the scenario asks of it
        print(f"tune: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("tune: interrupted by the user", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        close_plants()
