"""The least constant grip that held each trial: a hindsight ladder of replays (docs/studies.md,
"The least-grip ladder").

A study whose touch arm runs the band regulator (``regulation = "band"``) at two or more point bands
(``band_n = [[c, c], ...]``: a constant grip target ``c``, N) runs every seed of a setting (task,
condition, severity, split) once per target: a ladder (one per break-limit prior). Afterwards, per
seed, the least target that held the object (the trial succeeded) is the least constant grip that
would have held it, and that trial's mean grip (``grip_force_mean``) is the seed's *least holding grip*. Every cell measured against a
ladder (the setting's touch cells of the same prior, and its fixed-grip cells when the setting has one
ladder) then gets

* ``least_grip_efficiency``: the mean over the cell's successful trials whose seed some rung held of
  the trial's mean grip over the seed's least holding grip (issue 22's force efficiency measured against
  what held, where the cells' ``force_efficiency`` uses the monitors' point-contact bound,
  docs/simulation.md "Force efficiency"); null when no trial qualifies;
* ``least_grip_n``: the number of trials in that mean;
* ``least_grip_oracle``: ``[held, seeds]``, the seeds that some rung held, of the setting's seeds: the
  ceiling of a constant grip chosen per trial in hindsight (an oracle, labelled as one).

The ladder's step rounds the least grip up (the least target that held lies between the held rung and
the one below), so the efficiencies are low by at most the ratio of neighbouring rungs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

Setting = tuple[Any, ...]


def setting_of(cell: dict[str, Any]) -> Setting:
    """The trials a ladder replays: same task, condition, severity and seed split."""
    return cell["task"], cell["condition"], cell["severity"], cell["split"]


def ladder_of(cell: dict[str, Any]) -> Setting:
    """A ladder's identity: its setting and the band regulator's break-limit prior (N), which sets the
    back-off above the target; a touch cell belongs to the ladder of its setting and prior."""
    return (*setting_of(cell), cell.get("force_limit_n"))


def is_rung(cell: dict[str, Any]) -> bool:
    """Whether a cell is a rung of a ladder: the band regulator at a constant target (a point band)."""
    band = cell.get("band_n")
    return cell["arm"] == "touch" and cell.get("regulation") == "band" and band is not None and band[0] == band[1]


def ladder_rungs(cells: Sequence[dict[str, Any]]) -> dict[Setting, list[tuple[float, int]]]:
    """Per ladder (`ladder_of`) with two or more rungs (`is_rung`): ``(target N, cell index)``, the
    targets ascending."""
    out: dict[Setting, list[tuple[float, int]]] = {}
    for i, c in enumerate(cells):
        if is_rung(c):
            out.setdefault(ladder_of(c), []).append((float(c["band_n"][0]), i))
    return {s: sorted(r) for s, r in out.items() if len(r) >= 2}


def shares_setting(ladder: Setting, rungs: dict[Setting, list[tuple[float, int]]]) -> bool:
    """Whether ``ladder``'s setting has other ladders in ``rungs`` (other break-limit priors)."""
    return sum(1 for k in rungs if k[:4] == ladder[:4]) > 1


def ladder_members(cells: Sequence[dict[str, Any]], ladder: Setting,
                   rungs: dict[Setting, list[tuple[float, int]]]) -> list[int]:
    """The cells measured against ``ladder`` (of ``rungs``, `ladder_rungs` of ``cells``): its setting's
    touch cells of the same prior, and the setting's fixed-grip cells when the setting has this one
    ladder only."""
    alone = not shares_setting(ladder, rungs)
    return [i for i, c in enumerate(cells) if setting_of(c) == ladder[:4] and (
        ladder_of(c) == ladder if c["arm"] == "touch" else alone)]


def least_holding_grips(ladder: Sequence[tuple[float, Sequence[dict[str, Any]]]]) -> dict[int, tuple[float, float]]:
    """``seed -> (target, grip)``: the least target of ``ladder`` ((target, trial records) ascending) whose
    trial of that seed succeeded, and that trial's mean grip (N)."""
    least: dict[int, tuple[float, float]] = {}
    for target, trials in ladder:
        for t in trials:
            if t["success"] and int(t["seed"]) not in least:
                least[int(t["seed"])] = (target, float(t["grip_force_mean"]))
    return least


def ladder_efficiency(trials: Sequence[dict[str, Any]], least: dict[int, tuple[float, float]]) -> tuple[float | None, int]:
    """The mean over ``trials``' successful ones whose seed some rung held (``least``, `least_holding_grips`)
    of the trial's mean grip over that seed's least holding grip, and how many trials it averages (the
    mean None when none qualifies)."""
    ratios = [float(t["grip_force_mean"]) / least[int(t["seed"])][1] for t in trials
              if t["success"] and int(t["seed"]) in least and least[int(t["seed"])][1] > 0.0]
    return (sum(ratios) / len(ratios) if ratios else None), len(ratios)


def annotate_least_grip(cells: Sequence[dict[str, Any]], trials: Sequence[Sequence[dict[str, Any]]]
                        ) -> list[dict[str, Any]]:
    """``cells`` (summaries, `ks_cli.studies.cells.cell_summary`) with the ladder's fields (module
    docstring) on every cell measured against a ladder (`ladder_members`); ``trials[i]`` are cell i's
    trial records (`ks_cli.studies.regression.trial_record`: ``seed``, ``success``, ``grip_force_mean``)."""
    out = [dict(c) for c in cells]
    ladders = ladder_rungs(cells)
    for ladder, rungs in ladders.items():
        least = least_holding_grips([(target, trials[i]) for target, i in rungs])
        seeds = {int(t["seed"]) for _, i in rungs for t in trials[i]}
        for i in ladder_members(cells, ladder, ladders):
            eff, n = ladder_efficiency(trials[i], least)
            out[i]["least_grip_efficiency"] = round(eff, 4) if eff is not None else None
            out[i]["least_grip_n"] = n
            out[i]["least_grip_oracle"] = [len(least), len(seeds)]
    return out


__all__ = ["annotate_least_grip", "is_rung", "ladder_efficiency", "ladder_members", "ladder_of", "ladder_rungs",
           "least_holding_grips", "setting_of", "shares_setting"]
