"""The global transition system, the product with the Büchi automaton, pruning, energy and global plan."""

from __future__ import annotations

import math

import networkx as nx
import pytest

from planner_controller.planning import ltl
from planner_controller.planning.environment import Box, Environment
from planner_controller.planning.product import PlanningError, build_product, build_transition_system

F8 = "GF photo & G(photo -> X upload) & G(upload -> X photo)"

# Hand example. A 7x2x1 strip: a = (0,0,0), c = (1,0,0), s (start) = (3,0,0), b = (6,0,0). Paths avoid the
# other request cells, so a and s only meet around c, through row y = 1.
#   s->a 5, s->c 2, s->b 3; a->c 1, a->b 8; c->a 1, c->b 5; b->a 8, b->c 5; self-loops 1.
A, B, C, S = (0, 0, 0), (6, 0, 0), (1, 0, 0), (3, 0, 0)
STRIP = Environment((7, 2, 1), global_requests={"a": [A], "b": [B], "c": [C]})
SEQUENCE = "F(a & F b)"


def test_transition_system_weights_by_hand() -> None:
    ts = build_transition_system(STRIP, S)
    assert ts.states == (S, A, C, B)
    expected = {
        S: {A: 5, C: 2, B: 3},
        A: {A: 1, C: 1, B: 8},
        C: {A: 1, C: 1, B: 5},
        B: {A: 8, C: 5, B: 1},
    }
    assert {u: dict(ts.weights[u]) for u in ts.states} == expected
    assert ts.labels[S] == frozenset() and ts.labels[C] == {"c"}


def _phase(product, p) -> str:
    """Name a product state's Büchi state by what it still waits for (Spot's numbering is not fixed)."""
    aut = product.buchi
    q = p[1]
    if q in aut.accepting:
        return "done"
    return (
        "wait_b"
        if aut.successors(q, frozenset({"b"})) and any(s in aut.accepting for s in aut.successors(q, frozenset({"b"})))
        else "wait_a"
    )


def test_product_and_energy_by_hand() -> None:
    # F(a & F b): wait_a --a--> wait_b --b--> done. c carries a proposition the formula does not mention.
    product = build_product(STRIP, S, SEQUENCE)
    energy = {(p[0], _phase(product, p)): product.energy(p) for p in product.states}
    # Accepting states: 0. V(c, wait_b) = c->b = 5; V(a, wait_b) = a->c->b = 6 (not a->b = 8);
    # V(c, wait_a) = c->a + 6 = 7; V(b, wait_a) = b->c + 7 = 12; V(s, wait_a) = s->c + 7 = 9.
    expected_waiting = {
        (C, "wait_b"): 5,
        (A, "wait_b"): 6,
        (C, "wait_a"): 7,
        (B, "wait_a"): 12,
        (S, "wait_a"): 9,
    }
    assert {k: v for k, v in energy.items() if k[1] != "done"} == expected_waiting
    assert all(v == 0 for k, v in energy.items() if k[1] == "done")
    assert {k[0] for k in energy if k[1] == "done"} == {A, B, C}
    (p0,) = product.initial
    assert p0[0] == S and product.energy(p0) == 9


def test_global_plan_by_hand_and_checked_by_spot() -> None:
    product = build_product(STRIP, S, SEQUENCE)
    plan = product.global_plan()
    # s -> c -> a -> c -> b (2 + 1 + 1 + 5 = 9), then a hold next to b: nothing is left to do, and holding
    # costs less than b's self-loop (1).
    assert plan.cells == (S, C, A, C, B)
    assert (plan.prefix_cost, plan.cycle_cost) == (9, 0) and plan.holds
    assert plan.prefix_word == (frozenset(), {"c"}, {"a"}, {"c"}, {"b"})
    assert plan.cycle_word == (frozenset(),)
    assert ltl.lasso_satisfies(SEQUENCE, plan.prefix_word, plan.cycle_word)
    assert not ltl.lasso_satisfies("F(b & F a)", plan.prefix_word, plan.cycle_word)


def test_formula8_plan_alternates_photo_and_upload() -> None:
    # 6x3x1 room, wall x = 2 for y in {0, 1}: start (1,1,0) -> photo 2, -> upload 7, photo <-> upload 9.
    env = Environment(
        (6, 3, 1),
        obstacle_boxes=[Box((2, 0, 0), (2, 1, 0))],
        global_requests={"photo": [(0, 0, 0)], "upload": [(5, 0, 0)]},
    )
    product = build_product(env, (1, 1, 0), F8)
    plan = product.global_plan()
    assert plan.cells == ((1, 1, 0), (0, 0, 0), (5, 0, 0))
    assert (plan.prefix_cost, plan.cycle_cost) == (2, 18)
    assert ltl.lasso_satisfies(F8, plan.prefix_word, plan.cycle_word)
    assert product.energy(product.initial_state()) == 2


PHOTO_UPLOAD = Environment((7, 2, 1), global_requests={"photo": [A], "upload": [B]})


@pytest.mark.parametrize(
    ("world", "formula", "start"),
    [(STRIP, SEQUENCE, S), (PHOTO_UPLOAD, F8, (2, 1, 0)), (STRIP, "GF a & GF b & G(c -> X a)", S)],
)
def test_energy_solves_bellman_and_accepting_states_are_cyclic(world: Environment, formula: str, start) -> None:
    product = build_product(world, start, formula)
    graph = nx.DiGraph([(p, q) for p in product.states for q in product.successors(p)])
    for p in product.states:
        if p in product.holding:
            assert product.energy(p) == 0 and p[1] in product.buchi.holds
        elif p in product.accepting:
            assert product.energy(p) == 0
            assert any(nx.has_path(graph, q, p) for q in product.successors(p))  # pruning kept only cyclic ones
        else:
            best = min(product.weight(p, q) + product.energy(q) for q in product.successors(p))
            assert product.energy(p) == best
    plan = product.global_plan()
    assert ltl.lasso_satisfies(formula, plan.prefix_word, plan.cycle_word)


def test_empty_language_is_rejected() -> None:
    # GF a & G(a -> X !a) is satisfiable, but not with a as the only request: the next visit is always a.
    only_a = Environment((4, 1, 1), global_requests={"a": [(3, 0, 0)]})
    with pytest.raises(ltl.EmptyLanguageError) as info:
        build_product(only_a, (0, 0, 0), "GF a & G(a -> X !a)")
    assert "\n" not in str(info.value)
    # With a second request to visit in between, the same mission has a plan, a b a b ...
    with_b = Environment((4, 1, 1), global_requests={"a": [(3, 0, 0)], "b": [(1, 0, 0)]})
    plan = build_product(with_b, (0, 0, 0), "GF a & G(a -> X !a)").global_plan()
    assert ltl.lasso_satisfies("GF a & G(a -> X !a)", plan.prefix_word, plan.cycle_word)
    assert {c for c in plan.cycle_word} == {frozenset({"a"}), frozenset({"b"})}


def test_unsatisfiable_formula_is_rejected() -> None:
    with pytest.raises(ltl.EmptyLanguageError):
        build_product(STRIP, S, "F a & G !a")


def test_unknown_proposition_is_rejected_before_translation() -> None:
    with pytest.raises(ltl.UnknownPropositionError, match="fire"):
        build_product(STRIP, S, "F a & F fire")


def test_advance_follows_the_least_energy_successor() -> None:
    product = build_product(STRIP, S, SEQUENCE)
    p = product.initial_state()
    on_c = product.advance(p, C)
    assert on_c[0] == C and product.energy(on_c) == 7
    on_a = product.advance(on_c, A)
    assert product.energy(on_a) == 6
    on_b = product.advance(product.advance(on_a, C), B)
    assert on_b in product.accepting
    assert product.weight(on_a, product.advance(on_a, C)) == 1
    assert math.isinf(product.energy((S, 99)))


def test_advance_into_a_violating_cell_raises() -> None:
    env = Environment((6, 1, 1), global_requests={"photo": [(0, 0, 0)], "upload": [(5, 0, 0)]})
    product = build_product(env, (2, 0, 0), F8)
    after_photo = product.advance(product.initial_state(), (0, 0, 0))
    with pytest.raises(PlanningError, match="violates"):
        product.advance(after_photo, (0, 0, 0))  # photo twice in a row


def test_cells_no_edge_reads_get_no_field_and_stay_sinks() -> None:
    # F a & G !d: no run enters d, so T has no edge into d's cells and keeps no distance field to them; the
    # paths to a still go around them (d at (2, 0) forces the way through y = 1).
    env = Environment((5, 2, 1), global_requests={"a": [(4, 0, 0)], "d": [(2, 0, 0)]})
    product = build_product(env, (0, 0, 0), "F a & G !d")
    assert set(product.ts.fields.fields) == {(4, 0, 0)}
    assert all((2, 0, 0) not in out for out in product.ts.weights.values())
    assert product.ts.weights[(0, 0, 0)] == {(4, 0, 0): 6}
    holding = product.advance(product.initial_state(), (4, 0, 0))
    assert product.holds(holding) and product.energy(holding) == 0
