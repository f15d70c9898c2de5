"""Figures (matplotlib, Agg backend), one module per stage; the shared set-up and saving live here."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG to ``path`` and close it; returns the path."""
    p = Path(path)
    fig.savefig(p, dpi=dpi)
    pyplot().close(fig)
    return p
