"""The thesis's chapter-6 experiments, and what goes beyond them, in one command (`experiments`).

- E1 (section 6.2, figures 16-34): the highest safe v_max on the comparison route, ASR and PD.
- E2 (figures 40-42): the tracking error against the bound 2 v_max / k on the ten Appendix-A routes.
- E3 (figures 35-36): the narrow passage at 0.8 m/s, ASR and PD.
- E4 (figures 37-39): the surveillance mission: verification, trajectory, error, steady error after turns.
- E5 (figure 43): the fine-resolution area: trajectory and mode switches.
- E6 (beyond the thesis): the highest safe v_max against the interface's time scale k on the quadrotor, with
  the defaults and with the gains of the tuning command; the bound as a theorem on the double-integrator FMU.
- E7 (beyond the thesis): the conditions map, where the thesis's ordering of ASR and PD holds.

Each experiment is a module of this package (e1.py ... e7.py): its studies (the runs it needs), its
`collect` (typed records, records.py), its report section and its figures; results.py registers them and
writes results.json and report.md from the records. This module runs them.

Every run is a lockstep run with its own run folder under one experiments folder. The runs are spread over
worker processes, each of which steps the FMU in its own process (`--link inproc`, the default) or keeps one
plant process per FMU and reuses it for all its runs (`--link udp`); both links fly the same runs. Once every
run is done, each experiment's `collect` reads its numbers back from the run folders into its record, its
`draw` makes its figures and results.py writes results.json and report.md. The jobs and studies are in
batch.py, the engine (Dask) in engine.py.

"Safe" (E1, E6) means the run completed (reached its goal) and the vehicle never left the assigned cells;
the highest safe v_max of a sweep is the highest grid speed at which the run, and the run at every lower grid
speed, was safe (`report.max_safe_speed`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from planner_controller.batch import (
    RESULT_TIMEOUT_S,
    ExperimentInputError,
    Job,
    Outcome,
    Runner,
    Study,
    Tally,
    WorkerDied,
    all_at_once,
    until_unsafe,
)
from planner_controller.engine import BATCH_LINK, LINKS, Engine, EngineInputError
from planner_controller.exits import EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INCOMPLETE, EXIT_INTERRUPTED, EXIT_OK
from planner_controller.experiments import e1, e4, e6, e7, records
from planner_controller.experiments.plan import COMPARISON, FULL, QUICK, Collected, ExperimentConfig, Plan
from planner_controller.experiments.results import EXPERIMENTS, Results, record_type, write
from planner_controller.experiments.tuning import TUNED_KINDS, Tuned, given_gains, tune, tuning_available
from planner_controller.report import FAILURE_KEYS, relative, speed
from planner_controller.runlog import new_run_dir
from planner_controller.scenario import REPO_ROOT
from plant_fmu import build

__all__ = ["COMPARISON", "FULL", "QUICK", "ExperimentConfig", "ExperimentInputError", "ExperimentResult", "Job",
           "Outcome", "Study", "Tally", "WorkerDied", "all_at_once", "main", "run_experiments", "summary",
           "until_unsafe"]


def experiment_folder(out: Path | None) -> Path:
    """runs/experiments-<UTC stamp>/, or `out` (which must be empty or not exist yet)."""
    if out is None:
        return new_run_dir(REPO_ROOT / "runs", "experiments")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExperimentInputError(f"{out}: --out: expected an empty or new folder, found a non-empty one")
    out.mkdir(parents=True, exist_ok=True)
    return out


@dataclass(frozen=True)
class ExperimentResult:
    """What `run_experiments` made."""

    folder: Path  # the experiments folder
    report: Path  # its report.md
    records: Results  # what results.json holds, typed
    wall_time_s: float
    errors: int  # runs that raised, or ended by a fault of the plant

    @property
    def results(self) -> dict[str, Any]:
        """results.json's data."""
        return self.records.to_json()


def phase_studies(plan: Plan, phase: int) -> dict[str, Study]:
    """Every study of the experiments of a phase."""
    return {name: study for m in EXPERIMENTS if phase == m.PHASE for name, study in m.studies(plan).items()}


def run_experiments(out: Path | None = None, config: ExperimentConfig = FULL, workers: int = 2,
                    gains: Mapping[str, Path] | None = None, stream: TextIO = sys.stderr,
                    link: str = BATCH_LINK) -> ExperimentResult:
    """Run every experiment and write the report; `gains` (kind -> gains file) replaces the tuning command;
    `link` (engine.LINKS): how the runs reach their plants."""
    if link not in LINKS:
        raise ExperimentInputError(f"--link: expected one of {', '.join(LINKS)}, found {link!r}")
    folder = experiment_folder(out)
    started = time.monotonic()
    fmus = {name: build.build(name) for name in build.MODELS}
    plan = Plan(folder, config, fmus, link)
    studies = phase_studies(plan, 1)

    tuned: dict[str, Tuned] = given_gains(gains) if gains is not None else {}
    tuning_note = None
    if gains is None and not config.tune:
        tuning_note = "not run with --quick (the full run tunes the gains with the tuning command)"
    elif gains is None and not tuning_available():
        tuning_note = "the tuning command (planner_controller/tune.py) is not in this checkout"
    executor = concurrent.futures.ThreadPoolExecutor(max_workers=1)  # one at a time: each uses every core
    pending = {kind: executor.submit(tune, kind, folder) for kind in TUNED_KINDS} if (
        gains is None and tuning_note is None) else {}
    later = e6.tuned_studies(plan, tuned)
    tally = Tally("experiments", stream)
    for study in (*studies.values(), *later.values()):
        tally.expect(study)
    if pending:
        tally.reserve(e6.tuned_reserve(plan))
    else:
        tally.settle()
    try:
        with Engine(workers) as engine:  # before the bar: a bad --workers is one line and nothing else
            tally.start()
            runner = Runner(engine, tally)
            for study in studies.values():
                runner.add(study)
            while True:
                for kind in [kind for kind, future in pending.items() if future.done()]:
                    tuned[kind] = pending.pop(kind).result()
                    arrived = e6.tuned_studies(plan, {kind: tuned[kind]})
                    for study in arrived.values():
                        tally.expect(study)
                    later.update(arrived)
                    if not pending:
                        tally.settle()
                for study in later.values():
                    studies[study.name] = study
                    runner.add(study)
                later = {}
                if pending:
                    tally.bar.set_postfix_str(f"tuning {', '.join(pending)} ...")
                if not runner.step(RESULT_TIMEOUT_S):
                    if not pending:
                        break
                    concurrent.futures.wait(pending.values(), RESULT_TIMEOUT_S,
                                            concurrent.futures.FIRST_COMPLETED)
                    tally.bar.refresh()
    except EngineInputError as exc:
        raise ExperimentInputError(str(exc)) from None
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
        tally.close()
    print("experiments: reading the runs back, drawing the figures, writing the report", file=stream, flush=True)
    outcomes = {name: study.outcomes or [] for name, study in studies.items()}
    wall_time = time.monotonic() - started
    done = collect(plan, 1, outcomes, {}, tuned, tuning_note, wall_time)
    unique = list({o.job.key: o for group in outcomes.values() for o in group}.values())  # each run once
    for phase in sorted({m.PHASE for m in EXPERIMENTS} - {1}):  # E7: after E1-E6, its wall time its own
        label = ", ".join(m.NAME for m in EXPERIMENTS if phase == m.PHASE)
        phase_started = time.monotonic()
        found = fly(phase_studies(plan, phase), workers, Tally(label, stream))
        done = collect(plan, phase, found, done, tuned, tuning_note, time.monotonic() - phase_started)
    results = Results(
        quick=config.quick, workers=workers, link=link, wall_time_s=wall_time, config=config,
        fmus={name: relative(path, REPO_ROOT) for name, path in fmus.items()},
        run_count=sum(o.folder is not None for o in unique),
        thesis_e1_speeds=e1.THESIS_E1_SPEEDS, thesis_e1_error_speeds=e1.THESIS_E1_ERROR_SPEEDS,
        thesis_steady_error=e4.THESIS_STEADY_ERROR, experiments=done,
        errors=tuple(dataclasses.replace(records.row(folder, o, FAILURE_KEYS), error=o.error or o.fault)
                     for o in unique if o.error is not None or o.fault is not None))
    results = dataclasses.replace(results, figures=draw(folder, results))
    report_path = write(folder, results)
    return ExperimentResult(folder, report_path, results, time.monotonic() - started, len(results.errors))


def fly(studies: Mapping[str, Study], workers: int, tally: Tally) -> dict[str, list[Outcome]]:
    """Fly `studies` on an engine of their own; their outcomes by study name."""
    for study in studies.values():
        tally.expect(study)
    tally.settle()
    try:
        with Engine(workers) as engine:
            tally.start()
            runner = Runner(engine, tally)
            for study in studies.values():
                runner.add(study)
            while runner.step(RESULT_TIMEOUT_S):
                pass
    finally:
        tally.close()
    return {name: study.outcomes or [] for name, study in studies.items()}


def collect(plan: Plan, phase: int, outcomes: Mapping[str, list[Outcome]], done: Mapping[str, Any],
            tuned: Mapping[str, Tuned], tuning_note: str | None, wall_time: float) -> dict[str, Any]:
    """The records of the experiments of a phase (in the registry's order, each seeing those before it),
    added to `done`."""
    done = dict(done)
    for m in EXPERIMENTS:
        if phase == m.PHASE:
            done[m.NAME] = m.collect(Collected(plan, outcomes, dict(done), tuned, tuning_note, wall_time))
    return done


def draw(folder: Path, results: Results) -> dict[str, tuple[records.Figure, ...]]:
    """Every experiment's figures into folder/figures, by report section."""
    from planner_controller.report_figures import Figures  # matplotlib only once the runs are done

    f = Figures(folder)
    for m in EXPERIMENTS:
        if results.get(record_type(m)) is not None:
            m.draw(f, results)
    return {section: tuple(items) for section, items in f.made.items()}


def summary(result: ExperimentResult) -> str:
    """The lines the command prints: where the report is, the headline numbers, the wall time."""
    r = result.records
    lines = [f"report: {result.report}"]
    for kind, s in r.of(e1.E1).sweeps.items():
        lines.append(f"  E1 {kind}: highest safe v_max {speed(s.max_safe_v_max)} m/s "
                     f"(thesis {s.thesis_max_safe_v_max} m/s)")
    e6_ = r.of(e6.E6)
    for s in e6_.sweeps:
        if s.k is not None:
            lines.append(f"  E6 asr {s.gains} k={s.k:.4g}: highest safe v_max {speed(s.max_safe_v_max)} m/s")
    ratios = [x.max_ratio for x in e6_.double_integrator.rows if x.max_ratio is not None]
    if ratios:
        lines.append(f"  E6 double integrator: max error / bound {max(ratios):.3f}")
    if result.errors:
        lines.append(f"  {result.errors} run(s) failed (an error or a plant fault): see 'Runs that failed'")
    lines.append(f"  E1-E6: {r.run_count} runs in {r.wall_time_s:.1f} s of wall time")
    e7_ = r.get(e7.E7)
    if e7_:
        lines.append(f"  E7: {e7_.run_count} runs in {e7_.wall_time_s:.1f} s of wall time")
        for verdict in e7.verdicts(r):
            lines.append(f"  {verdict[1]}: {verdict[0]}")
    lines.append(f"wall time: {result.wall_time_s:.1f} s")
    return "\n".join(lines)


def main(args: Any) -> int:
    """`python -m planner_controller experiments [--quick] [--out DIR] [--workers N] [--link inproc|udp]`
    (exits.py's codes: 0 every run flew, 1 some run failed, 2 a bad argument, 3 a worker died, 130 the user
    interrupted)."""
    try:
        result = run_experiments(args.out, QUICK if args.quick else FULL, args.workers, link=args.link)
    except ExperimentInputError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_BAD_INPUT
    except WorkerDied as exc:
        print(f"experiments: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        print("experiments: interrupted by the user", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(summary(result))
    return EXIT_INCOMPLETE if result.errors else EXIT_OK
