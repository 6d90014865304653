"""Summaries of timing samples, shared by the planner (its replan latency) and the run's metrics.json.

Pure numpy and nothing of the package, so every layer may import it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def percentile_ms(samples_s: Iterable[float], q: float) -> float | None:
    """The q-th percentile of durations given in seconds, in milliseconds (None without samples)."""
    values = np.fromiter(samples_s, dtype=float)
    return float(np.percentile(values, q) * 1000.0) if len(values) else None
