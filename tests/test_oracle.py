"""The random-world oracle (tests/oracle.py) on tiny worlds decided by hand: a wrong oracle fails these."""

from __future__ import annotations

import math

import pytest

from tests.oracle import Grid, accepting_visits, decide, satisfies


def corridor(length: int, labels: dict[int, str], start: int = 0) -> Grid:
    """A tube of `length` cells along x; labels: x -> request name."""
    return Grid((length, 1, 1), frozenset(), {(x, 0, 0): p for x, p in labels.items()}, (start, 0, 0))


def room(shape, blocked, labels, start=(0, 0, 0)) -> Grid:
    return Grid(shape, frozenset(blocked), labels, start)


def ring_around(c):
    """The six face neighbours of c."""
    x, y, z = c
    return {(x + 1, y, z), (x - 1, y, z), (x, y + 1, z), (x, y - 1, z), (x, y, z + 1), (x, y, z - 1)}


def test_walled_off_goal_is_infeasible():
    g = (3, 3, 1)
    v = decide(room((6, 6, 3), ring_around(g), {g: "g"}), "F g")
    assert not v.feasible and "not reachable" in v.reason


def test_walled_off_local_request_is_refused_like_the_loader_does():
    ell = (3, 3, 1)
    grid = Grid((6, 6, 3), frozenset(ring_around(ell)), {(5, 5, 2): "g"}, (0, 0, 0), frozenset({ell}))
    assert not decide(grid, "F g").feasible


def test_reach_avoid_with_the_goal_behind_the_hazard_is_infeasible():
    # start . h g : g only through h
    v = decide(corridor(4, {2: "h", 3: "g"}), "!h U g")
    assert not v.feasible and v.stay_length == math.inf and v.cycle_length == math.inf


def test_reach_avoid_takes_the_detour_round_the_hazard():
    # a 3 x 3 floor; h in the middle of the straight line from the start to g: the detour is 2 longer than 2
    grid = room((3, 3, 1), [], {(1, 0, 0): "h", (2, 0, 0): "g"})
    v = decide(grid, "!h U g")
    assert v.feasible and v.stay_length == 4 and v.optimal == 4
    assert decide(grid, "F g").stay_length == 2  # passing through h is fine when h is not avoided


def test_safety_and_true_accept_by_holding():
    grid = corridor(3, {1: "a"})
    for formula in ("G !a", "true"):
        v = decide(grid, formula)
        assert v.feasible and v.stay_length == 0 and v.completes_by_staying, formula


def test_false_and_a_forced_hazard_are_infeasible():
    assert not decide(corridor(3, {1: "a"}), "false").feasible
    assert not decide(corridor(3, {1: "d", 2: "a"}), "F a & G !d").feasible
    v = decide(corridor(3, {1: "a", 2: "d"}), "F a & G !d")
    assert v.feasible and v.stay_length == 1


def test_recurrence_with_b_unreachable_is_infeasible():
    b = (3, 3, 1)
    grid = room((6, 6, 3), ring_around(b), {(1, 1, 1): "a", b: "b"})
    assert not decide(grid, "GF a & GF b", cycles=2).feasible


def test_recurrence_with_b_behind_a_hazard_is_infeasible_by_the_semantics():
    # reachable (so not the loader's rule), but only through h
    v = decide(corridor(5, {1: "a", 3: "h", 4: "b"}), "GF a & GF b & G !h", cycles=2)
    assert not v.feasible and v.cycle_length == math.inf


def test_recurrence_lengths_count_prefix_and_cycles():
    # start(0) . a(2) . . b(5): Spot's automaton enters its accepting state on a after b, so the prefix is
    # 0 -> a -> b -> a (2 + 3 + 3 = 8) and each cycle b -> a is 6 more
    grid = corridor(6, {2: "a", 5: "b"})
    one = decide(grid, "GF a & GF b", cycles=1)
    two = decide(grid, "GF a & GF b", cycles=2)
    assert one.feasible and two.feasible and "cycle" in two.reason
    assert one.stay_length == math.inf and not two.completes_by_staying
    assert (one.cycle_length, two.cycle_length) == (14, 20)


def test_a_recurrence_must_leave_and_reenter_its_cell():
    # holding in a reads nothing: GF a with one a cell goes out and back in
    v = decide(corridor(2, {1: "a"}), "GF a", cycles=1)
    assert v.feasible and v.stay_length == math.inf and v.cycle_length == 3


def test_sequence_in_reverse_order_turns_back():
    # start c b a: reach a (3), then b and c on the way back (2)
    v = decide(corridor(4, {1: "c", 2: "b", 3: "a"}), "F(a & F(b & F c))")
    assert v.feasible and v.stay_length == 5


def test_unrelated_request_reads_the_empty_letter():
    v = decide(corridor(3, {1: "x", 2: "g"}), "F g & G !h")
    assert v.feasible and v.stay_length == 2


def test_next_means_the_next_request_entered():
    # X b after a: the next request entered must be b; passing through x in between breaks it
    assert decide(corridor(4, {1: "a", 2: "b", 3: "x"}), "F(a & X b)").stay_length == 2
    assert not decide(corridor(4, {1: "a", 2: "x", 3: "b"}), "F(a & X b)").feasible


def test_waypoints_lengthen_the_path_in_their_order():
    grid = corridor(6, {5: "g"}, start=2)
    assert decide(grid, "F g").stay_length == 3
    assert decide(grid, "F g", waypoints=[(0, 0, 0)]).stay_length == 2 + 5
    # the order binds the waypoints, not the formula: 2 -> 4 -> g -> 0 (3 + 5), or 2 -> 0 -> 4 -> g (2 + 4 + 1)
    assert decide(grid, "F g", waypoints=[(4, 0, 0), (0, 0, 0)]).stay_length == 8
    assert decide(grid, "F g", waypoints=[(0, 0, 0), (4, 0, 0)]).stay_length == 7


def test_start_on_a_request_is_refused():
    with pytest.raises(ValueError, match="start"):
        decide(corridor(3, {0: "a"}), "F a")


def test_spot_word_checks():
    assert satisfies("F a & G !d", ["a"])
    assert not satisfies("F a & G !d", ["a", "d"])
    assert not satisfies("F a", [])
    assert satisfies("G !a", [])
    assert satisfies("GF a & GF b", ["b"], ["a", "b"])
    assert not satisfies("GF a & GF b", ["a"], ["a"])
    # b a b a b a: the first accepting visit is the first a (index 1), then two more
    assert accepting_visits("GF a & GF b", "ab", ["b", "a", "b", "a", "b", "a"]) == (3, 1)
    assert accepting_visits("GF a & GF b", "ab", ["a", "a", "a"]) == (0, None)


def test_moving_through_unlabelled_cells_reads_nothing():
    # a . b: the unlabelled cell between them reads no letter, so b is still the next one after a
    assert decide(corridor(4, {1: "a", 3: "b"}), "F(a & X b)").stay_length == 3


def test_an_accepting_cycle_must_read_letters():
    # FG a: from then on only a. One a cell at a dead end behind c: leaving it reads c, and holding in it
    # reads the empty letter, so no word works; with two a cells side by side the vehicle goes to and fro
    assert not decide(corridor(3, {1: "c", 2: "a"}), "FG a").feasible
    v = decide(corridor(4, {1: "c", 2: "a", 3: "a"}), "FG a", cycles=1)
    assert v.feasible and v.stay_length == math.inf and "cycle" in v.reason and v.cycle_length == 3
