"""The figure of a study: success against severity with Wilson bands, touch beside the fixed grip,
and the failures by kind (matplotlib, Agg backend).

One column per (task, condition). Top row, the success rate with its 95 % Wilson interval:

* a condition with severity levels: against the level, one line per arm setting (touch; the fixed
  grip at each squeeze) with its band;
* a condition without levels and several fixed squeezes (a sweep): the fixed grip against the
  squeeze (mm), touch as a horizontal band (its interval) across;
* otherwise (one squeeze, e.g. the trial report): one point per arm setting with its interval.

Bottom row: the failed trials of each cell, stacked by failure kind.

A study whose fixed grip was calibrated over several squeezes (``squeeze = "best"``) gets two rows
above those: its **hardness curve**, the calibration cells' success against the squeeze (mm), one
line per severity level with its Wilson band, and their failures by kind (a benchmark shows that it
is hard when every squeeze fails somewhere).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.plots import pyplot, save_figure

ARM_COLOURS = {"touch": "tab:blue", "fixed": "tab:orange"}
#: The slip-aware regulator's touch arm, apart from the band's.
SLIP_COLOUR = "tab:green"
#: Failure kinds in colours apart from the arms'.
KIND_COLOURS = ("tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan", "tab:green",
                "black")


def arm_label(cell: dict[str, Any]) -> str:
    """``touch 0.3-0.6 N`` or ``fixed 16 mm``: an arm with its setting."""
    if cell["arm"] == "fixed":
        return f"fixed {cell['squeeze_mm']:g} mm"
    lo, hi = cell["band_n"]
    if cell.get("regulation") == "slip":   # the slip-aware regulator has no band: its floor and prior count
        return f"touch slip (prior {cell['force_limit_n']:g} N)"
    reg = "band " if cell.get("regulation") == "band" else ""
    return f"touch {reg}{lo:g}-{hi:g} N (prior {cell['force_limit_n']:g} N)"


def _colour(cell: dict[str, Any]) -> str:
    """An arm's colour: the fixed grip, touch with the band, touch with the slip-aware regulator."""
    return SLIP_COLOUR if cell["arm"] == "touch" and cell.get("regulation") == "slip" else ARM_COLOURS[cell["arm"]]


def _rate(c: dict[str, Any]) -> tuple[float, float, float]:
    p = c["successes"] / c["n"] if c["n"] else 0.0
    return p, p - c["wilson"][0], c["wilson"][1] - p


def _panel_success(ax: Any, cells: list[dict[str, Any]]) -> None:
    levels = sorted({c["severity"] for c in cells if c["severity"] is not None})
    fixed = [c for c in cells if c["arm"] == "fixed"]
    if len(levels) > 1:   # success against severity (one level: the arms side by side, below)
        for label in dict.fromkeys(arm_label(c) for c in cells):
            cs = sorted((c for c in cells if arm_label(c) == label), key=lambda c: c["severity"])
            x = np.array([c["severity"] for c in cs])
            p = np.array([_rate(c)[0] for c in cs])
            ax.fill_between(x, [c["wilson"][0] for c in cs], [c["wilson"][1] for c in cs],
                            color=_colour(cs[0]), alpha=0.15, lw=0)
            ax.plot(x, p, "o-", color=_colour(cs[0]), lw=1.2, ms=4, label=label,
                    alpha=1.0 if cs[0]["arm"] == "touch" else 0.8)
        ax.set_xlabel("severity level")
    elif not levels and len({c["squeeze_mm"] for c in fixed}) > 1:
        fs = sorted(fixed, key=lambda c: c["squeeze_mm"])
        x = np.array([c["squeeze_mm"] for c in fs])
        ax.fill_between(x, [c["wilson"][0] for c in fs], [c["wilson"][1] for c in fs], color=ARM_COLOURS["fixed"],
                        alpha=0.15, lw=0)
        ax.plot(x, [_rate(c)[0] for c in fs], "o-", color=ARM_COLOURS["fixed"], ms=4, label="fixed grip")
        for c in cells:
            if c["arm"] == "touch":
                ax.axhspan(c["wilson"][0], c["wilson"][1], color=_colour(c), alpha=0.12, lw=0)
                ax.axhline(_rate(c)[0], color=_colour(c), lw=1.0, label=arm_label(c))
        ax.set_xlabel("fixed squeeze (mm)")
    else:
        for i, c in enumerate(cells):
            p, lo, hi = _rate(c)
            ax.errorbar([i], [p], yerr=[[lo], [hi]], fmt="o", color=_colour(c), capsize=4,
                        label=arm_label(c))
        ax.set_xticks(range(len(cells)), [arm_label(c).split(" (")[0] for c in cells], fontsize=7)
        ax.set_xlim(-0.7, len(cells) - 0.3)
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("success rate (Wilson 95 %)")
    ax.legend(fontsize=6, loc="lower left")


def _panel_failures(ax: Any, cells: list[dict[str, Any]], kinds: list[str]) -> None:
    colours = KIND_COLOURS
    x = np.arange(len(cells))
    bottom = np.zeros(len(cells))
    for j, kind in enumerate(kinds):
        h = np.array([c["failures"].get(kind, 0) for c in cells], dtype=float)
        if h.any():
            ax.bar(x, h, bottom=bottom, color=colours[j % len(colours)], label=kind, width=0.7)
            bottom += h
    names = [arm_label(c).split(" (")[0] + ("" if c["severity"] is None else f"\n{c['severity']:g}") for c in cells]
    ax.set_xticks(x, names, fontsize=6, rotation=60 if len(cells) > 4 else 0)
    ax.set_xlim(-0.7, len(cells) - 0.3)
    ax.set_ylabel("failed trials")
    if bottom.any():
        ax.legend(fontsize=6, loc="upper left")
    else:
        ax.text(0.5, 0.5, "no failures", transform=ax.transAxes, ha="center", va="center", fontsize=8)


def _panel_hardness(ax: Any, cells: list[dict[str, Any]]) -> None:
    """The calibration sweep: success against the fixed squeeze, one line per severity level."""
    levels = list(dict.fromkeys(c["severity"] for c in cells))
    for i, lev in enumerate(levels):
        cs = sorted((c for c in cells if c["severity"] == lev), key=lambda c: c["squeeze_mm"])
        x = np.array([c["squeeze_mm"] for c in cs])
        colour = KIND_COLOURS[(i + 5) % len(KIND_COLOURS)] if len(levels) > 1 else ARM_COLOURS["fixed"]
        ax.fill_between(x, [c["wilson"][0] for c in cs], [c["wilson"][1] for c in cs], color=colour, alpha=0.15, lw=0)
        ax.plot(x, [_rate(c)[0] for c in cs], "o-", color=colour, ms=4,
                label="fixed grip" + ("" if lev is None else f", level {lev:g}"))
    ax.axhline(0.8, color="gray", lw=0.8, ls=":", label="80 % (hard below it)")
    ax.set_xlabel("fixed squeeze (mm), calibration seeds")
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("success rate (Wilson 95 %)")
    ax.legend(fontsize=6, loc="upper right")


def _sweeps(cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The calibration cells of a fixed-grip sweep (several squeezes), or none."""
    cal = [c for c in cells if c["split"] == "calibration" and c["arm"] == "fixed"]
    return cal if len({c["squeeze_mm"] for c in cal}) > 1 and any(c["split"] == "report" for c in cells) else []


def plot_study(path: str | Path, cells: Sequence[dict[str, Any]], title: str = "") -> Path:
    """Write the study's figure (module docstring) from its cell summaries (``ks study --json``'s
    ``cells``): the report cells, or a calibration study's cells when it has no report cells, and
    the hardness curve of a calibrated fixed grip."""
    plt = pyplot()
    shown = [c for c in cells if c["split"] == "report"] or list(cells)
    sweeps = _sweeps(cells)
    panels = list(dict.fromkeys((c["task"], c["condition"]) for c in shown))
    kinds = sorted({k for c in [*shown, *sweeps] for k in c["failures"]})
    rows = 4 if sweeps else 2
    fig, axes = plt.subplots(rows, len(panels), figsize=(3.6 * len(panels) + 0.8, 3.1 * rows), squeeze=False)
    for j, (task, cond) in enumerate(panels):
        r = 0
        if sweeps:
            hs = [c for c in sweeps if (c["task"], c["condition"]) == (task, cond)]
            _panel_hardness(axes[0, j], hs)
            axes[0, j].set_title(f"{task}: {cond}, hardness of the fixed grip", fontsize=9)
            _panel_failures(axes[1, j], sorted(hs, key=lambda c: (c["severity"] or 0, c["squeeze_mm"])), kinds)
            r = 2
        cs = [c for c in shown if (c["task"], c["condition"]) == (task, cond)]
        _panel_success(axes[r, j], cs)
        axes[r, j].set_title(f"{task}: {cond}" + (", report seeds" if sweeps else ""), fontsize=9)
        _panel_failures(axes[r + 1, j], cs, kinds)
    if title:   # wrapped to the figure's width (about 14 characters per inch at this size)
        fig.suptitle("\n".join(textwrap.wrap(title, int(14 * fig.get_figwidth()))), fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


__all__ = ["arm_label", "plot_study"]
