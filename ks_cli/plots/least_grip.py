"""The figure of a least-grip ladder (`ks_cli.studies.least_grip`; matplotlib, Agg backend).

One column per setting (task, condition, level). Top: the success rate with its 95 % Wilson band
against the band regulator's constant grip target (N), the other touch arms (the slip-aware one) as
horizontal bands, and the ladder's hindsight oracle (a constant target chosen per trial) as a dashed
line. Bottom: each cell's efficiency against the least grip that held the same trial (its held
trials), and the monitors' point-contact efficiency (the cell's ``force_efficiency``), against the target, the other arms as horizontal lines, with
Romano's "just enough" 1.5 for reference.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ks_cli.plots import pyplot, save_figure
from ks_cli.plots.study import SLIP_COLOUR, arm_label

LADDER_COLOUR = "tab:blue"


def plot_ladder(path: str | Path, columns: Sequence[tuple[str, Sequence[dict[str, Any]], Sequence[dict[str, Any]]]],
                title: str = "") -> Path:
    """Write the ladder's figure (module docstring); ``columns``: per setting ``(label, the ladder's
    cells with ascending targets, the setting's other touch cells)``, cell summaries with the ladder's
    fields."""
    plt = pyplot()
    fig, axes = plt.subplots(2, len(columns), figsize=(3.8 * len(columns) + 0.6, 6.4), squeeze=False)
    for j, (label, rungs, others) in enumerate(columns):
        top, bottom = axes[0, j], axes[1, j]
        x = [c["band_n"][0] for c in rungs]
        top.fill_between(x, [c["wilson"][0] for c in rungs], [c["wilson"][1] for c in rungs], color=LADDER_COLOUR,
                         alpha=0.15, lw=0)
        top.plot(x, [c["successes"] / c["n"] for c in rungs], "o-", color=LADDER_COLOUR, ms=4,
                 label="band regulator at a constant target")
        held, seeds = rungs[0]["least_grip_oracle"]
        top.axhline(held / seeds, color="black", lw=1.0, ls="--", label="oracle (hindsight): least target per trial")
        eff = [c.get("least_grip_efficiency") for c in rungs]
        mon = [c.get("force_efficiency") for c in rungs]
        bottom.plot([a for a, e in zip(x, eff) if e is not None], [e for e in eff if e is not None], "o-",
                    color=LADDER_COLOUR, ms=4, label="against the least holding grip")
        bottom.plot([a for a, e in zip(x, mon) if e is not None], [e for e in mon if e is not None], "s:",
                    color=LADDER_COLOUR, ms=3, alpha=0.6, label="the monitors' point-contact efficiency")
        for c in others:
            name = "slip-aware arm" if c.get("regulation") == "slip" else arm_label(c).split(" (")[0]
            top.axhspan(c["wilson"][0], c["wilson"][1], color=SLIP_COLOUR, alpha=0.12, lw=0)
            top.axhline(c["successes"] / c["n"], color=SLIP_COLOUR, lw=1.0, label=name)
            if c.get("least_grip_efficiency") is not None:
                bottom.axhline(c["least_grip_efficiency"], color=SLIP_COLOUR, lw=1.0, label=f"{name}, against the least")
            if c.get("force_efficiency") is not None:
                bottom.axhline(c["force_efficiency"], color=SLIP_COLOUR, lw=1.0, ls=":", alpha=0.6,
                               label=f"{name}, the monitors'")
        bottom.axhline(1.5, color="gray", lw=0.8, ls="--", label='1.5 ("just enough")')
        top.set_title(label, fontsize=9)
        top.set_ylim(-0.03, 1.03)
        top.set_ylabel("success rate (Wilson 95 %)")
        top.legend(fontsize=6, loc="lower right")
        bottom.set_xlabel("constant grip target (N)")
        bottom.set_ylabel("force efficiency")
        bottom.set_ylim(bottom=0.0)
        bottom.legend(fontsize=6, loc="upper left")
    if title:
        fig.suptitle("\n".join(textwrap.wrap(title, int(14 * fig.get_figwidth()))), fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


__all__ = ["plot_ladder"]
