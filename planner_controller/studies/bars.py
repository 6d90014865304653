"""The progress bar of the long commands (`sweep`, `experiments`, `tune`): tqdm, with its total fixed when
the bar starts, the rate and an ETA."""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm

REFRESH_S = 0.2  # s, the shortest time between two redraws (the last state is always drawn)


def bar(total: int, unit: str, desc: str, stream: TextIO | None = None, initial: int = 0) -> tqdm:
    """A bar of `total` `unit`s on `stream` (stderr), `initial` of them already done (a resumed sweep)."""
    return tqdm(total=total, initial=initial, unit=unit, desc=desc, file=stream if stream is not None else sys.stderr,
                dynamic_ncols=True, mininterval=REFRESH_S, smoothing=0.1)
