"""What a finished study leaves behind: ``study.h5``, its figure (`ks_cli.plots.study`, or for a
least-grip ladder `ks_cli.plots.least_grip`), and on request its regression file and the generated
table of a document (`finish_study`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ks_cli.errors import KsError
from ks_cli.studies.least_grip import is_rung, ladder_members, ladder_rungs
from ks_cli.studies.runner import StudyResult, write_result
from ks_cli.studies.tables import TABLES, markers, setting_label, update_docs


def check_docs_target(spec: Any, docs: Path) -> None:
    """Before a run: ``--docs`` needs a study that names a table and a document with its generated block."""
    if spec.table is None:
        raise KsError("names no table (set table = ...) to write into --docs", spec.source)
    start, end = markers(spec.name)
    if not docs.is_file():
        raise KsError("no such document (--docs)", docs)
    text = docs.read_text(encoding="utf-8")
    if text.find(start) < 0 or text.find(end) < text.find(start):
        raise KsError(f"has no generated block {start} ... {end} to replace (--docs)", docs)


def docs_head(result: StudyResult, regression: Path | None) -> str:
    """The line above a generated table: the command, N per cell and the seeds."""
    s = result.spec
    lo, hi = s.seeds
    n = result.cells[0]["n"] if result.cells else 0
    where = f" (`{regression.as_posix()}`)" if regression is not None else ""
    return f"`ks study {s.name}`: N = {n} trials per cell, {s.split} seeds {lo}-{hi}{where}:"


def study_figure(png: Path, spec: Any, cells: list[dict[str, Any]]) -> Path:
    """The study's figure from its cell summaries: a least-grip ladder's (`ks_cli.plots.least_grip`:
    success and efficiency against the constant target, one column per setting), else
    `ks_cli.plots.study.plot_study`'s."""
    from ks_cli.plots.least_grip import plot_ladder
    from ks_cli.plots.study import plot_study

    rungs = ladder_rungs(cells)
    if not rungs:
        return plot_study(png, cells, title=f"{spec.name}: {spec.description}"[:120])
    def others(k: tuple[Any, ...]) -> list[dict[str, Any]]:   # the ladder's touch cells that are not its rungs
        members = (cells[i] for i in ladder_members(cells, k, rungs))
        return [c for c in members if c["arm"] == "touch" and not is_rung(c)]

    columns = [(setting_label(cells[r[0][1]]) + f", prior {k[4]:g} N, {k[3]} seeds", [cells[i] for _, i in r],
                others(k)) for k, r in rungs.items()]
    return plot_ladder(png, columns, title=f"{spec.name}: {spec.description}")   # wrapped, whole


def finish_study(result: StudyResult, out: Path, *, png: Path, regression: Path | None = None,
                 docs: Path | None = None) -> Path:
    """Write ``study.h5`` (then remove the checkpoints), the figure, and the regression file and the
    document's table when asked; returns the figure's path."""
    from ks_cli.parallel import discard_checkpoint
    from ks_cli.studies.regression import regression_file, write_regression

    write_result(out, result, force=True)
    for ckpt in result.checkpoints:
        discard_checkpoint(ckpt)
    s = result.spec
    figure = study_figure(png, s, result.cells)
    if regression is not None:
        write_regression(regression, regression_file(result))
    if docs is not None:
        update_docs(docs, s.name, docs_head(result, regression), TABLES[s.table].render(result.cells, result.winners))
    return figure


__all__ = ["check_docs_target", "docs_head", "finish_study", "study_figure"]
