"""Checks shared by the tests of the studies' regression files (tests/regression/studies/)."""

from __future__ import annotations

from typing import Any

from ks_cli.tasks.rollout import wilson_interval


def assert_cell_counts(cell: dict[str, Any], lo: int, hi: int) -> None:
    """A stored cell holds one trial per seed ``lo..hi`` and its counts are its trials': successes,
    failures by kind and the Wilson interval."""
    trials = cell["trials"]
    assert cell["n"] == len(trials) == hi - lo + 1
    assert [t["seed"] for t in trials] == list(range(lo, hi + 1))
    assert cell["successes"] == sum(t["success"] for t in trials)
    fails: dict[str, int] = {}
    for t in trials:
        if not t["success"]:
            fails[t["failure"]] = fails.get(t["failure"], 0) + 1
    assert cell["failures"] == dict(sorted(fails.items()))
    assert cell["wilson"] == [round(x, 3) for x in wilson_interval(cell["successes"], cell["n"])]


def find_cell(cells: list[dict[str, Any]], **fields: Any) -> dict[str, Any]:
    """The one cell of a study's ``cells`` whose entries equal ``fields`` (a field given as None is not
    checked); fails unless exactly one matches."""
    want = {k: v for k, v in fields.items() if v is not None}
    found = [c for c in cells if all(c.get(k) == v for k, v in want.items())]
    assert len(found) == 1, (want, len(found))
    return found[0]
