"""The study conditions (issue 22): each changes what it should in one trial's true world (and nothing the
controller is told), draws its randomness from the trial's seed, and is refused outside its cited range or
on a task that cannot express it. Unit-level: no episode runs here (the smoke runs are `ks study NAME
--trials 2`, docs/studies.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ks_cli.config import load_hand
from ks_cli.errors import KsError
from ks_cli.studies.cells import CellKey
from ks_cli.studies.conditions import CONDITIONS, apply_condition, condition_label, parse_label
from ks_cli.studies.spec import EpisodeSettings, parse_study
from ks_cli.studies.units import (
    StudyRecord,
    Unit,
    load_record,
    record_columns,
    records_from_columns,
    save_record,
    unit_episode,
)
from ks_cli.tasks.registry import get_task
from ks_cli.tasks.rollout import EpisodeOptions, episode_variation
from ks_cli.tasks.task_config import load_task_config
from ks_cli.tasks.variation import Variation, WorldChange, with_change

HAND = load_hand()


def _episode(task: str, condition: str, severity: float | None, seed: int = 7, arm: str = "touch"):
    cfg = load_task_config(task)
    key = CellKey(task, condition, severity, arm, "report", force_min=cfg.grasp.force_min,
                  force_max=cfg.grasp.force_max, force_limit=cfg.object.force_limit,
                  squeeze_m=0.004 if arm == "fixed" else None)
    return unit_episode(Unit(key, 0, seed), cfg, HAND, EpisodeSettings(perception=False, motor_network=False))


def _spec(task: str, cfg, opts):
    v, _ = episode_variation(cfg, opts)
    return get_task(task).object_spec(cfg, v), v


def test_nominal_changes_nothing_of_the_world():
    cfg, hand, opts = _episode("egg", "nominal", None)
    assert opts.world is None and opts.randomize and not opts.disturb and hand is HAND
    assert cfg == load_task_config("egg")


def test_slippery_sets_the_true_friction_of_object_and_pads_within_the_level_and_keeps_the_prior():
    mus = []
    for seed in range(6):
        cfg, hand, opts = _episode("egg", "slippery", 0.2, seed)
        spec, _ = _spec("egg", cfg, opts)
        mu = opts.world.friction
        assert 0.18 <= mu <= 0.22 and spec.friction == pytest.approx(mu)
        assert hand.pads.friction[0] == pytest.approx(mu)       # MuJoCo takes the larger: the pads follow
        assert cfg.object.friction == 0.64                       # the controller's prior: the dry egg's
        mus.append(mu)
    assert len(set(mus)) == 6                                    # drawn per trial ...
    assert _episode("egg", "slippery", 0.2, 3)[2].world.friction == mus[3]   # ... from the trial's seed
    nominal, _ = _spec("egg", *(_episode("egg", "nominal", None, 3)[0::2]))
    slippery, _ = _spec("egg", *(_episode("egg", "slippery", 0.2, 3)[0::2]))
    # the seed's other draws are nominal's (paired trials): same mass, size and break limit
    assert (slippery.mass, slippery.size, slippery.force_limit) == (nominal.mass, nominal.size, nominal.force_limit)


def test_slippery_scales_the_torsional_friction_of_the_contacts_with_mu():
    """A wet contact's frictional moment shrinks with mu (docs/simulation.md, "slippery"): the compiled
    world's egg-pad contacts carry 5 mm x mu / 0.64 of torsional friction, and the nominal world MuJoCo's 5 mm."""
    import mujoco

    from ks_cli.tasks.rollout import build_env

    def pad_torsion(condition, level):
        cfg, hand, opts = _episode("egg", condition, level, 3)
        v, env_seed = episode_variation(cfg, opts)
        env = build_env(cfg, hand, opts, v, env_seed)
        m = env.model
        pads = set(np.arange(m.ngeom)[env.h.rows.pad_geoms].tolist())
        pairs = [k for k in range(m.npair) if {int(m.pair_geom1[k]), int(m.pair_geom2[k])} & pads
                 and env.obj_geom in (int(m.pair_geom1[k]), int(m.pair_geom2[k]))]
        assert len(pairs) == len(pads)   # every pad meets the egg through an explicit pair
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "egg_g0") == env.obj_geom
        return {float(m.pair_friction[k, 2]) for k in pairs}, float(m.geom_friction[env.obj_geom, 1]), opts

    (nominal,), obj_nominal, _ = pad_torsion("nominal", None)
    assert nominal == pytest.approx(0.005) and obj_nominal == pytest.approx(0.005)
    (wet,), obj_wet, opts = pad_torsion("slippery", 0.2)
    assert wet == pytest.approx(0.005 * opts.world.friction / 0.64, rel=1e-6) and obj_wet == pytest.approx(wet)
    assert wet < 0.4 * nominal


def test_soft_sets_the_true_break_limit_and_leaves_the_prior_to_the_arm():
    for seed in range(4):
        cfg, _, opts = _episode("grape", "soft", 0.8, seed)
        spec, _ = _spec("grape", cfg, opts)
        assert 0.72 <= spec.force_limit <= 0.88 and spec.force_limit == opts.world.force_limit
        assert cfg.object.force_limit == load_task_config("grape").object.force_limit


def test_payload_adds_the_content_to_the_bottle_and_its_pour():
    cfg, _, opts = _episode("ketchup", "payload", 300.0)
    nominal, _ = _spec("ketchup", *(_episode("ketchup", "nominal", None)[0::2]))
    spec, v = _spec("ketchup", cfg, opts)
    assert spec.mass == pytest.approx(nominal.mass + 0.300) and cfg.object.mass == 0.117
    scene = get_task("ketchup").scene(cfg, v)
    assert scene.mechanism.content_g == 300.0


def test_the_bottle_mass_follows_the_pour_only_with_a_set_content():
    import mujoco

    from ks_cli.sim.bottle import ketchup_body_xml
    from ks_cli.tasks.ketchup import KetchupBottle
    from ks_cli.world.catalogue import CATALOGUE

    spec = dataclasses.replace(CATALOGUE["ketchup"], mass=0.117 + 0.2)
    xml = f"<mujoco><worldbody>{ketchup_body_xml(spec)}</worldbody></mujoco>"
    for content in (200.0, None):
        model = mujoco.MjModel.from_xml_string(xml)
        bottle = KetchupBottle("ketchup", "plate")
        if content is not None:
            bottle.set_content(content)
        bottle.bind(model)
        b = bottle.pour.body
        m0, i0 = float(model.body_mass[b]), model.body_inertia[b].copy()
        assert bottle.pour.params.content_g == (content or 60.0)
        bottle.pour.poured_g = 50.0
        bottle.follow_mass(model)
        if content is None:   # the nominal bottle: fixed mass (the regression files pin it)
            assert model.body_mass[b] == m0
        else:
            assert model.body_mass[b] == pytest.approx(m0 - 0.050)
            assert np.allclose(model.body_inertia[b], i0 * (m0 - 0.050) / m0)


def test_push_is_a_constant_push_of_the_level_for_0_1_to_0_3_s_while_held():
    for seed in range(5):
        cfg, _, opts = _episode("grape", "push", 3.0, seed)
        w = opts.world
        assert np.linalg.norm(w.push) == pytest.approx(3.0) and 0.1 <= w.push_duration <= 0.3
        assert 0.3 <= w.push_delay <= 1.0 and not opts.disturb
        _, v = _spec("grape", cfg, opts)
        scene = get_task("grape").scene(cfg, v)
        assert np.allclose(scene.disturbance, w.push) and scene.disturbance_duration == w.push_duration
        assert scene.disturbance_delay == w.push_delay


def test_fast_carry_sets_the_lift_and_carry_speed_only():
    cfg, _, _ = _episode("egg", "fast_carry", 0.8)
    base = load_task_config("egg")
    assert cfg.motion.carry_speed == 0.8 and cfg.motion.speed == base.motion.speed and base.motion.carry_speed == 0.0


def test_size_error_biases_the_perceived_width_not_the_object():
    from ks_cli.tasks.perceived_scene import PerceivedScene
    from ks_cli.tasks.planning import biased_width, class_width

    signs = set()
    for seed in range(8):
        cfg, _, opts = _episode("egg", "size_error", 4.0, seed)
        assert abs(opts.world.size_bias) == pytest.approx(0.004)
        signs.add(np.sign(opts.world.size_bias))
        spec, _ = _spec("egg", cfg, opts)
        nominal, _ = _spec("egg", *(_episode("egg", "nominal", None, seed)[0::2]))
        assert spec == nominal                                   # the object is the nominal trial's
    assert signs == {-1.0, 1.0}
    per = PerceivedScene(np.zeros(3), 0.043, np.array([1.0, 0, 0]), np.zeros(3), 0.0, 0.0, "camera", {})
    assert biased_width(per, "egg", -0.004).object_width == pytest.approx(0.039)
    assert biased_width(dataclasses.replace(per, object_width=None), "egg", 0.002).object_width == \
        pytest.approx(class_width("egg") + 0.002)
    assert biased_width(per, "egg", 0.0) is per


def test_companions_apply_both_and_label_the_cell():
    label = condition_label("soft", {"slippery": 0.2})
    assert label == "soft+slippery=0.2" and parse_label(label) == ("soft", (("slippery", 0.2),))
    cfg, _, opts = _episode("grape", label, 1.0)
    assert 0.18 <= opts.world.friction <= 0.22 and 0.9 <= opts.world.force_limit <= 1.1


def test_every_condition_has_a_cited_range_and_a_description():
    for name, c in CONDITIONS.items():
        assert c.description
        assert name == "nominal" or (c.range is not None and c.source and c.parameter)


# ----------------------------------------------------------------------------- study files

HEAD = 'description = "t"\ntasks = [{tasks}]\n[seeds]\nreport = [0, 1]\n[arms.touch]\n{touch}\n'


def _parse(tasks: str, cond: str, touch: str = "") -> object:
    return parse_study(__import__("tomllib").loads(HEAD.format(tasks=tasks, touch=touch) + cond), "s.toml")


@pytest.mark.parametrize("tasks, cond, message", [
    ('"egg"', "[conditions.soft]\nlevels = [1.0]",
     "[conditions] 'soft' cannot be expressed by task 'egg' (only the grape is soft produce"),
    ('"grape"', "[conditions.payload]\nlevels = [100]",
     "[conditions] 'payload' cannot be expressed by task 'grape' (only the ketchup bottle holds a content"),
    ('"grape"', "[conditions.soft]\nlevels = [2.0]",
     "[conditions.soft] 'levels' 2 is outside the cited range 0.5-1.5 N (break_limit;"),
    ('"ketchup"', "[conditions.payload]\nlevels = [600]", "[conditions.payload] 'levels' 600 is outside the cited "
                                                         "range 50-500 g (content;"),
    ('"egg"', "[conditions.slippery]\nlevels = [0.05]", "'levels' 0.05 is outside the cited range 0.1-0.3 (mu;"),
    ('"egg"', "[conditions.push]\nlevels = [8]", "'levels' 8 is outside the cited range 1-5 N (push;"),
    ('"egg"', "[conditions.size_error]\nlevels = [9]", "'levels' 9 is outside the cited range 0-5 mm"),
    ('"egg"', "[conditions.fast_carry]\nlevels = [2]", "'levels' 2 is outside the cited range 0.25-1 m/s"),
    ('"grape"', "[conditions.soft]\nlevels = [1.0]\nwith = { slippery = 0.5 }",
     "[conditions.soft] 'with.slippery' 0.5 is outside the cited range 0.1-0.3 (mu;"),
    ('"egg"', "[conditions.push]\nlevels = [2]\nwith = { soft = 1.0 }",
     "[conditions.push] 'with' 'soft' cannot be expressed by task 'egg'"),
    ('"egg"', "[conditions.push]\nlevels = [2]\nwith = { push = 1.0 }", "a condition cannot be its own companion"),
    ('"egg"', "[conditions.push]\nlevels = [2]\nwith = { nominal = 1.0 }", "'nominal' has no parameter"),
    ('"egg"', "[conditions.nominal]", "[arms.touch] 'regulation' must be one of band, slip"),
])
def test_bad_conditions_are_refused_naming_the_key_and_the_range(tasks, cond, message):
    touch = 'regulation = "fast"' if "regulation" in message else ""
    with pytest.raises(KsError) as exc:
        _parse(tasks, cond, touch)
    assert message in str(exc.value) and "s.toml" in str(exc.value)


def test_companion_cells_and_the_regulation_arm_are_planned_and_recorded(tmp_path):
    from ks_cli.studies.runner import plan_cells
    from ks_cli.studies.spec import load_configs

    spec = _parse('"grape"', "[conditions.soft]\nlevels = [0.6, 1.2]\nwith = { slippery = 0.2 }",
                  'regulation = ["band", "slip"]')
    assert spec.conditions == (("soft+slippery=0.2", (0.6, 1.2)),)
    keys = plan_cells(spec, load_configs(spec), "report")
    assert [(k.severity, k.regulation) for k in keys] == [(0.6, "band"), (0.6, "slip"), (1.2, "band"), (1.2, "slip")]
    assert keys[1].public()["regulation"] == "slip" and "regulation" not in dataclasses.replace(
        keys[1], regulation=None).public()
    cfg, _, _ = unit_episode(Unit(keys[1], 0, 0), load_task_config("grape"), HAND,
                             EpisodeSettings(perception=False, motor_network=False))
    assert cfg.grasp.regulation == "slip"
    rec = StudyRecord(keys[1], 0, 0, True, "", "ok", {"grip_force_mean": 0.5})
    save_record(tmp_path / "r.h5", rec)
    assert load_record(tmp_path / "r.h5").cell == keys[1]
    cols, metrics = record_columns([rec])
    assert records_from_columns(cols, metrics)[0].cell == keys[1]


def test_with_change_leaves_a_variation_without_change_alone():
    v = Variation()
    assert with_change(v, None) is v
    w = WorldChange(friction=0.2, push=(1.0, 0.0, 0.0), push_delay=0.5, push_duration=0.2)
    out = with_change(v, w)
    assert out.change is w and np.allclose(out.disturbance, [1, 0, 0]) and out.disturbance_delay == 0.5
    assert w.metrics() == {"condition_friction": 0.2, "condition_push_n": 1.0, "condition_push_delay": 0.5,
                           "condition_push_duration": 0.2}
    assert apply_condition("nominal", load_task_config("egg"), HAND, EpisodeOptions(), None)[2].world is None


def test_motor_mismatch_changes_the_true_motors_and_not_the_controllers_model():
    from ks_cli.sim.robot import hand_torque_limit
    from ks_cli.tasks.rollout import build_env

    cfg, hand, opts = _episode("egg", "motor_mismatch", 20.0, seed=2)
    w = opts.world
    gain, fr = np.asarray(w.motor_gain), np.asarray(w.motor_friction)
    assert gain.shape == (len(HAND.joints),) and ((0.8 <= gain) & (gain <= 1.2)).all() and gain.std() > 0
    assert ((0 <= fr) & (fr <= 0.02 * hand_torque_limit(HAND) + 1e-12)).all()
    v, seed = episode_variation(cfg, opts)
    nominal_opts = _episode("egg", "nominal", None, seed=2)[2]
    env = build_env(cfg, hand, opts, v, seed)
    ref = build_env(cfg, hand, nominal_opts, episode_variation(cfg, nominal_opts)[0], seed)
    h = env.h
    assert np.allclose(env.model.actuator_gear[h.hand_act, 0], ref.model.actuator_gear[h.hand_act, 0] * gain)
    assert np.allclose(env.model.dof_frictionloss[h.hand_dof], ref.model.dof_frictionloss[h.hand_dof] + fr)
    assert np.allclose(h.hand_torque_per_amp, ref.h.hand_torque_per_amp)   # what the controller knows


def test_motor_mismatch_needs_current_actuation():
    text = HEAD.format(tasks='"egg"', touch="") + '[episode]\nactuation = "position"\n[conditions.motor_mismatch]\n' \
        'levels = [10]'
    with pytest.raises(KsError, match="'motor_mismatch' needs \\[episode\\] actuation = \"current\""):
        parse_study(__import__("tomllib").loads(text), "s.toml")


def test_motor_mismatch_runs_one_of_four_motor_sets_with_the_network_calibrated_on_it():
    from ks_cli.studies.conditions import MOTOR_SETS, mismatch_sets, motor_set

    cfg = load_task_config("egg")
    for seed in (0, 5, 6):
        _, _, opts = _episode("egg", "motor_mismatch", 10.0, seed)
        k = seed % MOTOR_SETS
        assert opts.world.motor_set == (10.0, k) and opts.world.motor_gain == motor_set(HAND, 10.0, k)[0]
    sets = mismatch_sets((("motor_mismatch", (10.0, 20.0)), ("soft+motor_mismatch=5", (1.0,))), HAND)
    assert sorted(sets) == [(lv, k) for lv in (5.0, 10.0, 20.0) for k in range(MOTOR_SETS)]
    key = CellKey("egg", "motor_mismatch", 10.0, "touch", "report", force_min=cfg.grasp.force_min,
                  force_max=cfg.grasp.force_max, force_limit=cfg.object.force_limit)
    ep = EpisodeSettings(perception=False, motor_network=True)
    nets = {(10.0, k): f"net{k}" for k in range(MOTOR_SETS)}
    assert unit_episode(Unit(key, 0, 6), cfg, HAND, ep, "nominal-net", nets)[2].motor_network == "net2"
    assert unit_episode(Unit(dataclasses.replace(key, condition="nominal", severity=None), 0, 6), cfg, HAND, ep,
                        "nominal-net", nets)[2].motor_network == "nominal-net"
    with pytest.raises(ValueError, match="no network calibrated on motor set"):
        unit_episode(Unit(key, 0, 6), cfg, HAND, ep, "nominal-net", None)


def test_the_calibration_presses_are_those_of_the_mismatched_motors():
    from ks_cli.sim.motor_calibration import generate_calibration
    from ks_cli.studies.conditions import motor_set

    gain, friction = motor_set(HAND, 20.0, 1)
    nominal = generate_calibration(HAND, n_samples=2, seed=3, settle_s=0.05)
    other = generate_calibration(HAND, n_samples=2, seed=3, settle_s=0.05, motors=(np.ones_like(gain), 0 * np.array(friction)))
    mism = generate_calibration(HAND, n_samples=2, seed=3, settle_s=0.05, motors=(gain, friction))
    assert np.array_equal(nominal.true_readings, other.true_readings)        # neutral motors: the nominal presses
    assert not np.allclose(nominal.true_readings, mism.true_readings, atol=1e-3)
