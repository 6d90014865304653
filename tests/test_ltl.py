"""Spot wrapper: parse errors, label evaluation, lasso checks and finite-prefix verdicts.

Formula 8 of the thesis is the running example: GF photo & G(photo -> X upload) & G(upload -> X photo).
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_controller.planning import ltl

F8 = "GF photo & G(photo -> X upload) & G(upload -> X photo)"
E = frozenset()
P = frozenset({"photo"})
U = frozenset({"upload"})
PU = frozenset({"photo", "upload"})


def test_formula8_automaton_is_state_based_buchi() -> None:
    aut = ltl.translate(F8)
    assert set(aut.propositions) == {"photo", "upload"}
    assert aut.accepting and aut.initial not in aut.accepting  # nothing read yet: GF photo is pending
    assert aut.live == frozenset(aut.states)


def test_label_evaluation_on_letters() -> None:
    aut = ltl.translate(F8)
    q0 = aut.initial
    (after_photo,) = aut.successors(q0, P)
    assert after_photo in aut.accepting
    assert aut.successors(after_photo, P) == ()  # photo -> X upload
    assert aut.successors(after_photo, E) == ()  # X reads the next request visit: it must be upload
    (after_upload,) = aut.successors(after_photo, U)
    assert aut.successors(after_upload, U) == ()
    assert aut.successors(after_upload, P) == (after_photo,)
    # The empty letter (the start cell) keeps the initial state; unknown propositions are ignored.
    assert aut.successors(q0, E) == (q0,)
    assert aut.successors(q0, P | {"extinguish"}) == aut.successors(q0, P)
    # A letter with both propositions is one minterm, not two.
    assert aut.successors(q0, PU) and aut.successors(q0, PU) != aut.successors(q0, P)


@pytest.mark.parametrize(
    ("prefix", "cycle", "accepted"),
    [
        ([E], [P, U], True),
        ([], [P, U], True),
        ([E, U], [P, U], True),
        ([], [PU], True),
        ([E], [U, P], True),
        ([E], [P, P, U], False),  # photo twice
        ([E, P, P], [U, P], False),
        ([E], [P], False),
        ([E], [E], False),  # GF photo fails
        ([P, U], [U], False),  # upload -> X photo fails, and photo only once
    ],
)
def test_lasso_checks_on_known_words(prefix: list, cycle: list, accepted: bool) -> None:
    assert ltl.lasso_satisfies(F8, prefix, cycle) is accepted


def _formula8_holds(prefix: list[frozenset], cycle: list[frozenset]) -> bool:
    """Formula 8 evaluated by hand on prefix·cycle^ω (two turns of the cycle cover every position)."""
    word = prefix + cycle + cycle
    horizon = len(prefix) + len(cycle)
    for i in range(horizon):
        if "photo" in word[i] and "upload" not in word[i + 1]:
            return False
        if "upload" in word[i] and "photo" not in word[i + 1]:
            return False
    return any("photo" in letter for letter in cycle)


LETTERS = st.sampled_from([E, P, U, PU])


@settings(max_examples=150, derandomize=True, deadline=None)
@given(st.lists(LETTERS, max_size=4), st.lists(LETTERS, min_size=1, max_size=4))
def test_lasso_check_agrees_with_hand_evaluation(prefix: list, cycle: list) -> None:
    assert ltl.lasso_satisfies(F8, prefix, cycle) is _formula8_holds(prefix, cycle)


@settings(max_examples=100, derandomize=True, deadline=None)
@given(st.lists(LETTERS, max_size=4), st.lists(LETTERS, min_size=1, max_size=4))
def test_every_prefix_of_an_accepted_lasso_is_consistent(prefix: list, cycle: list) -> None:
    aut = ltl.translate(F8)
    if ltl.lasso_satisfies(F8, prefix, cycle):
        word = prefix + cycle + cycle
        assert all(ltl.prefix_consistent(aut, word[:n]) for n in range(len(word) + 1))


def test_lasso_needs_a_cycle() -> None:
    with pytest.raises(ValueError, match="cycle"):
        ltl.lasso_satisfies(F8, [E], [])


@pytest.mark.parametrize(
    ("visits", "consistent"),
    [([], True), ([E, P, U, P], True), ([E, P, P], False), ([U, U], False), ([E, E, E], True)],
)
def test_prefix_consistency(visits: list, consistent: bool) -> None:
    assert ltl.prefix_consistent(ltl.translate(F8), visits) is consistent


@pytest.mark.parametrize(
    ("formula", "visits", "verdict"),
    [
        (F8, [E, P, U, P], None),  # consistent, never decided by a finite run
        (F8, [E, P, P], False),
        ("F photo", [E, P], True),
        ("F photo", [E, U], None),
        ("G !upload", [E, U], False),
        ("G !upload", [E, P], None),
        ("photo U upload", [P, P, U], True),
        ("photo U upload", [P, E], False),
    ],
)
def test_decided_satisfied(formula: str, visits: list, verdict: bool | None) -> None:
    assert ltl.decided_satisfied(formula, visits) is verdict


@pytest.mark.parametrize(
    ("formula", "column", "what"),
    [
        ("G(a & & b)", 7, "unexpected short and operator"),
        ("G(photo -> ", 12, "unexpected end of formula"),
        (")", 1, "unexpected closing parenthesis"),
    ],
)
def test_syntax_error_is_one_line_with_position(formula: str, column: int, what: str) -> None:
    with pytest.raises(ltl.FormulaSyntaxError) as info:
        ltl.translate(formula)
    message = str(info.value)
    assert "\n" not in message
    assert f"column {column}:" in message and what in message


def test_empty_formula_is_a_syntax_error() -> None:
    with pytest.raises(ltl.FormulaSyntaxError, match="non-empty"):
        ltl.parse("  ")


def test_unknown_proposition() -> None:
    ltl.check_propositions(F8, {"photo", "upload", "extra"})
    with pytest.raises(ltl.UnknownPropositionError) as info:
        ltl.check_propositions("GF photo & GF uplaod", {"photo", "upload"})
    assert "uplaod" in str(info.value) and "\n" not in str(info.value)
