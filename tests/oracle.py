"""An oracle for missions on a grid, written from the team's semantics alone, never from the planner's code.

Semantics (fixed by the team for issue 10). The vehicle moves between face-adjacent free cells (6 neighbours)
or holds. The word it reads is the sequence of the labels of the global request cells it *enters*: entering
the cell of request p reads the letter {p}; moving through unlabelled cells, and holding, read nothing. If
from some point on no request cell is entered (the vehicle holds, or wanders in unlabelled cells), the word
goes on with the empty letter ∅ for ever. The start is not a request cell (the oracle refuses one), so it reads
nothing. A mission is feasible iff some path of the vehicle gives a word that the formula's Büchi automaton
accepts. The scenario loader adds one rule of its own, which the oracle applies too (README, "Scenarios"):
every request cell, global or local, must be reachable from the start; a scenario that breaks it is refused.

Decision. B = spot.translate(f, 'Buchi', 'state-based'); its edge labels are BDDs over aut.ap(), evaluated
on the full minterm of a letter (MATH.md, "Planning"). The product G x B has a node (c, q) per free cell c
and state q of B, and an edge (c, q) -> (c', q') for every face neighbour c' of c, with q' = q if c' is
unlabelled and q' a successor of q on L(c') otherwise (a *letter edge*). The mission is feasible iff from
(start, q0) one can reach

- a node (c, q) with q in Q_∅, the states from which B accepts ∅^ω (an ∅-path from q to an accepting state
  that lies on an ∅-cycle): the word read so far, then holding for ever; or
- a strongly connected component of G x B that holds a node with q accepting and a letter edge: going round
  it reads a letter infinitely often and passes the accepting state each time round (the last letter edge
  before the accepting node lands in its state, since only letter edges change q).

Every infinite word the vehicle can read falls into one of the two cases (finitely many letters: the first;
infinitely many: the run ends in an SCC it goes round through an accepting node and a letter edge), so
"neither" proves the mission infeasible.

Lengths, in cells moved (holding is free, so these are breadth-first distances):

- stay length: the shortest path from the start to a node (c, q) with q in Q_∅. Any flight that completes by
  holding has read a word w with w ∅^ω accepted; the run of B on it is in some q in Q_∅ after w, at the cell
  where the flight stops, so the flight moved at least this far.
- cycle length (cycles = k): the shortest path that enters accepting states of B on k + 1 letter edges: the
  end of the prefix of a lasso, then the end of each of its k cycles (Ulusoy and Belta's prefix + cycles,
  counted on this automaton). A flight that completes k cycles of an accepting lasso has read at least these
  k + 1 accepting visits, so it moved at least this far.
- optimal = min(stay length, cycle length): a lower bound of what any flight that completes the mission by
  either rule must fly. With waypoints (the local requests a flight serves, in the order it serves them) the
  same searches also require entering the waypoints in that order; the result is again a lower bound of any
  flight that serves them in that order.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import spot
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from spot import buddy

Cell = tuple[int, int, int]
INF = math.inf
NEIGHBOURS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


@dataclass(frozen=True)
class Grid:
    """A world as the oracle sees it: free cells, global request labels, the start, other request cells."""

    shape: Cell  # cells along x, y, z
    blocked: frozenset[Cell]  # obstacle cells
    labels: Mapping[Cell, str]  # global request cell -> request name
    start: Cell
    local_cells: frozenset[Cell] = field(default_factory=frozenset)  # local request cells (no global label)

    def free(self, c: Cell) -> bool:
        x, y, z = c
        nx, ny, nz = self.shape
        return 0 <= x < nx and 0 <= y < ny and 0 <= z < nz and c not in self.blocked

    def neighbours(self, c: Cell) -> list[Cell]:
        x, y, z = c
        return [n for n in ((x + 1, y, z), (x - 1, y, z), (x, y + 1, z), (x, y - 1, z), (x, y, z + 1), (x, y, z - 1))
                if self.free(n)]


def distances(grid: Grid, source: Cell) -> dict[Cell, int]:
    """Breadth-first distance (cells moved) from `source` to every free cell it reaches."""
    dist = {source: 0}
    queue = deque([source])
    while queue:
        c = queue.popleft()
        for n in grid.neighbours(c):
            if n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    return dist


class Automaton:
    """Spot's state-based Büchi automaton of a formula, with its edges evaluated on single-request letters."""

    def __init__(self, formula: str, names: Iterable[str]):
        self.formula = formula
        self.aut = spot.translate(formula, "Buchi", "state-based")
        aut = self.aut
        bdict = aut.get_dict()
        self.aps = [str(ap) for ap in aut.ap()]
        self.n = aut.num_states()
        self.init = aut.get_init_state_number()
        self.accepting = [aut.state_is_accepting(q) for q in range(self.n)]

        def minterm(true: str | None):
            m = buddy.bddtrue
            for ap in self.aps:
                var = bdict.varnum(spot.formula.ap(ap))
                m &= buddy.bdd_ithvar(var) if ap == true else buddy.bdd_nithvar(var)
            return m

        def successors(m) -> list[tuple[int, ...]]:
            return [tuple(e.dst for e in aut.out(q) if (e.cond & m) != buddy.bddfalse) for q in range(self.n)]

        self.empty = successors(minterm(None))  # q -> successors on the empty letter
        self.on = {name: successors(minterm(name)) for name in names}  # name -> q -> successors on {name}
        self.stays = self._accepts_empty_forever()

    def _accepts_empty_forever(self) -> list[bool]:
        """Q_∅: from q, an ∅-path to an accepting state on an ∅-cycle."""
        def reach(q: int) -> set[int]:  # states reachable from q by one or more ∅-edges
            seen: set[int] = set()
            stack = list(self.empty[q])
            while stack:
                s = stack.pop()
                if s not in seen:
                    seen.add(s)
                    stack.extend(self.empty[s])
            return seen

        after = [reach(q) for q in range(self.n)]
        looping = {q for q in range(self.n) if self.accepting[q] and q in after[q]}
        return [bool(({q} | after[q]) & looping) for q in range(self.n)]


@dataclass(frozen=True)
class Verdict:
    feasible: bool
    reason: str  # why infeasible, or which kind of run satisfies it
    stay_length: float  # cells; INF when no finite path then holding satisfies the formula
    cycle_length: float  # cells; INF when no path makes cycles + 1 accepting visits
    cycles: int

    @property
    def optimal(self) -> float:
        return min(self.stay_length, self.cycle_length)

    @property
    def completes_by_staying(self) -> bool:
        return self.stay_length <= self.cycle_length


class Product:
    """G x B with nodes numbered cell_index * |Q| + q."""

    def __init__(self, grid: Grid, automaton: Automaton):
        if grid.start in grid.labels:
            raise ValueError(f"start {grid.start} is a request cell: the oracle's semantics read nothing there")
        self.grid = grid
        self.b = automaton
        nx, ny, nz = grid.shape
        self.cells = [(i, j, k) for i in range(nx) for j in range(ny) for k in range(nz) if grid.free((i, j, k))]
        self.index = {c: n for n, c in enumerate(self.cells)}
        self.adj = [[self.index[m] for m in grid.neighbours(c)] for c in self.cells]
        self.letter = [grid.labels.get(c) for c in self.cells]

    def moves(self, cell: int, q: int) -> Iterable[tuple[int, int, bool]]:
        """(next cell, next state, whether a letter was read) for every move out of (cell, q)."""
        for m in self.adj[cell]:
            name = self.letter[m]
            if name is None:
                yield m, q, False
            else:
                for q2 in self.b.on[name][q]:
                    yield m, q2, True

    def bfs(self, goal, step) -> float:
        """Shortest number of moves from (start, q0, tag0) to a state meeting `goal`; `step(tag, cell, q, letter)`
        gives the tag after a move (the tag carries the searches' extra counters)."""
        init = (self.index[self.grid.start], self.b.init, step(None, None, None, None))
        if goal(*init):
            return 0
        dist = {init: 0}
        queue = deque([init])
        while queue:
            node = queue.popleft()
            cell, q, tag = node
            d = dist[node] + 1
            for m, q2, read in self.moves(cell, q):
                nxt = (m, q2, step(tag, m, q2, read))
                if nxt not in dist:
                    if goal(*nxt):
                        return d
                    dist[nxt] = d
                    queue.append(nxt)
        return INF

    def lasso_exists(self) -> bool:
        """A reachable SCC with an accepting node and a letter edge inside it."""
        nq = self.b.n
        rows, cols, letter_edges = [], [], []
        for c in range(len(self.cells)):
            for q in range(nq):
                for m, q2, read in self.moves(c, q):
                    u, v = c * nq + q, m * nq + q2
                    rows.append(u)
                    cols.append(v)
                    if read:
                        letter_edges.append((u, v))
        size = len(self.cells) * nq
        graph = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(size, size))
        _, scc = connected_components(graph, directed=True, connection="strong")
        reachable = self.reachable()
        reading = {scc[u] for u, v in letter_edges if scc[u] == scc[v]}
        return any(scc[u] in reading and self.b.accepting[u % nq] for u in reachable)

    def reachable(self) -> set[int]:
        nq = self.b.n
        start = self.index[self.grid.start] * nq + self.b.init
        seen = {start}
        stack = [start]
        while stack:
            u = stack.pop()
            for m, q2, _ in self.moves(u // nq, u % nq):
                v = m * nq + q2
                if v not in seen:
                    seen.add(v)
                    stack.append(v)
        return seen


def decide(grid: Grid, formula: str, cycles: int = 1, waypoints: Sequence[Cell] = ()) -> Verdict:
    """Feasible or not, and the lower bounds of the flown path (module docstring).

    waypoints: cells a flight must enter in this order (the local requests it served), for the lengths only.
    """
    reach = distances(grid, grid.start)
    for c in sorted(set(grid.labels) | set(grid.local_cells)):
        if c not in reach:
            return Verdict(False, f"request cell {list(c)} is not reachable from the start", INF, INF, cycles)
    product = Product(grid, Automaton(formula, set(grid.labels.values())))
    b = product.b
    wp = [product.index[c] for c in waypoints]

    def advance(i: int, cell: int) -> int:
        return i + 1 if i < len(wp) and wp[i] == cell else i

    def stay_step(tag, cell, q, read):
        return 0 if tag is None else advance(tag, cell)

    def cycle_step(tag, cell, q, read):
        if tag is None:
            return (0, 0)
        hits, i = tag
        return (min(hits + (read and b.accepting[q]), cycles + 1), advance(i, cell))

    stay = product.bfs(lambda cell, q, i: b.stays[q] and i == len(wp), stay_step)
    cycle = product.bfs(lambda cell, q, tag: tag == (cycles + 1, len(wp)), cycle_step)
    if stay < INF:
        return Verdict(True, "a finite path, then holding", stay, cycle, cycles)
    if product.lasso_exists():
        return Verdict(True, "an accepting cycle that reads requests", stay, cycle, cycles)
    return Verdict(False, "no path of the vehicle reads a word the formula accepts", stay, cycle, cycles)


def spot_letter(aps: Sequence[str], name: str | None) -> str:
    """A letter as a Spot word's Boolean formula: {name} (or ∅) as a full minterm over the formula's APs."""
    parts = [ap if ap == name else f"!{ap}" for ap in aps]
    return " & ".join(parts) or "1"


def satisfies(formula: str, prefix: Sequence[str], cycle: Sequence[str | None] = (None,)) -> bool:
    """Whether the lasso word prefix . cycle^ω satisfies the formula (letters are request names, None = ∅),
    by Spot alone: the automaton of !f does not intersect the word (MATH.md, "Planning")."""
    f = spot.formula(formula)
    neg = spot.translate(spot.formula.Not(f))
    aps = sorted(str(ap) for ap in spot.atomic_prop_collect(f))
    loop = "; ".join(spot_letter(aps, p) for p in cycle)
    text = "; ".join([spot_letter(aps, p) for p in prefix] + [f"cycle{{{loop}}}"])
    word = spot.parse_word(text, neg.get_dict())
    return not neg.intersects(word.as_automaton())


def accepting_visits(formula: str, names: Iterable[str], word: Sequence[str]) -> tuple[int, int | None]:
    """On a finite word: the most accepting visits (letters that enter an accepting state) of a run of B that
    ends in the state its first accepting visit entered, and the index of that first visit; (0, None) if none.

    A flight that completes cycles of a lasso ends back in the accepting state its prefix reached, so this
    counts the prefix's end and the cycles it flew."""
    b = Automaton(formula, set(names) | set(word))
    # runs as (state, visits, first visit index, state after the first visit)
    runs = {(b.init, 0, None, None)}
    for t, name in enumerate(word):
        nxt = set()
        for q, visits, first, q_first in runs:
            for q2 in b.on[name][q]:
                if b.accepting[q2]:
                    nxt.add((q2, visits + 1, t if first is None else first, q2 if first is None else q_first))
                else:
                    nxt.add((q2, visits, first, q_first))
        runs = nxt
    closed = [(visits, first) for q, visits, first, q_first in runs if first is not None and q == q_first]
    return max(closed, default=(0, None))
