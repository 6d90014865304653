"""LTL formulas and their state-based Büchi automata, through Spot (`spottl`).

Sources: thesis section 2.4 (B = (S_B, S_B0, T_B, Sigma_B, F_B)); `shared/MATH.md`, "Planning";
`shared/DESIGN.md`, "LTL semantics we fix".

Conventions fixed here:

- The automaton is `spot.translate(f, 'Buchi', 'state-based')` (not 'BA', which spottl 2.13 reads as
  transition-based).
- A letter is the set of propositions true at a visited request cell. An edge label is evaluated on a
  letter by building the full minterm over the automaton's propositions (BDD variables numbered by
  `aut.get_dict().varnum(ap)`) and testing `cond & minterm != bddfalse`. Propositions the formula does not
  mention are ignored.
- A *visit sequence* is the word read so far: the label of the start cell first (folded into the initial
  states of the product), then the label of each global request cell entered, in order.
- Translation runs in a forked child under a time cap and a memory cap, and its automaton is refused above
  a state cap (`bounded.SPOT_SECONDS`, `SPOT_STATES`, `MEMORY`); each formula is translated once per
  process and its automaton kept as HOA text.
- Holding: a vehicle that stays, from some point on, in a cell without a global label reads the empty
  letter ∅ for ever (the word visits·∅^ω). ∅ is the minterm with every proposition of `aut.ap()` false
  (`bddtrue` when the automaton has none, e.g. for `true`). A state *accepts by holding* when some run
  reading ∅^ω from it is accepting (`Buchi.holds`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import spot
from spot import buddy

from planner_controller.bounded import SPOT_SECONDS, SPOT_STATES, run_capped

Letter = frozenset[str]
MAX_FORMULA_CHARS = 4096  # Spot's parser, printer and translator recurse on a formula's depth: 50,000 X crash it


class SpecificationError(ValueError):
    """Base of the errors a bad mission specification raises; each message is one line."""


class FormulaSyntaxError(SpecificationError):
    """An LTL formula Spot cannot parse; the message gives the 1-based column Spot points at."""


class UnknownPropositionError(SpecificationError):
    """A proposition of the formula that no cell of the environment carries."""


class EmptyLanguageError(SpecificationError):
    """A mission no run of the environment can satisfy (empty product language)."""


def _syntax_error(formula: str, report: str) -> FormulaSyntaxError:
    """Condense Spot's multi-line parse report to one line with the position of its first error."""
    lines = report.strip("\n").splitlines()
    if len(lines) >= 3 and lines[0].startswith(">>> ") and "^" in lines[1]:
        column = lines[1].index("^") - len(">>> ") + 1
        return FormulaSyntaxError(f"formula {formula!r}: column {column}: {lines[2].strip()}")
    return FormulaSyntaxError(f"formula {formula!r}: " + " ".join(line.strip() for line in lines if line.strip()))


def _minterm(bdd_dict: spot.bdd_dict, aps: Sequence[str], letter: Letter) -> object:
    """The BDD of the complete assignment over `aps`: the propositions in `letter` true, the others false.

    BDD variable numbers come from `bdd_dict.varnum(ap)`; they are not 0..n-1.
    """
    term = buddy.bddtrue
    for ap in aps:
        var = bdd_dict.varnum(spot.formula.ap(ap))
        term = term & (buddy.bdd_ithvar(var) if ap in letter else buddy.bdd_nithvar(var))
    return term


def parse(formula: str) -> spot.formula:
    """Parse an LTL formula with Spot; raises FormulaSyntaxError with a one-line message."""
    if not isinstance(formula, str) or not formula.strip():
        raise FormulaSyntaxError(f"formula {formula!r}: expected a non-empty LTL formula")
    if len(formula) > MAX_FORMULA_CHARS:
        raise FormulaSyntaxError(f"formula {formula[:40]!r}...: {len(formula)} characters, expected at most "
                                 f"{MAX_FORMULA_CHARS} (a fixed cap: Spot recurses on the formula's depth)")
    try:
        return spot.formula(formula)
    except SyntaxError as err:
        raise _syntax_error(formula, str(err)) from None


def propositions(formula: str) -> frozenset[str]:
    """The atomic propositions of a formula."""
    return frozenset(str(ap) for ap in spot.atomic_prop_collect(parse(formula)))


def check_propositions(formula: str, known: Iterable[str]) -> None:
    """Raise UnknownPropositionError if the formula names a proposition outside `known` (the request names
    some cell carries)."""
    known_set = frozenset(known)
    unknown = sorted(propositions(formula) - known_set)
    if unknown:
        raise UnknownPropositionError(
            f"formula {formula!r}: no cell carries proposition(s) {', '.join(unknown)}"
            f" (known: {', '.join(sorted(known_set)) or 'none'})"
        )


@dataclass(frozen=True, eq=False)
class Buchi:
    """A state-based Büchi automaton of an LTL formula, with label evaluation on letters.

    States are Spot's state numbers 0..n-1. `live` holds the states from which some infinite word is
    accepted (they reach an accepting state that lies on a cycle).
    """

    formula: str
    propositions: tuple[str, ...]  # the automaton's propositions, in Spot's order
    initial: int
    accepting: frozenset[int]
    live: frozenset[int]
    holds: frozenset[int]  # states from which reading ∅ for ever is accepted (an accepting ∅-lasso)
    _aut: spot.twa_graph = field(repr=False)
    _edges: tuple[tuple[tuple[int, object], ...], ...] = field(repr=False)  # per state: (dst, BDD cond)
    _cache: dict[tuple[int, Letter], tuple[int, ...]] = field(default_factory=dict, repr=False)

    @property
    def states(self) -> range:
        """All states."""
        return range(len(self._edges))

    def successors(self, q: int, props: Letter) -> tuple[int, ...]:
        """The states reached from q by reading the letter `props` (sorted, possibly empty)."""
        key = (q, frozenset(props) & frozenset(self.propositions))
        hit = self._cache.get(key)
        if hit is None:
            term = _minterm(self._aut.get_dict(), self.propositions, key[1])
            hit = tuple(sorted({dst for dst, cond in self._edges[q] if (cond & term) != buddy.bddfalse}))
            self._cache[key] = hit
        return hit

    def reads(self, props: Letter) -> bool:
        """Whether some edge of the automaton reads the letter `props` (from any state)."""
        return any(self.successors(q, props) for q in self.states)

    def run(self, visits: Sequence[Letter]) -> frozenset[int]:
        """The set of states some run reaches after reading `visits` from the initial state."""
        current = frozenset({self.initial})
        for letter in visits:
            current = frozenset(d for q in current for d in self.successors(q, letter))
        return current


def _live_states(edges: Sequence[Sequence[tuple[int, object]]], accepting: frozenset[int]) -> frozenset[int]:
    """States that reach an accepting state lying on a cycle (so their language is not empty)."""
    succ = [{dst for dst, cond in out if cond != buddy.bddfalse} for out in edges]
    pred: list[set[int]] = [set() for _ in edges]
    for q, out in enumerate(succ):
        for d in out:
            pred[d].add(q)

    def closure(seeds: Iterable[int], graph: Sequence[set[int]]) -> set[int]:
        seen: set[int] = set()
        stack = list(seeds)
        while stack:
            q = stack.pop()
            if q not in seen:
                seen.add(q)
                stack.extend(graph[q])
        return seen

    recurrent = {f for f in accepting if f in closure(succ[f], succ)}
    return frozenset(closure(recurrent, pred))


def _translate_hoa(formula: str) -> tuple[str, int]:
    """In the capped child: the state-based Büchi automaton of a parsed formula, as HOA text, and its size."""
    aut = spot.translate(formula, "Buchi", "state-based")
    return aut.to_str("hoa"), aut.num_states()


@lru_cache(maxsize=256)
def _translated(formula: str) -> tuple[str, int]:
    return run_capped(lambda: _translate_hoa(formula), SPOT_SECONDS)


def _automaton(f: spot.formula) -> spot.twa_graph:
    """`spot.translate(f, 'Buchi', 'state-based')` within the caps; raises bounded.CapExceeded past one."""
    hoa, states = _translated(str(f))
    SPOT_STATES.check(states)
    return spot.automaton(hoa)


def translate(formula: str) -> Buchi:
    """The state-based Büchi automaton of `formula`: `spot.translate(f, 'Buchi', 'state-based')`."""
    aut = _automaton(parse(formula))
    # state_is_accepting below is only meaningful for state-based Büchi acceptance ('BA' would not give it).
    if not (aut.prop_state_acc().is_true() and aut.acc().is_buchi()):
        raise SpecificationError(f"formula {formula!r}: Spot did not return a state-based Büchi automaton")
    edges = tuple(tuple((e.dst, e.cond) for e in aut.out(s)) for s in range(aut.num_states()))
    accepting = frozenset(s for s in range(aut.num_states()) if aut.state_is_accepting(s))
    aps = tuple(str(ap) for ap in aut.ap())
    empty = _minterm(aut.get_dict(), aps, frozenset())
    on_empty = tuple(tuple((dst, cond) for dst, cond in out if (cond & empty) != buddy.bddfalse) for out in edges)
    return Buchi(
        formula=formula,
        propositions=aps,
        initial=aut.get_init_state_number(),
        accepting=accepting,
        live=_live_states(edges, accepting),
        holds=_live_states(on_empty, accepting),
        _aut=aut,
        _edges=edges,
    )


def lasso_satisfies(formula: str, prefix: Sequence[Letter], cycle: Sequence[Letter]) -> bool:
    """Whether the ultimately periodic word prefix·cycle^ω satisfies the formula.

    Checked with Spot: the word (`spot.twa_word`) satisfies f exactly when the automaton of !f does not
    intersect it (`shared/MATH.md`, "Planning").
    """
    if not cycle:
        raise ValueError("a lasso needs a non-empty cycle")
    f = parse(formula)
    negation = _automaton(spot.formula.Not(f))
    aps = sorted(str(ap) for ap in spot.atomic_prop_collect(f))
    for ap in aps:
        negation.register_ap(ap)
    bdd_dict = negation.get_dict()
    word = spot.twa_word(bdd_dict)
    for letter in prefix:
        word.prefix.push_back(_minterm(bdd_dict, aps, letter))
    for letter in cycle:
        word.cycle.push_back(_minterm(bdd_dict, aps, letter))
    return not negation.intersects(word)


def prefix_consistent(aut: Buchi, visits: Sequence[Letter]) -> bool:
    """Whether some run of `aut` reading `visits` can still be extended to an accepting run."""
    return bool(aut.run(visits) & aut.live)


def decided_satisfied(formula: str, visits: Sequence[Letter]) -> bool | None:
    """Whether a finite visit sequence already decides the formula.

    True if every infinite continuation satisfies it (a good prefix: the automaton of !f has no live
    state left), False if none does (a bad prefix: the automaton of f has none left), None otherwise.
    """
    if not prefix_consistent(translate(formula), visits):
        return False
    if not prefix_consistent(translate(f"!({formula})"), visits):
        return True
    return None
