"""The condition studies of issue 22 (``soft-produce``, ``slippery``, ``payload``, ``push``, ``egg-stress``):
their regression files are complete and consistent, pin the findings docs/tasks.md ("Conditions")
reports, and the study runner reproduces their first seeds (slow)."""

from __future__ import annotations

from pathlib import Path

import pytest
from study_files import assert_cell_counts, find_cell

from ks_cli.config import load_hand
from ks_cli.studies.regression import load_regression, record_disagreements, trial_record
from ks_cli.tasks.registry import get_task

REPO = Path(__file__).resolve().parents[1]
STUDIES = ("soft-produce", "wet-soft-produce", "slippery", "payload", "push", "egg-stress")
#: The OpenBLAS kernels under which the payload's records reproduce (`test_the_first_two_seeds_reproduce_the_file`).
PAYLOAD_BLAS = "Haswell"
#: the sets shown to discriminate: every fixed squeeze fails on >= 20 % of the calibration trials
DISCRIMINATING = ("soft-produce", "wet-soft-produce", "slippery", "payload")


def _file(name: str) -> dict:
    return load_regression(REPO / "tests" / "regression" / "studies" / f"{name}.json")


def _cell(rep: dict, split: str, arm: str, severity: float, *, squeeze_mm: float | None = None,
          regulation: str | None = None, condition: str | None = None) -> dict:
    return find_cell(rep["cells"], split=split, arm=arm, severity=severity, squeeze_mm=squeeze_mm,
                     regulation=regulation, condition=condition)


@pytest.mark.parametrize("name", STUDIES)
def test_the_regression_file_is_complete_and_consistent(name):
    from ks_cli.studies.spec import load_study

    rep, spec = _file(name), load_study(name)
    assert rep["study"] == name
    for c in rep["cells"]:
        lo, hi = spec.report_seeds if c["split"] == "report" else spec.calibration_seeds
        assert c["seeds"] == [lo, hi] and c["n"] == hi - lo + 1
        assert_cell_counts(c, lo, hi)
    squeezes = {c["squeeze_mm"] for c in rep["cells"] if c["split"] == "calibration"}
    assert {(c["condition"], c["severity"], c["squeeze_mm"]) for c in rep["cells"] if c["split"] == "calibration"} == \
        {(cond, lev, s) for cond, levels in spec.conditions for lev in levels for s in squeezes}   # the whole hardness grid


def test_the_discriminating_sets_are_hard_for_every_fixed_squeeze():
    """The rule of a discriminating set: every fixed squeeze fails on >= 20 % of the calibration trials."""
    for name in DISCRIMINATING:
        for c in _file(name)["cells"]:
            if c["split"] == "calibration":
                assert c["successes"] <= 0.8 * c["n"], (name, c["severity"], c["squeeze_mm"])


def test_the_findings_the_docs_report():
    """Touch wins on the slippery egg (the band 24/100 against no fixed squeeze holding any) and on soft
    produce at both levels (disjoint intervals). On soft
    produce both touch arms reach the issue's target at both levels: >= 95 % of N >= 200 berries, a
    Wilson lower bound >= 0.9 and no berry crushed (with the 25 mm pre-grasp opening the thumb crushed
    3-13 of 200 in the descent); the fixed grip breaks nearly every 0.6 N berry. A lost effect changes
    these and fails here."""
    slip = _file("slippery")
    band = _cell(slip, "report", "touch", 0.2, regulation="band")
    fixed = _cell(slip, "report", "fixed", 0.2)
    assert band["wilson"][0] > fixed["wilson"][1] and band["successes"] >= 18
    assert max(c["successes"] for c in slip["cells"] if c["split"] == "calibration") <= 3   # no squeeze holds a wet egg
    soft = _file("soft-produce")
    for level in (0.6, 1.0):
        fixed = _cell(soft, "report", "fixed", level)
        for reg in ("band", "slip"):
            touch = _cell(soft, "report", "touch", level, regulation=reg)
            assert touch["wilson"][0] > fixed["wilson"][1], (level, reg)
            assert touch["n"] >= 200 and touch["successes"] >= 0.95 * touch["n"] and touch["wilson"][0] >= 0.9
            assert "broken" not in touch["failures"], (level, reg, touch["failures"])
    fixed = _cell(soft, "report", "fixed", 0.6)
    assert fixed["failures"]["broken"] >= 0.95 * fixed["n"]


def test_wet_soft_produce_is_narrow_on_both_sides_and_touch_wins():
    """Wet soft produce (1.0 N berries at mu 0.2 and 0.3): every fixed squeeze fails on >= 70 % of the
    calibration berries, the light ones mostly by drops and the firm ones by crushes at mu 0.3; both touch
    arms beat the best fixed grip at both levels (disjoint intervals) and crush none; at mu 0.3 the
    slip-aware arm meets the issue's target (>= 95 % of 200, Wilson lower bound >= 0.9); at mu 0.2 the
    band at its constant 0.175 N holds more berries than the slip-aware arm, whose boosts raise its grip
    (the band's efficiency is the lower at both levels), and neither arm holds 85 %."""
    rep = _file("wet-soft-produce")
    cal, touch = {}, {}
    for mu in (0.2, 0.3):
        cal[mu] = sorted((c for c in rep["cells"] if c["split"] == "calibration" and c["severity"] == mu),
                         key=lambda c: c["squeeze_mm"])
        assert len(cal[mu]) == 5 and all(c["successes"] <= 0.3 * c["n"] for c in cal[mu]), mu
        fixed = _cell(rep, "report", "fixed", mu)
        for reg in ("band", "slip"):
            touch[mu, reg] = _cell(rep, "report", "touch", mu, regulation=reg)
            assert touch[mu, reg]["wilson"][0] > fixed["wilson"][1], (mu, reg)
            assert "broken" not in touch[mu, reg]["failures"], (mu, reg, touch[mu, reg]["failures"])
        assert touch[mu, "band"]["force_efficiency"] < 0.85 * touch[mu, "slip"]["force_efficiency"], mu
    assert cal[0.3][0]["failures"]["dropped"] >= 25 and cal[0.3][-1]["failures"]["broken"] >= 80
    assert touch[0.2, "band"]["successes"] >= touch[0.2, "slip"]["successes"] + 5
    slip3 = touch[0.3, "slip"]
    assert slip3["n"] == 200 and slip3["successes"] >= 0.95 * 200 and slip3["wilson"][0] >= 0.9
    assert max(touch[0.2, r]["successes"] for r in ("band", "slip")) < 0.85 * 200


def test_a_push_on_the_egg_needs_a_firm_grip_not_touch():
    """Push (5 N on the carried egg): the fixed grip's hardness rises with the squeeze to >= 95 % (the
    set does not discriminate: the egg's window admits a grip that resists the push); the paper's band
    loses most eggs, the slip-aware regulator holds them (disjoint intervals) at about a third of the
    best fixed grip's force."""
    rep = _file("push")
    cal = sorted((c for c in rep["cells"] if c["split"] == "calibration"), key=lambda c: c["squeeze_mm"])
    rates = [c["successes"] / c["n"] for c in cal]
    assert rates == sorted(rates) and rates[0] <= 0.3 and rates[-1] >= 0.95
    band = _cell(rep, "report", "touch", 5.0, regulation="band")
    slip = _cell(rep, "report", "touch", 5.0, regulation="slip")
    fixed = _cell(rep, "report", "fixed", 5.0)
    assert slip["wilson"][0] > band["wilson"][1] and band["failures"]["dropped"] >= 60
    assert fixed["successes"] >= slip["successes"] and slip["successes"] >= 85
    assert slip["force_efficiency"] < 0.5 * fixed["force_efficiency"]


def test_the_egg_stress_conditions_do_not_need_touch():
    """Egg stress (1 m/s carry, 5 mm size error, motors 20 % off): on each condition the hardness rises
    from <= 10 % at 8 mm to >= 95 % at 16 mm (not discriminating), every arm holds >= 95 of 100 report
    eggs, and the slip-aware regulator holds them with less force than the band (efficiency < 0.8 x the
    band's)."""
    rep = _file("egg-stress")
    for cond, level in (("fast_carry", 1.0), ("size_error", 5.0), ("motor_mismatch", 20.0)):
        assert _cell(rep, "calibration", "fixed", level, squeeze_mm=8.0, condition=cond)["successes"] <= 10, cond
        assert _cell(rep, "calibration", "fixed", level, squeeze_mm=16.0, condition=cond)["successes"] >= 95, cond
        band, slip = (_cell(rep, "report", "touch", level, regulation=r, condition=cond) for r in ("band", "slip"))
        fixed = _cell(rep, "report", "fixed", level, condition=cond)
        assert sum(c["condition"] == cond and c["split"] == "report" for c in rep["cells"]) == 3, cond
        assert all(c["successes"] >= 95 for c in (band, slip, fixed)), cond
        assert slip["force_efficiency"] < 0.8 * band["force_efficiency"], cond


def test_payload_is_a_tie_between_touch_and_the_best_fixed_grip():
    """Payload (200 g): the fixed grip fails both ways (drops below its best squeeze, pours above it),
    and neither touch arm's interval clears the best fixed grip's (a tie, reported as one)."""
    rep = _file("payload")
    cal = {c["squeeze_mm"]: c for c in rep["cells"] if c["split"] == "calibration"}
    lo, best, hi = (cal[k] for k in sorted(cal))
    assert lo["failures"]["dropped"] > 60 and hi["failures"]["pour"] > 25 and best["successes"] > lo["successes"]
    fixed = _cell(rep, "report", "fixed", 200.0)
    for reg in ("band", "slip"):
        touch = _cell(rep, "report", "touch", 200.0, regulation=reg)
        assert touch["wilson"][0] < fixed["wilson"][1] and fixed["wilson"][0] < touch["wilson"][1]
    slip = _cell(rep, "report", "touch", 200.0, regulation="slip")
    band = _cell(rep, "report", "touch", 200.0, regulation="band")
    assert slip["failures"]["dropped"] < band["failures"]["dropped"] / 2 and slip["failures"]["pour"] > 20


def test_the_docs_print_the_files_counts():
    text = (REPO / "docs" / "tasks.md").read_text(encoding="utf-8")
    section = text[text.index("## Conditions: where the safe window is narrow"):]
    for name in STUDIES:
        for c in _file(name)["cells"]:
            assert f"{c['successes']}/{c['n']}" in section, (name, c["split"], c["arm"], c["severity"])


@pytest.mark.slow
@pytest.mark.parametrize("name", STUDIES)
def test_the_first_two_seeds_reproduce_the_file(name, tmp_path_factory):
    """The study runner reruns the first two calibration and report seeds of every cell (the first one of
    egg-stress, wet-soft-produce and soft-produce, for the suite's time: egg-stress has 21 cells and four
    motor-set calibrations, wet-soft-produce 16 cells, soft-produce 14; the fixed report cell only when its
    squeeze, chosen on those seeds, is the stored one).

    Every record must match, but on the payload a third may differ: the bottle's pour is decided by
    the last bits of the BLAS kernels, which differ between CPUs (its records reproduce the file where
    it was made; on an AMD EPYC with OpenBLAS's Haswell kernels 9 of its 12 did; with the SkylakeX
    kernels forced on the same machine 3 did, while the berries' 16 of wet-soft-produce all did, and
    the rest of the suite passed under both. A change of the loop changes nearly every record, so the
    test still catches one; a change of one arm alone shows in the other five studies, compared
    exactly). So the payload is compared where OpenBLAS runs the kernels under which its file reproduces
    (`PAYLOAD_BLAS`) and skipped, saying so, elsewhere."""
    from ks_cli.parallel import UnitPool
    from ks_cli.studies.runner import run_study
    from ks_cli.studies.spec import load_study

    if name == "payload":
        from threadpoolctl import threadpool_info

        kernels = sorted({str(i.get("architecture")) for i in threadpool_info() if i.get("internal_api") == "openblas"})
        if kernels != [PAYLOAD_BLAS]:
            pytest.skip(f"the payload's records reproduce with OpenBLAS's {PAYLOAD_BLAS} kernels, this machine runs "
                        f"{', '.join(kernels) or 'no OpenBLAS'}: its pour comes out differently (docs/reproducibility.md)")

    rep = _file(name)
    seeds = 1 if name in ("egg-stress", "wet-soft-produce", "soft-produce") else 2
    train_dir = tmp_path_factory.getbasetemp() / "report_train"   # shared with the trial report's test
    result = run_study(load_study(name).with_trials(seeds), hand=load_hand(), pool=UnitPool(workers=2),
                       train_dir=train_dir)
    def cell_id(c: dict) -> tuple:
        return c["split"], c["arm"], c["condition"], c["severity"], c.get("regulation"), c.get("squeeze_mm")

    stored = {cell_id(c): c for c in rep["cells"]}
    assert len(stored) == len(rep["cells"])   # the identity names one cell
    compared, differ = 0, []
    for summary, _key, recs in result.cell_groups():
        expect = stored.get(cell_id(summary))
        if expect is None:
            assert summary["split"] == "report" and summary["arm"] == "fixed"
            continue
        breakable = get_task(summary["task"]).fragile   # the ketchup bottle: no per-trial peak-force match
        for g, e in zip([trial_record(r) for r in recs], expect["trials"][:seeds], strict=True):
            d = record_disagreements(g, e, breakable=breakable)
            if d:
                differ.append((summary["split"], summary["arm"], summary.get("regulation"), g["seed"], d[:2]))
            compared += 1
    fixed_report = sum(c["split"] == "report" and c["arm"] == "fixed" for c in rep["cells"])
    assert compared >= seeds * (len(rep["cells"]) - fixed_report)
    allowed = compared // 3 if name == "payload" else 0   # the pour's last-bit chaos (docstring)
    assert len(differ) <= allowed, (name, f"{len(differ)} of {compared} records differ", differ)
