"""`experiments --only`: a chosen set of experiments, with those whose records theirs are built from, flies the
same runs as the whole command would, and its report and results.json hold those experiments alone."""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
from pathlib import Path

import pytest

from planner_controller import cli
from planner_controller.studies import experiments
from planner_controller.studies.experiments import e7 as conditions
from planner_controller.studies.experiments import results
from planner_controller.studies.experiments.e6 import E6
from tests.test_experiments import REFERENCE, assert_runs_match, digest, fixed_route_reference, synthetic_results

NAMES = tuple(m.NAME for m in results.EXPERIMENTS)


def closure(asked: set[str]) -> set[str]:
    """The test's own closure of a set of names under the modules' NEEDS: repeat until nothing is added."""
    needs = {m.NAME: set(getattr(m, "NEEDS", ())) for m in results.EXPERIMENTS}
    found = set(asked)
    while True:
        more = found | {n for name in found for n in needs[name]}
        if more == found:
            return found
        found = more


def test_e6_needs_e1_and_no_other_experiment_needs_one():
    # the one dependency among the records: E6's "PD with Table 1" is E1's PD answer
    assert {m.NAME: tuple(getattr(m, "NEEDS", ())) for m in results.EXPERIMENTS if getattr(m, "NEEDS", ())} == \
        {"E6": ("E1",)}


@pytest.mark.parametrize("size", range(1, len(NAMES) + 1))
def test_every_choice_is_closed_under_what_its_experiments_need_and_says_what_it_added(size):
    for asked in itertools.combinations(NAMES, size):
        chosen, added = experiments.select(",".join(name.lower() if i % 2 else name for i, name in enumerate(asked)))
        assert chosen == closure(set(asked))
        assert set(added) == chosen - set(asked)
        for need, by in added.items():  # each added one is named with the asked ones that need it
            assert set(by) == {m.NAME for m in results.EXPERIMENTS
                               if m.NAME in chosen and need in getattr(m, "NEEDS", ())}


def test_no_choice_is_every_experiment():
    assert experiments.select(None) == (None, {})
    assert experiments.select(" E2 , e7 ,") == (frozenset({"E2", "E7"}), {})


@pytest.mark.parametrize(("only", "found"), [("E8", "'E8'"), ("E1,x", "'x'"), (",,", "none"), ("", "none"),
                                             ("E1;E2", "'E1;E2'"), ("a,b,c,d,e,a,b", "'a', 'b', 'c' and 2 more"),
                                             ("E" * 100_000, f"'{'E' * 19}..."),
                                             ("\U0010ffff" * 20, repr("\U0010ffff" * 2)[:20] + "...")],
                         ids=["unknown", "one-unknown", "commas", "empty", "semicolon", "many", "long", "escapes"])
def test_a_name_that_is_no_experiment_is_one_line_exit_2_and_no_folder(tmp_path, capsys, only, found):
    out = tmp_path / "e"
    assert cli.main(["experiments", "--quick", "--only", only, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"--only: expected experiment names among {', '.join(NAMES)}, separated by commas, found {found}"]
    assert not out.exists()


# E1's answers (ASR, PD) and E7's pairs: reproduced by E1 itself, and the three ways E7 can qualify it
CASES = [(1.4, 0.9, []), (1.1, 1.2, [(1.3, 1.1), (1.0, 1.2)]), (1.1, 1.2, [(1.4, 0.9)]), (1.1, 1.2, [(1.0, 1.2)])]


@pytest.mark.parametrize(("asr", "pd", "pairs"), CASES)
def test_a_verdict_without_an_experiment_it_needs_is_not_run_and_one_judged_without_another_says_so(asr, pd, pairs):
    whole = synthetic_results(asr, pd, pairs)
    every = {claim: (verdict, why) for claim, verdict, why in conditions.verdicts(whole)}
    # what each claim's verdict reads beside what it needs, in CLAIMS' order (from the verdict functions)
    reading = dict(zip(every, [{"E2", "E7"}, {"E7"}, set(), set(), {"E2", "E7"}, set(), set()], strict=True))
    for drop in NAMES:
        part = dataclasses.replace(whole, experiments={k: v for k, v in whole.experiments.items() if k != drop})
        seen = conditions.verdicts(part)
        assert [claim for claim, _, _ in seen] == list(every)
        for claim, verdict, why in seen:
            needs = next(n for c, n, _, _ in conditions.CLAIMS if c == claim)
            reads = reading[claim]
            if drop in needs:
                assert (verdict, why) == (conditions.NOT_RUN, f"{drop} was not run (--only)")
            elif drop in reads:
                assert why.endswith(f" (judged without {drop}, not run: --only)")
                assert "E7 was not run" not in why and "no E7 condition" not in why
                if drop == "E7":  # only E1's and E4's own numbers are left to judge by
                    assert verdict in (conditions.REPRODUCED, conditions.NOT_REPRODUCED)
                    assert "E7" not in why.removesuffix(f" (judged without {drop}, not run: --only)")
            else:
                assert (verdict, why) == every[claim]


@pytest.fixture(scope="module")
def only_e3_e6(tmp_path_factory, fmu_paths):
    """`experiments --quick --only E3,e6` (no tuning with --quick: E6's sweeps with the defaults)."""
    out = tmp_path_factory.mktemp("only") / "out"
    stream = io.StringIO()
    result = experiments.run_experiments(out, experiments.QUICK, workers=2, stream=stream, only="E3,e6")
    return result, stream.getvalue()


def test_the_chosen_experiments_fly_the_runs_the_whole_command_flies_and_no_other(only_e3_e6):
    result, stream = only_e3_e6
    assert "experiments: also E1, which E6 needs" in stream
    reference = json.loads(REFERENCE.read_text())
    found = digest(result.folder)
    # E1, E3 and E6's runs with the defaults (the reference's E6 had tuned gains, which --quick does not tune)
    ours = ("e1/", "e3/", "e6-di/", "e6/comparison-asr-defaults-")
    assert found["runs"].keys() == {name for name in reference["runs"] if name.startswith(ours)}
    fixed = fixed_route_reference()
    assert_runs_match(found["runs"], {name: run for name, run in fixed["runs"].items() if name.startswith(ours)})
    e1 = {path: value for path, value in fixed["results"].items() if path.startswith("E1.")}
    assert e1 and all(found["results"].get(path) == value for path, value in e1.items())


def test_the_report_and_results_hold_the_chosen_experiments_alone(only_e3_e6):
    result, _ = only_e3_e6
    data = json.loads((result.folder / "results.json").read_text())
    assert [name for name in NAMES if name in data] == ["E1", "E3", "E6"]
    text = result.report.read_text()
    sections = [line.split(".")[0][3:] for line in text.splitlines() if line.startswith("## E")]
    assert sections == ["E1", "E3", "E6"]
    assert "`python -m planner_controller experiments --quick --only E1,E3,E6`" in text
    assert "Only E1, E3, E6 were run" in text
    assert "tuning they need" not in text  # --quick tunes nothing (the committed full report says it: its tuning ran)
    read = results.load(result.folder / "results.json")
    verdicts = {claim: verdict for claim, verdict, _ in conditions.verdicts(read)}
    assert [verdicts[claim] == conditions.NOT_RUN for claim, _, _, _ in conditions.CLAIMS] == \
        [not set(needs) <= {"E1", "E3", "E6"} for _, needs, _, _ in conditions.CLAIMS]
    figures = sorted(p.name for p in (result.folder / "figures").iterdir())
    assert figures and all(name.split("_")[0] in ("e1", "e3", "e6") for name in figures)
    assert results.render(read) == text  # it reads back the same
    assert Path(result.folder / "e7").exists() is False


def test_e7_alone_on_the_phased_schedule_flies_no_empty_phase_and_its_report_counts_its_runs(tmp_path, fmu_paths):
    stream = io.StringIO()
    result = experiments.run_experiments(tmp_path / "out", experiments.QUICK, workers=2, stream=stream,
                                         schedule="phased", only="e7")
    e7 = result.records.of(conditions.E7)
    assert e7.run_count > 0 and list(result.records.experiments) == ["E7"]
    assert "experiments:" not in stream.getvalue()  # no bar (and no read-back) for the empty E1-E6 phase
    assert sorted(p.name for p in result.folder.iterdir()) == ["e7", "e7-scenarios", "figures", "report.md",
                                                              "results.json"]
    text = result.report.read_text()
    assert f"`python -m planner_controller experiments --quick --only E7`: {e7.run_count} runs" in text
    assert "tuning they need" not in text
    assert "## Summary" not in text  # E7 has no summary lines: no empty table
    assert all(verdict == conditions.NOT_RUN for _, verdict, _ in conditions.verdicts(result.records))
    assert "not run:" not in experiments.summary(result)  # the console lists the judged verdicts only


def test_the_header_counts_the_tuning_only_when_the_tuning_command_ran():
    committed = results.load(Path(__file__).parents[1] / "docs" / "results" / "results.json")  # a full run, tuned
    assert "(and the tuning they need)" in results.render(committed).splitlines()[2]
    e6 = committed.of(E6)
    given = dataclasses.replace(e6, tuning=dataclasses.replace(e6.tuning, kinds={
        kind: dataclasses.replace(t, wall_time_s=0.0) for kind, t in e6.tuning.kinds.items()}))  # gains files
    without = {k: v for k, v in committed.experiments.items() if k != "E6"}
    for r in (dataclasses.replace(committed, experiments={**committed.experiments, "E6": given}),
              dataclasses.replace(committed, experiments=without)):
        assert "tuning" not in results.render(r).splitlines()[2]
