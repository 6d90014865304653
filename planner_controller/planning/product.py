"""The global transition system T, its product P = T ⊗ B with the mission's Büchi automaton, and the energy.

Sources: thesis section 2.4 (T, P and F_P); Ulusoy & Belta, IJRR 2014 (energy function, pruning);
`shared/MATH.md`, "Planning"; `shared/DESIGN.md`, "LTL semantics we fix".

- T: the start cell and the global request cells. From each state there is an edge to every request cell
  that a passable path reaches without passing through another request cell; its weight is that path's
  length in cell steps. A request cell's self-loop has weight 1 (it re-reads the cell's label).
- P: states (cell, q). (s, q) -> (s', q') when s -> s' in T and B reads L(s') from q to q'; the weight is
  that of s -> s'. The initial states fold in L(s0): {(s0, q') | q0 --L(s0)--> q'}. (s, q) is accepting
  when q is. (s, q) *accepts by holding* when the vehicle can hold next to s in a cell without a global
  label (`can_hold`) and q accepts the empty letter for ever (`Buchi.holds`): holding is a move, whose
  word is ∅^ω (ltl.py, "Holding"). Accepting states that cannot reach themselves are removed, and so are
  the states from which neither an accepting state nor a holding state is reachable (infinite energy).
- Energy V(p): the least weight of a path from p to an accepting or a holding state (0 on those),
  computed by one reverse Dijkstra from a virtual sink joined to each of them by a 0-weight edge.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import networkx as nx

from planner_controller.grid import Cell
from planner_controller.planning.environment import Environment, GoalFields
from planner_controller.planning.ltl import Buchi, EmptyLanguageError, Letter, check_propositions, translate

ProductState = tuple[Cell, int]  # (cell of T, state of B)
SELF_LOOP = 1  # cell steps: the weight of a request cell's self-loop in T (it re-reads the cell's label)


class PlanningError(RuntimeError):
    """A planning step that the product automaton does not allow (a caller's bug, not a user's input)."""


@dataclass(frozen=True, eq=False)
class TransitionSystem:
    """The weighted global transition system T (thesis section 2.4)."""

    start: Cell
    states: tuple[Cell, ...]  # the start cell first, then the other request cells in sorted order
    labels: Mapping[Cell, Letter]  # h_T: the global request names on each state's cell
    weights: Mapping[Cell, Mapping[Cell, int]]  # w_T: u -> v -> path length (cell steps)
    fields: GoalFields  # the cost-to-go: path lengths from every cell to each request cell (cell steps)
    holds: frozenset[Cell]  # states next to (or on) a cell without a global label, where the vehicle can hold


def can_hold(env: Environment, cell: Cell) -> bool:
    """Whether the vehicle at `cell` can hold in a cell with no global label: the cell itself or a free
    face neighbour (holding there reads the empty letter for ever)."""
    return not env.labels(cell) or any(not env.labels(n) for n in env.neighbours(cell))


def build_transition_system(
    env: Environment, start: Cell, readable: Callable[[Letter], bool] | None = None
) -> TransitionSystem:
    """T for a start cell: request-avoiding obstacle-aware path lengths between its states.

    One distance field per request cell, to it, with the request cells as sinks: its value at another state
    is that edge's weight, and its value at any cell is the receding horizon's cost-to-go. With `readable`
    (the automaton's `Buchi.reads`), only the cells whose label some edge of the automaton reads get edges
    and a field: no run of the product can enter the others (e.g. the cells of d in `G !d`), which stay
    sinks of every path.
    """
    start = env.check_start(start)
    requests = sorted(env.global_request_cells())
    sinks = frozenset(requests)
    states = (start, *[c for c in requests if c != start])
    targets = [c for c in requests if readable is None or readable(env.labels(c))]
    fields = env.goal_fields(targets, sinks)
    weights: dict[Cell, Mapping[Cell, int]] = {}
    for u in states:
        out = {v: int(d) for v in targets if v != u and math.isfinite(d := fields.distance(u, v))}
        if u in targets:
            out[u] = SELF_LOOP
        weights[u] = MappingProxyType(dict(sorted(out.items())))
    labels = {s: env.labels(s) for s in states}
    holds = frozenset(s for s in states if can_hold(env, s))
    return TransitionSystem(start, states, MappingProxyType(labels), MappingProxyType(weights), fields, holds)


@dataclass(frozen=True)
class Lasso:
    """An accepting run prefix·cycle^ω of P, or a prefix then a hold (`holds`). `prefix_word`/`cycle_word`
    are the letters it reads, ready for `ltl.lasso_satisfies`; the first letter is L(s0)."""

    prefix: tuple[ProductState, ...]  # from the start state, up to (excluding) the first cycle state
    cycle: tuple[ProductState, ...]  # starts at an accepting state; its last state returns to cycle[0];
    # () when the run ends by holding after the prefix's last state (its cycle word is then (∅,))
    prefix_cost: int  # cell steps
    cycle_cost: int  # cell steps
    prefix_word: tuple[Letter, ...]
    cycle_word: tuple[Letter, ...]

    @property
    def holds(self) -> bool:
        """Whether the run ends by holding (reading ∅ for ever) after its prefix."""
        return not self.cycle

    @property
    def cells(self) -> tuple[Cell, ...]:
        """The request cells visited, prefix then one turn of the cycle."""
        return tuple(p[0] for p in self.prefix + self.cycle)


def _dijkstra(
    graph: Mapping[ProductState, Iterable[tuple[ProductState, int]]], sources: Mapping[ProductState, int]
) -> tuple[dict[ProductState, int], dict[ProductState, ProductState]]:
    """Multi-source Dijkstra; returns distances and each state's predecessor on a shortest path."""
    dist: dict[ProductState, int] = {}
    parent: dict[ProductState, ProductState] = {}
    heap = [(d, p) for p, d in sources.items()]
    heapq.heapify(heap)
    best = dict(sources)
    while heap:
        d, p = heapq.heappop(heap)
        if p in dist:
            continue
        dist[p] = d
        for q, w in graph.get(p, ()):
            nd = d + w
            if q not in dist and nd < best.get(q, math.inf):
                best[q] = nd
                parent[q] = p
                heapq.heappush(heap, (nd, q))
    return dist, parent


@dataclass(frozen=True, eq=False)
class Product:
    """The pruned product automaton P = T ⊗ B with its energy V (Ulusoy & Belta 2014)."""

    ts: TransitionSystem
    buchi: Buchi
    initial: tuple[ProductState, ...]  # sorted by (energy, state)
    accepting: frozenset[ProductState]
    holding: frozenset[ProductState]  # the states that accept by holding (module docstring)
    edges: Mapping[ProductState, tuple[tuple[ProductState, int], ...]]  # p -> ((p', weight), ...), sorted
    energies: Mapping[ProductState, int]  # V(p), cell steps

    @property
    def states(self) -> tuple[ProductState, ...]:
        """Every state of the pruned product, sorted."""
        return tuple(sorted(self.edges))

    def successors(self, p: ProductState) -> tuple[ProductState, ...]:
        """The successors of p in the pruned product, sorted."""
        return tuple(q for q, _ in self.edges[p])

    def weight(self, p: ProductState, q: ProductState) -> int:
        """w_P(p, q) in cell steps; raises PlanningError if there is no such transition."""
        for succ, w in self.edges[p]:
            if succ == q:
                return w
        raise PlanningError(f"the product has no transition {p} -> {q}")

    def energy(self, p: ProductState) -> float:
        """V(p) in cell steps: 0 on accepting states, inf for a state not in the pruned product."""
        return self.energies.get(p, math.inf)

    def holds(self, p: ProductState) -> bool:
        """Whether the mission is accepted by holding from p on (only a safety obligation is left)."""
        return p in self.holding

    def initial_state(self) -> ProductState:
        """The initial state of least energy (ties: the smallest state)."""
        return self.initial[0]

    def advance(self, p: ProductState, cell: Cell) -> ProductState:
        """The product state after the vehicle, in state p, enters the request cell `cell`.

        Among the successors of p on that cell, the one of least energy (ties: the smallest Büchi state).
        Raises PlanningError when entering the cell would leave the pruned product (it violates the mission).
        """
        choices = [q for q in self.successors(p) if q[0] == cell]
        if not choices:
            raise PlanningError(f"entering cell {cell} from product state {p} violates the mission")
        return min(choices, key=lambda q: (self.energies[q], q))

    def global_plan(self, start: ProductState | None = None) -> Lasso:
        """The least-cost lasso (prefix cost + cycle cost) from `start` (default: `initial_state()`)."""
        p0 = self.initial_state() if start is None else start
        if p0 not in self.edges:
            raise PlanningError(f"product state {p0} is not in the pruned product")
        to, parent = _dijkstra(self.edges, {p0: 0})
        best: tuple[int, ProductState, list[ProductState], int] | None = None
        for f in sorted(self.accepting):
            if f not in to:
                continue
            # Shortest way back to f: Dijkstra seeded with f's successors at their edge weights.
            back, back_parent = _dijkstra(self.edges, dict(self.edges[f]))
            if f not in back:
                continue
            chain = []
            node = f
            while node in back_parent:
                node = back_parent[node]
                chain.append(node)
            total = to[f] + back[f]
            if best is None or total < best[0]:
                best = (total, f, [f, *reversed(chain)], back[f])
        hold = min(((to[h], h) for h in self.holding if h in to), default=None)
        labels = self.ts.labels
        if hold is not None and (best is None or hold[0] <= best[0]):
            # holding costs no more steps: the run ends in h and reads ∅ for ever
            prefix = self._path(parent, p0, hold[1])
            return Lasso(tuple(prefix), (), hold[0], 0, tuple(labels[p[0]] for p in prefix), (frozenset(),))
        if best is None:
            raise PlanningError(f"no accepting cycle and no holding state is reachable from {p0}")
        _, f, cycle, cycle_cost = best
        prefix = self._path(parent, p0, f)[:-1]
        return Lasso(
            prefix=tuple(prefix),
            cycle=tuple(cycle),
            prefix_cost=to[f],
            cycle_cost=cycle_cost,
            prefix_word=tuple(labels[p[0]] for p in prefix),
            cycle_word=tuple(labels[p[0]] for p in cycle),
        )

    @staticmethod
    def _path(parent: Mapping[ProductState, ProductState], p0: ProductState, end: ProductState) -> list[ProductState]:
        """The states of a shortest path p0 .. end (both included) from a Dijkstra's predecessor map."""
        path = [end]
        while path[-1] != p0:
            path.append(parent[path[-1]])
        return path[::-1]


def build_product(env: Environment, start: Cell, formula: str) -> Product:
    """T ⊗ B for a mission formula, pruned, with its energy; raises EmptyLanguageError if no run of the
    environment satisfies the formula, UnknownPropositionError if it names a proposition no cell carries.
    """
    check_propositions(formula, env.global_requests)
    buchi = translate(formula)
    return product_of(build_transition_system(env, start, buchi.reads), buchi)


def product_of(ts: TransitionSystem, buchi: Buchi) -> Product:
    """Product of a transition system and a Büchi automaton, pruned, with its energy."""
    initial = {(ts.start, q) for q in buchi.successors(buchi.initial, ts.labels[ts.start])}
    graph = nx.DiGraph()
    graph.add_nodes_from(initial)
    frontier = sorted(initial)
    while frontier:
        p = frontier.pop()
        cell, q = p
        for nxt, w in ts.weights[cell].items():
            for q2 in buchi.successors(q, ts.labels[nxt]):
                succ = (nxt, q2)
                if succ not in graph:
                    frontier.append(succ)
                graph.add_edge(p, succ, weight=w)
                graph.add_node(succ)
    # Prune accepting states that lie on no cycle: they can be visited at most once.
    accepting = {p for p in graph if p[1] in buchi.accepting}
    cyclic = set()
    for component in nx.strongly_connected_components(graph):
        if len(component) > 1:
            cyclic |= component
    cyclic |= {p for p in graph if graph.has_edge(p, p)}
    holding = {p for p in graph if p[1] in buchi.holds and p[0] in ts.holds}
    graph.remove_nodes_from(accepting - cyclic - holding)
    accepting &= cyclic
    # Energy: one reverse Dijkstra; seeding every accepting and holding state at 0 is the virtual sink's
    # first step.
    reverse = {p: [(u, graph[u][p]["weight"]) for u in graph.predecessors(p)] for p in graph}
    energies, _ = _dijkstra(reverse, {f: 0 for f in accepting | holding})
    graph.remove_nodes_from([p for p in list(graph) if p not in energies])
    alive_initial = sorted((p for p in initial if p in energies), key=lambda p: (energies[p], p))
    if not alive_initial:
        raise EmptyLanguageError(
            f"mission {buchi.formula!r} has no accepting run from start cell {ts.start} in this environment"
        )
    edges = {p: tuple(sorted((q, graph[p][q]["weight"]) for q in graph.successors(p))) for p in graph}
    return Product(
        ts=ts,
        buchi=buchi,
        initial=tuple(alive_initial),
        accepting=frozenset(accepting),
        holding=frozenset(holding),
        edges=MappingProxyType(edges),
        energies=MappingProxyType(dict(energies)),
    )
