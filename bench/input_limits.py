"""What the caps on a mission's automata cost (issue 14): each formula and local expression is built once per
process in a forked child (bounded.run_capped) instead of in the caller.

Printed beside the baseline of the same run: Spot's translation of the thesis's formula 8 and the DFA of
formula 9's local expression built in this process, against the same work through the capped child (the
per-process cache cleared before each repetition, so every capped figure includes a fork); and the check of
the surveillance scenario's mission (`Scenario.compile_mission`: the formula and its negation translated, the
DFA, the product), which a run does once before it flies; and its load alone (syntax and ranges, no automata).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path

import spot
from automata.fa.dfa import DFA
from automata.fa.nfa import NFA

from planner_controller.planning import local_spec, ltl
from planner_controller.scenario import load

REPO = Path(__file__).resolve().parent.parent
SURVEILLANCE = REPO / "scenarios" / "surveillance.toml"
FORMULA_8 = "GF photo & G(photo -> X upload) & G(upload -> X photo)"
LOCAL_9 = "(extinguish|assist)*"
REPEATS = 30


def median_ms(work: Callable[[], object], before: Callable[[], object] = lambda: None) -> float:
    samples = []
    for _ in range(REPEATS):
        before()
        started = time.perf_counter()
        work()
        samples.append(time.perf_counter() - started)
    return 1e3 * statistics.median(samples)


def clear() -> None:
    ltl._translated.cache_clear()
    local_spec._constructed.cache_clear()


def main() -> None:
    names = ["extinguish", "assist"]
    encoded, symbols = local_spec._encode(LOCAL_9, frozenset(names))
    rows = [
        ("Spot translation of formula 8",
         median_ms(lambda: spot.translate(FORMULA_8, "Buchi", "state-based")),
         median_ms(lambda: ltl.translate(FORMULA_8), clear)),
        ("local DFA of formula 9",
         median_ms(lambda: DFA.from_nfa(NFA.from_regex(encoded, input_symbols=set(symbols.values())))),
         median_ms(lambda: local_spec.LocalSpec.compile(LOCAL_9, names), clear)),
    ]
    scenario = load(SURVEILLANCE)
    cached = median_ms(scenario.compile_mission)
    cold = median_ms(scenario.compile_mission, clear)
    loading = median_ms(lambda: load(SURVEILLANCE))
    print(f"input limits: median of {REPEATS}, ms (in process | capped child, a fork each | ratio)")
    for name, direct, capped in rows:
        print(f"  {name:<32} {direct:8.2f} | {capped:8.2f} | {capped / direct:6.1f}x")
    print(f"  {'surveillance.toml: its mission':<32} {cached:8.2f} | {cold:8.2f} | {cold / cached:6.1f}x"
          "   (cached automata | built in capped children)")
    print(f"  {'surveillance.toml: load alone':<32} {loading:8.2f} | (syntax and ranges: no automata, no product)")


if __name__ == "__main__":
    main()
