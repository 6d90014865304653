"""The local regular expression over request names: its state and the requests it enables."""

from __future__ import annotations

import pytest

from planner_controller.planning.local_spec import LocalSpec, LocalSpecError

NAMES = ("extinguish", "assist", "pickup", "dropoff")


def test_thesis_formula_9_enables_both_requests_forever() -> None:
    spec = LocalSpec.compile("(extinguish|assist)*", NAMES)
    for name in ("assist", "extinguish", "extinguish", "assist"):
        assert spec.enabled() == {"extinguish", "assist"} and spec.accepting
        spec = spec.advance(name)


def test_sequence_alternates_and_tracks_acceptance() -> None:
    spec = LocalSpec.compile("(pickup dropoff)*", NAMES)
    assert spec.enabled() == {"pickup"} and spec.accepting
    loaded = spec.advance("pickup")
    assert loaded.enabled() == {"dropoff"} and not loaded.accepting
    assert loaded.advance("dropoff").enabled() == {"pickup"}
    assert spec.enabled() == {"pickup"}  # immutable: advancing returns a new state
    with pytest.raises(LocalSpecError, match="not enabled"):
        loaded.advance("pickup")


def test_dead_ends_are_not_enabled() -> None:
    # After assist, only the branch "assist dropoff" can still complete; "assist pickup" is a dead end.
    spec = LocalSpec.compile("assist dropoff | extinguish pickup+", NAMES)
    assert spec.enabled() == {"assist", "extinguish"}
    assert spec.advance("assist").enabled() == {"dropoff"}
    done = spec.advance("extinguish").advance("pickup")
    assert done.accepting and done.enabled() == {"pickup"}
    finished = spec.advance("assist").advance("dropoff")
    assert finished.accepting and finished.enabled() == frozenset()


@pytest.mark.parametrize(
    ("expression", "fragment"),
    [
        ("(extinguish|fire)*", "'fire' is not a local request"),
        ("extinguish - assist", "column 12: unexpected character"),
        ("extinguish & assist", "accepts no sequence"),
        ("(extinguish|assist", "parethesis"),  # automata-lib's own spelling
        ("assist |", "UnionToken"),
        ("   ", "expected a regular expression"),
    ],
)
def test_bad_expressions(expression: str, fragment: str) -> None:
    with pytest.raises(LocalSpecError) as info:
        LocalSpec.compile(expression, NAMES)
    message = str(info.value)
    assert fragment in message and "\n" not in message
    assert "\u0100" not in message  # the library's internal symbols never leak into a message
