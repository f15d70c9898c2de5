"""``ks study``: the shipped studies, and study files refused with one exact line naming the file and the
key (exit 2, no traceback). No simulation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ks_cli.cli import main
from ks_cli.studies import conditions
from ks_cli.studies.conditions import Condition
from ks_cli.studies.spec import load_study, shipped_studies

HEAD = 'description = "a test"\ntasks = ["grape"]\n'
BODY = '[seeds]\nreport = [0, 1]\n\n[arms.touch]\n\n[conditions.nominal]\n'
SHIPPED = ("egg-stress", "least-grip", "least-grip-report", "payload", "push", "regulation-sweep", "slippery", "soft-produce", "squeeze-sweep",
           "touch-vs-best-fixed", "trial-report", "wet-soft-produce")


def _err(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


def _refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str) -> str:
    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    msg = _err(capsys, ["study", str(p), "--out", str(tmp_path / "s.h5")])
    assert not (tmp_path / "s.h5").exists()
    return msg.replace(str(p), "s.toml")


def test_list_names_the_shipped_studies(capsys):
    assert main(["study", "--list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in listed] == list(SHIPPED) == list(shipped_studies())
    assert all(set(s) == {"name", "description"} and s["description"] for s in listed)
    assert main(["study", "--list"]) == 0
    err = capsys.readouterr().err
    assert all(name in err for name in SHIPPED)


def test_shipped_studies_parse_with_disjoint_seeds():
    for name in SHIPPED:
        spec = load_study(name)
        conditions = {"slippery": (("slippery", (0.2,)),), "soft-produce": (("soft", (0.6, 1.0)),),
                      "payload": (("payload", (200.0,)),), "push": (("push", (5.0,)),),
                      "egg-stress": (("fast_carry", (1.0,)), ("size_error", (5.0,)), ("motor_mismatch", (20.0,))),
                      "wet-soft-produce": (("slippery+soft=1", (0.2, 0.3)),),
                      "least-grip": (("soft", (1.0,)), ("slippery+soft=1", (0.2, 0.3))),
                      "least-grip-report": (("soft", (1.0,)), ("slippery+soft=1", (0.2, 0.3)))}
        assert spec.name == name and spec.conditions == conditions.get(name, (("nominal", (None,)),))
        if spec.report_seeds is not None and spec.calibration_seeds is not None:
            assert spec.report_seeds[1] < spec.calibration_seeds[0]
    rep = load_study("trial-report")
    assert rep.report_seeds == (0, 99) and rep.train_seed == 5 and rep.fixed.squeeze == "stored"
    quick = rep.with_trials(3).with_tasks(["grape", "egg"])
    assert quick.report_seeds == (0, 2) and quick.tasks == ("egg", "grape")
    best = load_study("touch-vs-best-fixed")
    assert best.fixed.squeeze == "best" and best.with_trials(10).calibration_seeds == (1000, 1009)


@pytest.mark.parametrize("text, line", [
    (HEAD + "trails = 3\n" + BODY,
     "s.toml: unknown keys or sections ['trails'] (expected some of description, tasks, split, rule, table, configs, "
     "seeds, training, episode, arms, conditions)"),
    (HEAD + BODY.replace("[arms.touch]", "[episode]\npercepton = true\n\n[arms.touch]"),
     "s.toml: [episode] has unknown keys ['percepton']"),
    (HEAD + BODY.replace("[arms.touch]", '[arms.fixed]\nsqueeze = "grid"\nsqueeze_mm = []'),
     "s.toml: [arms.fixed] 'squeeze_mm' is an empty grid; give at least one value"),
    (HEAD + BODY.replace("[arms.touch]", "[arms.touch]\nband_n = []"),
     "s.toml: [arms.touch] 'band_n' is an empty grid; give [force_min, force_max] pairs in N"),
    (HEAD + BODY.replace("[arms.touch]", "[arms.touch]\nforce_limit_n = []"),
     "s.toml: [arms.touch] 'force_limit_n' is an empty grid; give at least one value"),
    (HEAD + "[seeds]\nreport = [0, 1]\n\n[conditions.nominal]\n",
     "s.toml: [arms] is empty: give [arms.touch], [arms.fixed] or both"),
    (HEAD + "[seeds]\nreport = [0, 1]\n\n[arms.touch]\n\n[conditions]\n",
     "s.toml: [conditions] is empty; name at least one condition, e.g. [conditions.nominal]"),
    (HEAD + BODY.replace("report = [0, 1]", "report = [0, 1000]\ncalibration = [1000, 1039]"),
     "s.toml: [seeds] 'report' 0-1000 overlaps 'calibration' 1000-1039; report on seeds the constants were not "
     "tuned on"),
    (HEAD + BODY.replace("report = [0, 1]", "report = [5, 1]"),
     "s.toml: [seeds] 'report' must be [first, last] seeds, integers with 0 <= first <= last, got [5, 1]"),
    (HEAD + BODY.replace("[arms.touch]", '[arms.fixed]\nsqueeze = "best"\nsqueeze_mm = [2, 4]'),
     "s.toml: [seeds] 'calibration' is missing: squeeze = \"best\" is chosen on them"),
    (HEAD + BODY.replace("[conditions.nominal]", "[conditions.nominal]\nlevels = [1]"),
     "s.toml: [conditions.nominal] 'levels' is not used: condition 'nominal' has no parameter (remove 'levels')"),
    (HEAD + BODY.replace("[conditions.nominal]", "[conditions.slipery]"),
     "s.toml: [conditions] 'slipery' is not a known condition (known: fast_carry, motor_mismatch, nominal, payload, push, size_error, slippery, soft)"),
    (HEAD + 'rule = "best_squeeze"\n' + BODY,
     "s.toml: 'rule' 'best_squeeze': a winner is chosen on calibration seeds only; set split = \"calibration\" (and "
     "report it with another study on the report seeds)"),
    ('description = "t"\ntasks = ["grape", "egg"]\n' + BODY.replace(
        "[arms.touch]", '[arms.fixed]\nsqueeze = "grid"\nsqueeze_mm = { grape = [2] }'),
     "s.toml: [arms.fixed] 'squeeze_mm' per task must name exactly the study's tasks ['grape', 'egg'], got ['grape']"),
    (HEAD + 'table = "least_grip"\n' + BODY.replace("[arms.touch]", '[arms.touch]\nregulation = ["band"]\nband_n = [[0.1, 0.1], [0.2, 0.4]]'),
     "s.toml: 'table' 'least_grip' needs [arms.touch] with regulation = [\"band\", ...] and two or more point bands "
     "(band_n = [[c, c], ...])"),
    (HEAD + BODY.replace("[arms.touch]", '[episode]\nactuation = "position"\nmotor_network = true\n\n[arms.touch]'),
     's.toml: [episode] \'motor_network\' needs actuation = "current" (the network maps forces to motor currents)'),
])
def test_bad_study_files_are_refused_with_one_line(tmp_path, capsys, text, line):
    assert _refused(tmp_path, capsys, text) == f"error: {line}"


def test_report_seeds_must_avoid_the_configs_calibration_seeds(tmp_path, capsys):
    msg = _refused(tmp_path, capsys, HEAD + BODY.replace("report = [0, 1]", "report = [990, 1005]"))
    assert msg.startswith("error: s.toml: [seeds] 'report' 990-1005 overlaps the calibration seeds 1000-1099 of the "
                          "grape config ") and msg.endswith("grape.toml (its constants were tuned on them)")


@pytest.fixture
def slippery(monkeypatch):
    """A condition with a cited range that only the egg and the ketchup can express (registered for the test)."""
    def apply(cfg, hand, options, level):
        return cfg.with_object(friction=level), hand, options

    cond = Condition(name="slippery", description="wet or oily surface", apply=apply, parameter="mu",
                     range=(0.1, 0.3), source="a cited survey", tasks=("egg", "ketchup"),
                     why_not="the grape is held by a pinch that this test pretends has no friction")
    monkeypatch.setitem(conditions.CONDITIONS, "slippery", cond)
    return cond


def test_a_level_outside_the_cited_range_is_refused(tmp_path, capsys, slippery):
    text = 'description = "t"\ntasks = ["egg"]\n' + BODY.replace("[conditions.nominal]",
                                                                  "[conditions.slippery]\nlevels = [0.3, 0.05]")
    assert _refused(tmp_path, capsys, text) == (
        "error: s.toml: [conditions.slippery] 'levels' 0.05 is outside the cited range 0.1-0.3 (mu; a cited survey)")
    text = 'description = "t"\ntasks = ["egg"]\n' + BODY.replace("[conditions.nominal]", "[conditions.slippery]")
    assert _refused(tmp_path, capsys, text) == (
        "error: s.toml: [conditions.slippery] 'levels' is missing: condition 'slippery' needs levels in 0.1-0.3 "
        "(mu; a cited survey)")
    spec_text = 'description = "t"\ntasks = ["egg"]\n' + BODY.replace("[conditions.nominal]",
                                                                       "[conditions.slippery]\nlevels = [0.3, 0.1]")
    p = tmp_path / "ok.toml"
    p.write_text(spec_text, encoding="utf-8")
    assert load_study(p).conditions == (("slippery", (0.3, 0.1)),)


def test_a_condition_a_task_cannot_express_is_refused_by_name(tmp_path, capsys, slippery):
    text = 'description = "t"\ntasks = ["egg", "grape"]\n' + BODY.replace(
        "[conditions.nominal]", "[conditions.nominal]\n\n[conditions.slippery]\nlevels = [0.2]")
    assert _refused(tmp_path, capsys, text) == (
        "error: s.toml: [conditions] 'slippery' cannot be expressed by task 'grape' (the grape is held by a pinch that "
        "this test pretends has no friction); it applies to egg, ketchup")


def test_command_line_errors(tmp_path, capsys):
    assert _err(capsys, ["study"]) == \
        "error: give a study file or the name of a shipped study (`ks study --list` names them)"
    assert _err(capsys, ["study", "nosuch"]) == (
        "error: nosuch: no such study file, and no shipped study of that name (shipped: egg-stress, least-grip, least-grip-report, payload, "
        "push, regulation-sweep, slippery, soft-produce, squeeze-sweep, touch-vs-best-fixed, trial-report, wet-soft-produce; "
        "`ks study --list`)")
    assert _err(capsys, ["study", "trial-report", "--trials", "0"]) == "error: --trials must be >= 1, got 0"
    msg = _err(capsys, ["study", "trial-report", "--tasks", "bread"])
    assert msg.endswith("trial-report.toml: --tasks: ['bread'] not among the study's tasks egg, ketchup, grape")
    msg = _err(capsys, ["study", "squeeze-sweep", "--docs", str(tmp_path / "none.md"), "--out", str(tmp_path / "a.h5")])
    assert msg == f"error: {tmp_path / 'none.md'}: no such document (--docs)"
    msg = _err(capsys, ["study", "touch-vs-best-fixed", "--docs", "README.md", "--out", str(tmp_path / "a.h5")])
    assert msg.endswith("touch-vs-best-fixed.toml: names no table (set table = ...) to write into --docs")
    (tmp_path / "a.h5").write_bytes(b"")
    msg = _err(capsys, ["study", "trial-report", "--out", str(tmp_path / "a.h5")])
    assert msg.startswith(f"error: {tmp_path / 'a.h5'}: ") and "--force" in msg


def _cell_summary(key, k: int, n: int = 20, **fails: int) -> dict:
    """A cell summary of ``k`` successes in ``n`` trials (a `CellKey`'s public fields), for the figure tests."""
    from ks_cli.tasks.rollout import wilson_interval

    return {**key.public(), "seeds": [0, n - 1], "n": n, "successes": k, "wilson": list(wilson_interval(k, n)),
            "failures": fails, "force_efficiency": None}


def test_the_figure_draws_each_kind_of_panel(tmp_path):
    """Severity levels (lines with Wilson bands), a squeeze sweep (the fixed grip against the squeeze, touch as a
    band) and a single squeeze (points), each with its failures by kind."""
    from ks_cli.plots.study import plot_study
    from ks_cli.studies.cells import CellKey

    cell = _cell_summary
    touch = {"force_min": 0.3, "force_max": 0.6, "force_limit": 1.7}
    cells = [cell(CellKey("egg", "slippery", mu, "touch", "report", **touch), k, dropped=20 - k)
             for mu, k in ((0.3, 20), (0.2, 18), (0.1, 12))]
    cells += [cell(CellKey("egg", "slippery", mu, "fixed", "report", squeeze_m=0.016), k, dropped=20 - k)
              for mu, k in ((0.3, 19), (0.2, 10), (0.1, 2))]
    cells += [cell(CellKey("grape", "nominal", None, "fixed", "report", squeeze_m=s), k, broken=20 - k)
              for s, k in ((0.002, 20), (0.004, 19), (0.006, 15))]
    cells.append(cell(CellKey("grape", "nominal", None, "touch", "report", **touch), 20))
    cells += [cell(CellKey("ketchup", "nominal", None, arm, "report", **extra), 20)
              for arm, extra in (("touch", touch), ("fixed", {"squeeze_m": 0.02}))]
    path = plot_study(tmp_path / "f.png", cells, title="three panels")
    assert path.stat().st_size > 20_000


def test_a_calibrated_fixed_grip_adds_its_hardness_rows(tmp_path):
    """A study that calibrated the fixed grip over several squeezes draws the sweep's hardness curve and
    its failures above the report rows: a taller figure than the report rows alone."""
    from PIL import Image

    from ks_cli.plots.study import plot_study
    from ks_cli.studies.cells import CellKey

    cell = _cell_summary
    touch = {"force_min": 0.3, "force_max": 0.6, "force_limit": 0.5}
    report = [cell(CellKey("grape", "soft", lev, "touch", "report", **touch), 2, broken=18) for lev in (0.6, 1.0)]
    report += [cell(CellKey("grape", "soft", lev, "fixed", "report", squeeze_m=0.001), 9, broken=11) for lev in (0.6, 1.0)]
    sweep = [cell(CellKey("grape", "soft", lev, "fixed", "calibration", squeeze_m=s), k, broken=20 - k)
             for lev in (0.6, 1.0) for s, k in ((0.001, 10), (0.002, 4), (0.004, 0))]
    short = Image.open(plot_study(tmp_path / "report.png", report)).size[1]
    tall = Image.open(plot_study(tmp_path / "both.png", report + sweep)).size[1]
    assert tall > 1.8 * short
