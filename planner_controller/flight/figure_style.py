"""How a run's figures are written: format and resolution (`--figure-format`, `--dpi`, `--gif`).

Apart from plots.py so that the command line can offer the choices without importing matplotlib.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FORMATS = ("png", "svg", "pdf")
DEFAULT_DPI = 110


@dataclass(frozen=True)
class FigureStyle:
    """How a run's figures are written."""

    format: str = "png"  # file format: png, svg or pdf
    dpi: int = DEFAULT_DPI  # dots per inch of raster output (and of raster parts in svg and pdf)
    gif: bool = False  # also write trajectory.gif, the flight seen from above

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise ValueError(f"figure format: expected one of {', '.join(FORMATS)}, found {self.format!r}")
        if isinstance(self.dpi, bool) or not isinstance(self.dpi, int) or not 10 <= self.dpi <= 1200:
            raise ValueError(f"dpi: expected an integer in [10, 1200], found {self.dpi!r}")

    def file(self, folder: Path, stem: str) -> Path:
        return folder / f"{stem}.{self.format}"


def file_figure(**kwargs: Any) -> Figure:
    """A matplotlib Figure (its keyword arguments: figsize, ...) for writing to files, outside pyplot: drawing
    it chooses no backend and changes no global state, and it is freed with its last reference (nothing to
    close). matplotlib is imported here, at the first figure: a run that draws none never pays for it."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def tight(fig: Figure) -> None:
    """`fig.tight_layout()`, once. matplotlib leaves a placeholder layout engine on the figure after it, and
    savefig draws a figure that has any engine twice (once to lay it out, once to print it); without one it
    draws once, and writes the same bytes."""
    fig.tight_layout()
    fig.set_layout_engine(None)
