"""The local mission specification: a regular expression over local request names (thesis section 3.2).

Example: `(extinguish|assist)*` (thesis formula 9). The sequence of served local requests must stay a
prefix of a word of the expression's language; a request is *enabled* when serving it next keeps that so
(Ulusoy & Belta 2014, "D_service = sensed ∩ enabled").

Syntax: request names, juxtaposition (whitespace) for concatenation, `|` for union, `&` for intersection,
postfix `*`, `+`, `?`, and parentheses. The regular-expression work (parsing, NFA, determinisation,
minimisation) is done by `automata-lib` (`NFA.from_regex`, `DFA.from_nfa`); this module only maps each
request name to one symbol of that library's single-character alphabet and keeps the DFA's state. The
construction runs in a forked child under a time cap and a memory cap, and its DFA is refused above a
state cap (`bounded.LOCAL_SECONDS`, `LOCAL_STATES`, `MEMORY`); each expression is built once per process.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from functools import lru_cache
from types import MappingProxyType

from automata.base.exceptions import AutomatonException, RegexException
from automata.fa.dfa import DFA
from automata.fa.nfa import NFA

from planner_controller.bounded import LOCAL_SECONDS, LOCAL_STATES, run_capped
from planner_controller.planning.ltl import SpecificationError

_TOKEN = re.compile(r"\s*(?:([a-z][a-z0-9_]*)|([()|&*+?]))")
_FIRST_SYMBOL = 0x100  # Latin Extended-A: printable, and none of automata-lib's reserved characters
MAX_EXPRESSION_CHARS = 4096  # automata-lib's regex parser recurses on the nesting depth


class LocalSpecError(SpecificationError):
    """A local specification that does not parse, names an unknown request or accepts nothing."""


@dataclass(frozen=True)
class _Machine:
    """A minimal DFA over request names, restricted to the states that can still reach acceptance."""

    initial: object
    final: frozenset[object]
    step: Mapping[object, Mapping[str, object]]  # state -> request name -> next state


def _encode(expression: str, names: frozenset[str]) -> tuple[str, dict[str, str]]:
    """Rewrite the expression over single-character symbols, one per request name."""
    if len(expression) > MAX_EXPRESSION_CHARS:
        raise LocalSpecError(f"local specification {expression[:40]!r}...: {len(expression)} characters, expected "
                             f"at most {MAX_EXPRESSION_CHARS} (a fixed cap: the parser recurses on its depth)")
    symbols = {name: chr(_FIRST_SYMBOL + i) for i, name in enumerate(sorted(names))}
    out: list[str] = []
    pos = 0
    while pos < len(expression):
        if expression[pos:].strip() == "":
            break
        m = _TOKEN.match(expression, pos)
        if m is None:
            column = pos + 1 + len(expression[pos:]) - len(expression[pos:].lstrip())
            raise LocalSpecError(f"local specification {expression!r}: column {column}: unexpected character")
        name, operator = m.groups()
        if name is not None:
            if name not in symbols:
                raise LocalSpecError(
                    f"local specification {expression!r}: {name!r} is not a local request "
                    f"(known: {', '.join(sorted(names)) or 'none'})"
                )
            out.append(symbols[name])
        else:
            out.append(operator)
        pos = m.end()
    if not out:
        raise LocalSpecError(f"local specification {expression!r}: expected a regular expression")
    return "".join(out), symbols


def _minimal_dfa(expression: str, encoded: str, symbols: Mapping[str, str]) -> tuple[object, frozenset, dict]:
    """In the capped child: the minimal DFA of the encoded expression as (initial, final states, transitions
    over request names), plain values that pickle."""
    try:
        dfa = DFA.from_nfa(NFA.from_regex(encoded, input_symbols=set(symbols.values())), minify=True)
    except (RegexException, AutomatonException, RecursionError) as err:
        message = str(err)
        for name, sym in symbols.items():
            message = message.replace(sym, name)
        raise LocalSpecError(f"local specification {expression!r}: {message}") from None
    name_of = {sym: name for name, sym in symbols.items()}
    moves = {s: {name_of[sym]: d for sym, d in out.items()} for s, out in dfa.transitions.items()}
    return dfa.initial_state, frozenset(dfa.final_states), moves


@lru_cache(maxsize=256)
def _constructed(expression: str, names: frozenset[str]) -> tuple[object, frozenset, dict]:
    encoded, symbols = _encode(expression, names)
    return run_capped(lambda: _minimal_dfa(expression, encoded, symbols), LOCAL_SECONDS)


def _compile(expression: str, names: frozenset[str]) -> _Machine:
    initial, final, transitions = _constructed(expression, names)
    LOCAL_STATES.check(len(transitions))
    # Keep only co-reachable states (those from which an accepting state is reachable).
    alive = set(final)
    grew = True
    while grew:
        grew = False
        for state, moves in transitions.items():
            if state not in alive and any(dst in alive for dst in moves.values()):
                alive.add(state)
                grew = True
    if initial not in alive:
        raise LocalSpecError(f"local specification {expression!r}: accepts no sequence of requests")
    step = {s: MappingProxyType({name: d for name, d in transitions[s].items() if d in alive}) for s in alive}
    return _Machine(initial, final, MappingProxyType(step))


@dataclass(frozen=True)
class LocalSpec:
    """A local specification in one state. Immutable: build it with `compile`; `advance` returns the next."""

    expression: str
    names: frozenset[str]  # every local request name of the environment
    machine: _Machine = field(repr=False, compare=False)
    state: object  # the DFA state after the requests served so far

    def __post_init__(self) -> None:
        if self.state not in self.machine.step:
            raise LocalSpecError(f"local specification {self.expression!r}: {self.state!r} is not a live state")

    @classmethod
    def compile(cls, expression: str, names: Iterable[str]) -> LocalSpec:
        """The specification in its initial state (nothing served yet)."""
        name_set = frozenset(names)
        machine = _compile(expression, name_set)
        return cls(expression, name_set, machine, machine.initial)

    def enabled(self) -> frozenset[str]:
        """The request names that may be served next."""
        return frozenset(self.machine.step[self.state])

    @property
    def accepting(self) -> bool:
        """Whether the requests served so far form a word of the language."""
        return self.state in self.machine.final

    def advance(self, name: str) -> LocalSpec:
        """The specification after serving a request named `name`; raises LocalSpecError if not enabled."""
        moves = self.machine.step[self.state]
        if name not in moves:
            raise LocalSpecError(
                f"local specification {self.expression!r}: request {name!r} is not enabled now "
                f"(enabled: {', '.join(sorted(moves)) or 'none'})"
            )
        return replace(self, state=moves[name])
