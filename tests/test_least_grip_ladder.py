"""The least-grip ladder (`ks_cli.studies.least_grip`): per seed the least constant target that held,
each cell's efficiency against that seed's least holding grip, the hindsight oracle, the table, the
planned cells; and the shipped ``least-grip`` study's regression file: consistent with its trials,
printed in docs/tasks.md, and the findings the docs report; the same for ``least-grip-report`` on the report
seeds. No simulation but the slow reproduction of some cells' first seed."""

from __future__ import annotations

from pathlib import Path

import pytest
from study_files import find_cell

from ks_cli.studies.least_grip import annotate_least_grip, ladder_efficiency, ladder_rungs, least_holding_grips
from ks_cli.studies.regression import load_regression
from ks_cli.studies.tables import TABLES, markers

REPO = Path(__file__).resolve().parents[1]


def _cell(band: tuple[float, float] | None, regulation: str, *, split: str = "calibration",
          severity: float = 1.0) -> dict:
    c = {"task": "grape", "condition": "soft", "severity": severity, "arm": "touch", "split": split,
         "regulation": regulation, "band_n": list(band) if band else [0.2, 0.2], "force_limit_n": 0.5,
         "n": 4, "successes": 0, "force_efficiency": 3.0}
    return c


def _trials(held: dict[int, float | None]) -> list[dict]:
    """seed -> mean grip of a held trial, or None for a failed one."""
    return [{"seed": s, "success": g is not None, "grip_force_mean": 0.0 if g is None else g} for s, g in held.items()]


def _ladder() -> tuple[list[dict], list[list[dict]]]:
    cells = [_cell((0.1, 0.1), "band"), _cell((0.2, 0.2), "band"), _cell(None, "slip")]
    trials = [_trials({0: 0.12, 1: None, 2: None, 3: 0.10}),    # 0.1 N: seeds 0 and 3 held
              _trials({0: 0.24, 1: 0.25, 2: None, 3: None}),    # 0.2 N: seeds 0 and 1
              _trials({0: 0.36, 1: 0.50, 2: 0.30, 3: None})]    # slip-aware: seeds 0-2
    return cells, trials


def test_each_seed_is_measured_against_the_least_target_that_held_it():
    cells, trials = _ladder()
    assert least_holding_grips([(0.1, trials[0]), (0.2, trials[1])]) == {0: (0.1, 0.12), 3: (0.1, 0.10),
                                                                         1: (0.2, 0.25)}
    out = annotate_least_grip(cells, trials)
    # 0.1 N: seeds 0, 3 against themselves; 0.2 N: 0.24 / 0.12 and 0.25 / 0.25; slip: 0.36 / 0.12 and
    # 0.50 / 0.25 (seed 2, held by no target, is left out of every mean)
    assert [c["least_grip_efficiency"] for c in out] == [pytest.approx(1.0), pytest.approx(1.5), pytest.approx(2.5)]
    assert [c["least_grip_n"] for c in out] == [2, 2, 2]
    assert all(c["least_grip_oracle"] == [3, 4] for c in out)
    assert "least_grip_efficiency" not in cells[0]   # the input summaries are left alone


def test_a_ladder_needs_two_point_bands_of_the_band_regulator_in_the_same_setting():
    cells, trials = _ladder()
    assert list(ladder_rungs(cells)) == [("grape", "soft", 1.0, "calibration", 0.5)]
    one = annotate_least_grip(cells[1:], trials[1:])   # one point band: no ladder
    assert all("least_grip_efficiency" not in c for c in one)
    wide = [_cell((0.1, 0.2), "band"), _cell((0.2, 0.3), "band")]   # bands, not constant targets
    assert ladder_rungs(wide) == {}
    other = [cells[0], _cell((0.2, 0.2), "band", severity=0.6)]   # two settings, one target each
    assert ladder_rungs(other) == {}
    split = cells + [_cell((0.2, 0.2), "band", split="report")]   # a report cell is another setting
    out = annotate_least_grip(split, trials + [_trials({0: 0.3})])
    assert "least_grip_efficiency" not in out[-1] and out[1]["least_grip_efficiency"] == pytest.approx(1.5)


def test_one_ladder_per_break_limit_prior_and_the_fixed_grip_beside_a_single_ladder():
    cells, trials = _ladder()
    fixed = {"task": "grape", "condition": "soft", "severity": 1.0, "arm": "fixed", "split": "calibration",
             "squeeze_mm": 2.0, "n": 4, "successes": 0, "force_efficiency": None}
    out = annotate_least_grip(cells + [fixed], trials + [_trials({0: 0.6, 1: 0.5, 2: None, 3: None})])
    assert out[-1]["least_grip_efficiency"] == pytest.approx((0.6 / 0.12 + 0.5 / 0.25) / 2)   # one ladder: measured
    other = [dict(c, force_limit_n=1.0) for c in cells[:2]]   # the same targets under another prior
    both = annotate_least_grip(cells + other + [fixed], trials + [_trials({0: None, 1: 0.2, 2: None, 3: None}),
                                                                  _trials({0: 0.3, 1: None, 2: None, 3: None}), trials[0]])
    assert len(ladder_rungs(cells + other)) == 2
    assert both[3]["least_grip_oracle"] == [2, 4] and both[0]["least_grip_oracle"] == [3, 4]   # each its own
    assert both[2]["least_grip_efficiency"] == pytest.approx(2.5)   # slip (prior 0.5) against the 0.5 N ladder
    assert "least_grip_efficiency" not in both[-1]   # the fixed grip beside two ladders: against neither
    table = TABLES["least_grip"].render([dict(c, successes=0) for c in both], []).splitlines()
    assert table[0].endswith("| grape, soft 1, prior 0.5 N | grape, soft 1, prior 1 N |")


def test_no_qualifying_trial_gives_null_not_a_number():
    cells, trials = _ladder()
    trials[2] = _trials({0: None, 1: None, 2: 0.3, 3: None})   # slip held only the seed no target held
    assert annotate_least_grip(cells, trials)[2]["least_grip_efficiency"] is None


def test_the_table_rows_are_the_targets_then_the_other_arms_then_the_oracle():
    cells, trials = _ladder()
    out = annotate_least_grip(cells, trials)
    for c, t in zip(out, trials):
        c["successes"] = sum(x["success"] for x in t)
    lines = TABLES["least_grip"].render(out, []).splitlines()
    assert lines[0].endswith("| grape, soft 1 |")
    assert lines[2:] == ["| band at 0.1 N | 2/4; 1.00; 3.00 |", "| band at 0.2 N | 2/4; 1.50; 3.00 |",
                         "| slip-aware | 3/4; 2.50; 3.00 |",
                         "| oracle (hindsight, labelled): the least target that held each seed | 3/4 |"]


def test_the_slip_aware_cells_do_not_multiply_by_the_band_grid():
    from ks_cli.studies.runner import plan_cells
    from ks_cli.studies.spec import load_configs, load_study

    spec = load_study("least-grip")
    keys = plan_cells(spec, load_configs(spec), "calibration")
    assert len(keys) == 3 * (7 + 1)
    slip = [k for k in keys if k.regulation == "slip"]
    assert len(slip) == 3 and {(k.force_min, k.force_max) for k in slip} == {(0.175, 0.175)}   # the config's band


# ----------------------------------------------------------------------------- the shipped study

LADDERS = {"least-grip": 100, "least-grip-report": 200}   # the shipped ladder studies: trials per cell


def _file(name: str = "least-grip") -> dict:
    return load_regression(REPO / "tests" / "regression" / "studies" / f"{name}.json")


def _ladder_cell(cells: list[dict], severity: float, target: float | None) -> dict:
    """The one cell of a ladder study at ``severity``: the band regulator's rung at ``target`` (N), or
    the slip-aware arm (``target`` None)."""
    if target is None:
        return find_cell(cells, severity=severity, regulation="slip")
    return find_cell(cells, severity=severity, regulation="band", band_n=[target, target])


@pytest.mark.parametrize("name", LADDERS)
def test_the_regression_file_is_its_trials_ladder(name):
    from ks_cli.studies.spec import load_study

    rep, spec = _file(name), load_study(name)
    cells = [{k: v for k, v in c.items() if not k.startswith("least_grip")} for c in rep["cells"]]
    again = annotate_least_grip(cells, [c["trials"] for c in rep["cells"]])
    assert {c["split"] for c in rep["cells"]} == {spec.split}
    for stored, fresh in zip(rep["cells"], again, strict=True):
        assert stored["n"] == len(stored["trials"]) == LADDERS[name]
        assert stored["successes"] == sum(t["success"] for t in stored["trials"])
        for k in ("least_grip_efficiency", "least_grip_n", "least_grip_oracle"):
            assert stored[k] == fresh[k], (stored["condition"], stored["severity"], stored["band_n"], k)


@pytest.mark.parametrize("name", LADDERS)
def test_the_docs_print_the_ladder_table(name):
    rep = _file(name)
    text = (REPO / "docs" / "tasks.md").read_text(encoding="utf-8")
    start, end = markers(name)
    block = text[text.index(start):text.index(end)]
    assert TABLES["least_grip"].render(rep["cells"], []) in block


def test_a_ladder_study_draws_its_own_figure(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import ks_cli.studies.outputs as outputs

    cells, trials = _ladder()
    cells = annotate_least_grip(cells, trials)
    for c, t in zip(cells, trials):
        c.update(successes=sum(x["success"] for x in t), wilson=[0.2, 0.8], failures={"dropped": 1})
    written: list[Path] = []
    monkeypatch.setattr(outputs, "write_result", lambda path, res, force: written.append(path))
    result = SimpleNamespace(spec=SimpleNamespace(name="ladder", description="a test", table=None), cells=cells,
                             checkpoints=[])
    png = outputs.finish_study(result, tmp_path / "s.h5", png=tmp_path / "s.png")
    assert png == tmp_path / "s.png" and png.stat().st_size > 10_000 and written == [tmp_path / "s.h5"]


def test_the_findings_the_docs_report():
    """docs/tasks.md, "The least constant grip that held each berry": against the least holding grip the
    band's 0.2 N is near 1.5 and the slip-aware arm well above it; 0.175 N is within 1.5 at one or two
    berries' cost; the monitors' point-contact need is far below what held the dry berry; a firmer grip
    loses the wet berry at mu 0.2, and the hindsight ceiling there stays below 95 %."""
    cells = _file()["cells"]
    def get(severity: float, target: float | None) -> dict:
        return _ladder_cell(cells, severity, target)
    dry, wet2, wet3 = 1.0, 0.2, 0.3
    for sev in (dry, wet2, wet3):
        band, slip, lighter = get(sev, 0.2), get(sev, None), get(sev, 0.175)
        assert slip["least_grip_efficiency"] > band["least_grip_efficiency"] + 0.25
        assert lighter["least_grip_efficiency"] <= 1.5 < slip["least_grip_efficiency"]
        assert band["successes"] - 2 <= lighter["successes"] <= band["successes"]
    for sev in (dry, wet3):
        assert 1.45 <= get(sev, 0.2)["least_grip_efficiency"] <= 1.7
    assert get(dry, 0.2)["force_efficiency"] > 2.0 * get(dry, 0.2)["least_grip_efficiency"]   # the monitors' bound
    assert get(wet2, 0.3)["successes"] <= get(wet2, 0.2)["successes"] - 20 <= get(dry, 0.3)["successes"] - 20
    oracle = {sev: get(sev, 0.2)["least_grip_oracle"] for sev in (dry, wet2, wet3)}
    assert oracle[wet2][0] < 95 <= min(oracle[dry][0], oracle[wet3][0]) and all(n == 100 for _, n in oracle.values())


def test_the_report_ladder_findings_the_docs_report():
    """docs/tasks.md, "The ladder on the report seeds": on report seeds the shipped band (0.175 N) holds
    >= 95 % of the dry berries (Wilson lower bound >= 0.9, none crushed) within 1.5 times the least
    holding grip, and 0.2 N holds more at above 1.5; on the wet berries no constant target meets both
    targets, and at mu 0.2 the hindsight ceiling is below 95 %. Its 0.175 N rungs are the soft-produce
    and wet-soft-produce studies' band cells, record for record. Those studies' slip-aware cells, on the
    same seeds and berries, grip about 2 times the least holding grip: 2.10 dry, 1.97 at mu 0.3 (where it
    holds 191), 1.67 at mu 0.2 - no touch arm meets both targets on the wet berries."""
    cells = _file("least-grip-report")["cells"]
    def get(severity: float, target: float) -> dict:
        return _ladder_cell(cells, severity, target)
    shipped, firmer = get(1.0, 0.175), get(1.0, 0.2)
    assert shipped["successes"] >= 0.95 * shipped["n"] and shipped["wilson"][0] >= 0.9
    assert "broken" not in shipped["failures"] and shipped["least_grip_efficiency"] <= 1.5
    assert firmer["successes"] > shipped["successes"] and firmer["least_grip_efficiency"] > 1.5
    for sev in (0.2, 0.3):
        assert not any(c["successes"] >= 0.95 * c["n"] and c["least_grip_efficiency"] <= 1.5
                       for c in cells if c["severity"] == sev), sev
    held, n = get(0.2, 0.175)["least_grip_oracle"]
    assert n == 200 and held < 0.95 * n
    studies = {study: _file(study)["cells"] for study in ("soft-produce", "wet-soft-produce")}
    for study, sev in (("soft-produce", 1.0), ("wet-soft-produce", 0.2), ("wet-soft-produce", 0.3)):
        band = find_cell(studies[study], split="report", regulation="band", severity=sev)
        assert band["band_n"] == [0.175, 0.175]
        assert band["trials"] == get(sev, 0.175)["trials"], (study, sev)
    rungs_of = ladder_rungs(cells)
    ladders = {ladder[2]: rungs for ladder, rungs in rungs_of.items()}
    assert len(ladders) == len(rungs_of) == 3   # one ladder per severity
    for (study, sev), (eff, held) in {("soft-produce", 1.0): (2.10, 197), ("wet-soft-produce", 0.3): (1.97, 191),
                                      ("wet-soft-produce", 0.2): (1.67, 144)}.items():
        slip = find_cell(studies[study], split="report", regulation="slip", severity=sev)
        least = least_holding_grips([(target, cells[i]["trials"]) for target, i in ladders[sev]])
        got, n = ladder_efficiency(slip["trials"], least)
        assert slip["successes"] == held and n >= held - 1 and got == pytest.approx(eff, abs=0.005), (study, sev, got)


#: the cells whose first seed the slow test reruns: (severity, band, regulation) per shipped ladder (the
#: slip-aware cell is labelled with the config's band, which it ignores)
FIRST_SEED_CELLS = {
    # the lowest and the shipped target and the slip-aware arm on the dry berry, the shipped target at mu 0.2
    "least-grip": [(1.0, [0.1, 0.1], "band"), (1.0, [0.175, 0.175], "band"), (1.0, [0.175, 0.175], "slip"),
                   (0.2, [0.175, 0.175], "band")],
    # the shipped target dry and at mu 0.3, the top rung at mu 0.2
    "least-grip-report": [(1.0, [0.175, 0.175], "band"), (0.3, [0.175, 0.175], "band"), (0.2, [0.25, 0.25], "band")],
}


@pytest.mark.slow
@pytest.mark.parametrize("name", LADDERS)
def test_the_first_seed_of_some_cells_reproduces_the_file(name, tmp_path_factory):
    """The cells of `FIRST_SEED_CELLS`, rerun on their first seed, match the stored records
    (`RECORD_TOLERANCES`)."""
    from ks_cli.config import load_hand
    from ks_cli.studies.cells import CellKey
    from ks_cli.studies.regression import record_disagreements, trial_record
    from ks_cli.studies.runner import study_inputs
    from ks_cli.studies.spec import load_study
    from ks_cli.studies.units import Unit, run_unit

    spec = load_study(name).with_trials(1)
    train_dir = tmp_path_factory.getbasetemp() / "report_train"   # shared with the other studies' tests
    shared, _ = study_inputs(spec, load_hand(), train_dir)
    cells = _file(name)["cells"]
    for sev, band, reg in FIRST_SEED_CELLS[name]:
        c = find_cell(cells, severity=sev, band_n=band, regulation=reg)
        key = CellKey(c["task"], c["condition"], sev, "touch", spec.split, force_min=band[0], force_max=band[1],
                      force_limit=c["force_limit_n"], regulation=reg)
        got = trial_record(run_unit(Unit(key, 0, c["seeds"][0]), **shared))
        assert not record_disagreements(got, c["trials"][0]), (sev, band, reg, got, c["trials"][0])
