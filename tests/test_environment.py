"""The grid world: validation errors, labels, free cells and the obstacle-aware distances."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from planner_controller.planning.environment import (
    BlockedCellError,
    Box,
    Environment,
    FineRegion,
    FineRegionError,
    LocalRequest,
    OutOfBoundsError,
    OverlappingRequestsError,
    RequestNameError,
    UnreachableRequestError,
    WorldError,
)

# A 5x5x1 room split by a full wall at x = 2.
WALL = Box((2, 0, 0), (2, 4, 0))


@pytest.mark.parametrize(
    ("kwargs", "error", "fragment"),
    [
        (dict(obstacles=[(5, 0, 0)]), OutOfBoundsError, "(5, 0, 0)"),
        (dict(obstacle_boxes=[Box((0, 0, 0), (0, 0, 1))]), OutOfBoundsError, "(0, 0, 1)"),
        (dict(global_requests={"photo": [(0, -1, 0)]}), OutOfBoundsError, "(0, -1, 0)"),
        (dict(obstacles=[(1, 1, 0)], global_requests={"photo": [(1, 1, 0)]}), BlockedCellError, "(1, 1, 0)"),
        (
            dict(
                global_requests={"photo": [(1, 1, 0)]},
                fine_regions=[FineRegion((1, 1, 0), 2, frozenset({(0, 0, 0)}))],
            ),
            BlockedCellError,
            "fine region",
        ),
        (dict(global_requests={"photo": [(1, 1, 0)], "upload": [(1, 1, 0)]}), OverlappingRequestsError, "(1, 1, 0)"),
        (
            dict(global_requests={"photo": [(1, 1, 0)]}, local_requests=[LocalRequest("fire", (1, 1, 0), 0.0)]),
            OverlappingRequestsError,
            "'fire'",
        ),
        (
            dict(local_requests=[LocalRequest("fire", (1, 1, 0), 0.0), LocalRequest("help", (1, 1, 0), 5.0)]),
            OverlappingRequestsError,
            "'help'",
        ),
        (
            dict(obstacle_boxes=[WALL], global_requests={"photo": [(0, 0, 0)], "upload": [(4, 4, 0)]}),
            UnreachableRequestError,
            "(4, 4, 0)",
        ),
        (
            dict(global_requests={"photo": [(0, 0, 0)]}, local_requests=[LocalRequest("photo", (3, 3, 0), 0.0)]),
            RequestNameError,
            "both",
        ),
        (dict(global_requests={"Photo": [(0, 0, 0)]}), RequestNameError, "'Photo'"),
        (dict(global_requests={"true": [(0, 0, 0)]}), RequestNameError, "'true'"),
        (
            dict(obstacles=[(1, 1, 0)], fine_regions=[FineRegion((1, 1, 0), 2, frozenset({(0, 0, 0)}))]),
            FineRegionError,
            "obstacle",
        ),
    ],
)
def test_bad_worlds_raise_one_line_typed_errors(kwargs: dict, error: type[WorldError], fragment: str) -> None:
    with pytest.raises(error) as info:
        Environment((5, 5, 1), **kwargs)
    message = str(info.value)
    assert "\n" not in message
    assert fragment in message


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (((1, 1, 0), 4, frozenset({(0, 0, 0)})), "refinement"),
        (((1, 1, 0), 2, frozenset({(2, 0, 0)})), "(2, 0, 0)"),
        (((1, 1, 0), 3, frozenset()), "no fine obstacle"),
    ],
)
def test_bad_fine_regions(args: tuple, fragment: str) -> None:
    with pytest.raises(FineRegionError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        FineRegion(*args)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        (dict(name="fire", cell=(0, 0, 0), appear_t=5.0, disappear_t=5.0), "disappear_t"),
        (dict(name="fire", cell=(0, 0, 0), appear_t=-1.0), "appear_t"),
        (dict(name="fire", cell=(0, 0, 0), appear_t=0.0, priority=-1), "priority"),
    ],
)
def test_bad_local_requests(kwargs: dict, fragment: str) -> None:
    with pytest.raises(WorldError, match=fragment):
        LocalRequest(**kwargs)


def test_local_request_activity_window() -> None:
    req = LocalRequest("fire", (0, 0, 0), appear_t=2.0, disappear_t=4.0)
    assert [req.active_at(t) for t in (1.9, 2.0, 3.9, 4.0)] == [False, True, True, False]
    stays = LocalRequest("help", (1, 0, 0), appear_t=3.0)
    env = Environment((2, 1, 1), local_requests=[req, stays])
    assert [env.active_local_requests(t) for t in (1.0, 2.5, 3.5, 100.0)] == [(), (req,), (req, stays), (stays,)]


def test_start_must_be_free_and_connected() -> None:
    env = Environment((5, 5, 1), obstacle_boxes=[WALL], global_requests={"photo": [(0, 0, 0)]})
    assert env.check_start((1, 4, 0)) == (1, 4, 0)
    with pytest.raises(UnreachableRequestError, match="start"):
        env.check_start((4, 4, 0))
    with pytest.raises(BlockedCellError):
        env.check_start((2, 2, 0))
    with pytest.raises(OutOfBoundsError):
        env.check_start((0, 0, 7))


def test_labels_free_cells_and_neighbours() -> None:
    env = Environment(
        (4, 4, 2),
        obstacles=[(1, 0, 0)],
        global_requests={"photo": [(0, 0, 0), (3, 3, 1)]},
        local_requests=[LocalRequest("fire", (2, 2, 0), 0.0)],
        fine_regions=[FineRegion((0, 1, 0), 2, frozenset({(0, 0, 0)}))],
    )
    assert env.labels((3, 3, 1)) == frozenset({"photo"})
    assert env.labels((2, 2, 0)) == frozenset()  # the Büchi automaton reads global requests only
    assert env.global_request_cells() == {(0, 0, 0), (3, 3, 1)}
    assert env.request_cells() == {(0, 0, 0), (3, 3, 1), (2, 2, 0)}
    assert not env.is_free((1, 0, 0)) and not env.is_free((0, 1, 0)) and not env.is_free((4, 0, 0))
    assert env.is_obstacle((1, 0, 0)) and not env.is_obstacle((0, 1, 0)) and not env.is_obstacle((0, 0, 0))
    assert env.neighbours((0, 0, 0)) == [(0, 0, 1)]  # (1,0,0) obstacle, (0,1,0) fine region


def _bfs_lengths(free: np.ndarray, source: tuple[int, int, int]) -> dict:
    dist = {source: 0}
    queue = deque([source])
    while queue:
        c = queue.popleft()
        for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            n = (c[0] + d[0], c[1] + d[1], c[2] + d[2])
            if all(0 <= x < s for x, s in zip(n, free.shape, strict=True)) and free[n] and n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    return dist


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_distance_field_matches_breadth_first_search(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (9, 8, 3)
    blocked = rng.random(shape) < 0.25
    blocked[0, 0, 0] = False
    env = Environment(shape, obstacles=[tuple(int(x) for x in c) for c in np.argwhere(blocked)])
    field = env.distance_field((0, 0, 0))
    expected = _bfs_lengths(~blocked, (0, 0, 0))
    for cell in np.ndindex(shape):
        assert field[cell] == expected.get(cell, np.inf)
    reached = [c for c in expected if c != (0, 0, 0)]
    far = max(reached, key=lambda c: (expected[c], c))
    assert env.shortest_path_length((0, 0, 0), far) == expected[far]
    path = env.shortest_path((0, 0, 0), far)
    assert path is not None and all(env.is_free(c) for c in path)


def test_distance_field_does_not_pass_through_sinks() -> None:
    # Corridor 5x2: the straight way from (0,0) to (4,0) passes the request at (2,0).
    env = Environment((5, 2, 1), global_requests={"a": [(0, 0, 0)], "b": [(2, 0, 0)], "c": [(4, 0, 0)]})
    sinks = env.global_request_cells()
    assert env.distance_field((0, 0, 0))[4, 0, 0] == 4
    assert env.distance_field((0, 0, 0), sinks)[4, 0, 0] == 6  # around b, through y = 1
    assert env.distance_field((0, 0, 0), sinks)[2, 0, 0] == 2  # a sink is still reached
    assert env.distance_field((2, 0, 0), sinks)[4, 0, 0] == 2  # and a sink source expands


@pytest.mark.parametrize(
    ("obstacles", "traversable"),
    [
        (frozenset({(0, 0, 0)}), True),
        # refinement 3, only the centre fine cell free: it touches no face of the coarse cell.
        (frozenset(c for c in np.ndindex(3, 3, 3) if c != (1, 1, 1)), False),
        # refinement 3, a straight fine corridor along x through the centre.
        (frozenset(c for c in np.ndindex(3, 3, 3) if c[1:] != (1, 1)), True),
    ],
)
def test_fine_region_traversability(obstacles: frozenset, traversable: bool) -> None:
    refinement = 3 if len(obstacles) > 1 else 2
    region = FineRegion((1, 0, 0), refinement, obstacles)
    assert region.is_traversable() is traversable
    # The region is the only way between the two requests: they are connected exactly when it is traversable.
    world = dict(shape=(3, 1, 1), global_requests={"a": [(0, 0, 0)], "b": [(2, 0, 0)]}, fine_regions=[region])
    if traversable:
        assert Environment(**world).distance_field((0, 0, 0))[2, 0, 0] == 2
    else:
        with pytest.raises(UnreachableRequestError):
            Environment(**world)


def test_obstacle_cells_are_the_cells_and_boxes_but_not_the_fine_regions():
    region = FineRegion((0, 0, 1), 2, frozenset({(1, 0, 1)}))
    env = Environment((3, 3, 3), obstacles=frozenset({(2, 2, 2)}), obstacle_boxes=(Box((0, 0, 0), (1, 0, 0)),),
                      fine_regions=(region,))
    assert env.obstacle_cells() == [(0, 0, 0), (1, 0, 0), (2, 2, 2)]
    assert region.obstacle_cells() == [(1, 0, 3)]  # coarse (0, 0, 1) * 2 + local (1, 0, 1)
