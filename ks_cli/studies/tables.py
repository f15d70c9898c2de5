"""The markdown tables a study file can name (``table = "..."``), rendered from its cell summaries.

* ``trial_report``: per task, touch and the fixed grip with their Wilson intervals, failures, grip
  and object force ranges, re-perception counts and the paper's grip force (docs/tasks.md,
  "Trial report");
* ``squeeze_sweep``: per task one row of the fixed squeezes with ``k/n`` and the grip, and the winner;
* ``regulation_sweep``: one row per regulation band x break-limit prior;
* ``least_grip``: the least-grip ladder (`ks_cli.studies.least_grip`), one row per touch cell and the
  hindsight oracle, one column per setting.

`update_docs` replaces the generated block ``<!-- NAME:start -->`` ... ``<!-- NAME:end -->`` of a
document (NAME: the study's name) with the table, so that the docs print what the study measured.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ks_cli.errors import KsError
from ks_cli.studies.least_grip import is_rung, ladder_members, ladder_rungs, shares_setting

#: The paper's grip force while held (N, Figs. 6e and 7e), printed beside the tables.
PAPER_GRIP_FORCE = {"egg": (2.38, 3.16), "ketchup": (2.38, 4.26)}


def _fails(cell: dict[str, Any], sep: str = ", ") -> str:
    return sep.join(f"{v} {k}" for k, v in sorted(cell["failures"].items()))


def _cell(c: dict[str, Any] | None) -> str:
    if c is None:
        return "-"
    fails = _fails(c)
    lo, hi = c["wilson"]
    return f"{c['successes']}/{c['n']} ({lo:.2f}-{hi:.2f})" + (f": {fails}" if fails else "")


def _range(c: dict[str, Any] | None, key: str) -> str:
    if c is None or key not in c:
        return "-"
    lo, hi = c[key]
    return f"{lo:.2f}-{hi:.2f}"


def _seen(c: dict[str, Any] | None) -> str:
    if c is None or "reperceived" not in c:
        return "-"
    k, n = c["reperceived"]
    return f"{k}/{n}"


def trial_report(cells: Sequence[dict[str, Any]]) -> str:
    """Touch against the fixed grip per task (the report cells of a nominal study)."""
    lines = ["| task | touch (Wilson 95 %) | best fixed grip (Wilson 95 %) | grip force, touch: per-trial means; peaks (N) "
             "| grip force, fixed: means; peaks (N) | peak object force, touch / fixed (N) | re-perceived, touch / fixed "
             "| paper grip force (N) |",
             "|------|------|------|------|------|------|------|------|"]
    tasks = list(dict.fromkeys(c["task"] for c in cells if c["split"] == "report"))
    for task in tasks:
        t = next((c for c in cells if c["task"] == task and c["split"] == "report" and c["arm"] == "touch"), None)
        f = next((c for c in cells if c["task"] == task and c["split"] == "report" and c["arm"] == "fixed"), None)
        squeeze = "" if f is None else f" (fixed: {f['squeeze_mm']:g} mm)"
        pp = PAPER_GRIP_FORCE.get(task)
        lines.append(f"| {task}{squeeze} | {_cell(t)} | {_cell(f)} | {_range(t, 'grip_force_mean_range')}; "
                     f"{_range(t, 'grip_force_peak_range')} | {_range(f, 'grip_force_mean_range')}; "
                     f"{_range(f, 'grip_force_peak_range')} | {_range(t, 'peak_object_force_range')} / "
                     f"{_range(f, 'peak_object_force_range')} | {_seen(t)} / {_seen(f)} | "
                     f"{'-' if pp is None else f'{pp[0]:.2f}-{pp[1]:.2f}'} |")
    return "\n".join(lines)


def setting_label(c: dict[str, Any]) -> str:
    """``task`` or ``task, condition level``: a setting's name in a table or a figure."""
    cond = c["condition"]
    return c["task"] if cond == "nominal" else f"{c['task']}, {cond}" + ("" if c["severity"] is None else f" {c['severity']:g}")


def squeeze_sweep(cells: Sequence[dict[str, Any]], winners: Sequence[dict[str, Any]]) -> str:
    """One row per task (and condition level): ``k/n`` (failures) and grip per squeeze, then the winner."""
    rows = []
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for c in cells:
        if c["arm"] == "fixed":
            groups.setdefault((c["task"], c["condition"], c["severity"]), []).append(c)
    for (task, cond, sev), cs in groups.items():
        parts = []
        for c in cs:
            fails = _fails(c)
            grip = c.get("grip_force_mean_range")
            parts.append(f"{c['squeeze_mm']:g} mm: {c['successes']}/{c['n']}" + (f" ({fails})" if fails else "")
                         + ("" if grip is None else f", grip {grip[0]:.2f}-{grip[1]:.2f} N"))
        w = next((w for w in winners if (w["task"], w["condition"], w["severity"]) == (task, cond, sev)), None)
        rows.append(f"| {setting_label(cs[0])} | " + " | ".join(parts) + f" | {'-' if w is None else format(w['squeeze_mm'], 'g')} mm |")
    return "\n".join(rows)


def regulation_sweep(cells: Sequence[dict[str, Any]], winners: Sequence[dict[str, Any]]) -> str:
    """One row per touch cell: band, limit prior, ``k/n`` (failures), grip means and peaks, object force (N)."""
    out = []
    for c in cells:
        if c["arm"] != "touch":
            continue
        fails = _fails(c)
        win = any((w["task"], w["condition"], w["severity"], w["band_n"], w["force_limit_n"], w.get("regulation")) ==
                  (c["task"], c["condition"], c["severity"], c["band_n"], c["force_limit_n"], c.get("regulation"))
                  for w in winners if w["arm"] == "touch")
        lo, hi = c["band_n"]
        out.append(f"| {c['task']} | {lo:g}-{hi:g} | {c['force_limit_n']:g} | {c['successes']}/{c['n']}"
                   + (f" ({fails})" if fails else "") +
                   f" | {_range(c, 'grip_force_mean_range')} | {_range(c, 'grip_force_peak_range')} | "
                   f"{_range(c, 'peak_object_force_range')} | {'stored' if win else ''} |")
    return "\n".join(out)


def least_grip(cells: Sequence[dict[str, Any]], winners: Sequence[dict[str, Any]]) -> str:
    """The least-grip ladder (`ks_cli.studies.least_grip`): one column per ladder (its setting, and its
    break-limit prior where a setting has several), one row per touch cell (the ladder's targets
    ascending, then the other touch cells), then the hindsight oracle; each entry ``k/n; efficiency
    against the least holding grip; the monitors' efficiency``."""
    ladders = ladder_rungs(cells)
    members = {k: [cells[i] for i in ladder_members(cells, k, ladders) if cells[i]["arm"] == "touch"] for k in ladders}
    def row_of(c: dict[str, Any]) -> tuple[Any, ...]:
        return (0, c["band_n"][0], "") if is_rung(c) else (1, 0.0, c.get("regulation") or "", *c["band_n"])
    rows = sorted({row_of(c) for cs in members.values() for c in cs})
    def num(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}"
    def head(k: tuple[Any, ...]) -> str:
        return setting_label(cells[ladders[k][0][1]]) + (f", prior {k[4]:g} N" if shares_setting(k, ladders) else "")
    lines = ["| touch: held; against the least holding grip; the monitors' efficiency | "
             + " | ".join(head(k) for k in ladders) + " |", "|---|" + "---|" * len(ladders)]
    for r in rows:
        label = f"band at {r[1]:g} N" if r[0] == 0 else (
            "slip-aware" if r[2] == "slip" else f"{r[2] or 'touch'} {r[3]:g}-{r[4]:g} N")
        parts = []
        for k in ladders:
            c = next((c for c in members[k] if row_of(c) == r), None)
            parts.append("-" if c is None else f"{c['successes']}/{c['n']}; {num(c.get('least_grip_efficiency'))}; "
                                                f"{num(c['force_efficiency'])}")
        lines.append(f"| {label} | " + " | ".join(parts) + " |")
    oracle = [cells[ladders[k][0][1]]["least_grip_oracle"] for k in ladders]
    lines.append("| oracle (hindsight, labelled): the least target that held each seed | "
                 + " | ".join(f"{k}/{n}" for k, n in oracle) + " |")
    return "\n".join(lines)


@dataclass(frozen=True)
class Table:
    """A named table: how it renders and what a study needs to fill it."""

    name: str
    render: Callable[[Sequence[dict[str, Any]], Sequence[dict[str, Any]]], str]
    unfit: Callable[[Any], str | None]


def _report_unfit(spec: Any) -> str | None:
    if spec.split != "report" or spec.touch is None or spec.fixed is None or spec.fixed.squeeze == "grid":
        return 'needs a report study with [arms.touch] and [arms.fixed] at one squeeze ("stored" or "best")'
    return None


def _squeeze_unfit(spec: Any) -> str | None:
    if spec.fixed is None or spec.fixed.squeeze != "grid":
        return 'needs [arms.fixed] with squeeze = "grid"'
    return None


def _touch_unfit(spec: Any) -> str | None:
    return "needs [arms.touch]" if spec.touch is None else None


def _ladder_unfit(spec: Any) -> str | None:
    t = spec.touch
    points = [b for b in (t.bands or ()) if b[0] == b[1]] if t is not None else []
    if t is None or len(points) < 2 or "band" not in (t.regulations or ()):
        return 'needs [arms.touch] with regulation = ["band", ...] and two or more point bands (band_n = [[c, c], ...])'
    return None


TABLES: dict[str, Table] = {
    "trial_report": Table("trial_report", lambda cells, winners: trial_report(cells), _report_unfit),
    "squeeze_sweep": Table("squeeze_sweep", squeeze_sweep, _squeeze_unfit),
    "regulation_sweep": Table("regulation_sweep", regulation_sweep, _touch_unfit),
    "least_grip": Table("least_grip", least_grip, _ladder_unfit),
}


def markers(name: str) -> tuple[str, str]:
    """The start and end markers of a study's generated block in a document."""
    return f"<!-- {name}:start -->", f"<!-- {name}:end -->"


def generated_block(name: str, head: str, table: str) -> str:
    start, end = markers(name)
    return f"{start}\n{head}\n\n{table}\n{end}"


def update_docs(docs: Path, name: str, head: str, table: str) -> None:
    """Replace the study's generated block in ``docs`` (atomic write); a `KsError` when it has none."""
    from ks_cli.parallel import atomic_write_text

    if not docs.is_file():
        raise KsError("no such document (--docs)", docs)
    text = docs.read_text(encoding="utf-8")
    start, end = markers(name)
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        raise KsError(f"has no generated block {start} ... {end} to replace (--docs)", docs)
    atomic_write_text(docs, text[:i] + generated_block(name, head, table) + text[j + len(end):])


__all__ = ["PAPER_GRIP_FORCE", "TABLES", "Table", "generated_block", "least_grip", "markers", "setting_label", "regulation_sweep", "squeeze_sweep",
           "trial_report", "update_docs"]
