"""Task configs: the shipped ones load; bad values and missing keys are clear KsErrors."""

from __future__ import annotations

import pytest
import tomllib

from ks_cli.errors import KsError
from ks_cli.resources import task_config_path
from ks_cli.tasks.task_config import TASKS, load_task_config, parse_task_config


@pytest.mark.parametrize("task", TASKS)
def test_shipped_configs_load(task):
    cfg = load_task_config(task)
    assert cfg.task == task
    assert cfg.sim.control_rate >= 500 and 1 / cfg.sim.timestep >= 1000
    assert "thumb" in cfg.grasp.fingers
    assert cfg.to_dict()["object"]["mass"] == cfg.object.mass


def _raw(task="egg"):
    with open(task_config_path(task), "rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize("section,key,value,message", [
    ("object", "mass", -0.068, "'mass' must be > 0"),
    ("object", "friction", 0.0, "'friction' must be > 0"),
    ("object", "friction", -0.5, "'friction' must be > 0"),
    ("sim", "timestep", 0.01, "'timestep' must be <= 0.002"),
    ("sim", "control_rate", 100.0, "'control_rate' must be >= 500"),
    ("grasp", "fingers", ["index", "middle"], "must include the thumb"),
    ("object", "position", [0.5], "'position' must be a list of 2 numbers"),
    ("object", "mass", "heavy", "'mass' must be a number"),
    ("grasp", "open_clearance", 0.1, "'open_clearance' must be <= 0.06"),
    ("grasp", "open_clearance", -0.01, "'open_clearance' must be > 0"),
    ("grasp", "open_clearance", 0.0, "'open_clearance' must be > 0"),   # 0 is no sentinel: absent keeps the default
])
def test_bad_values(section, key, value, message):
    raw = _raw()
    raw[section][key] = value
    with pytest.raises(KsError, match=message) as exc:
        parse_task_config(raw, "egg.toml")
    assert str(exc.value).startswith("egg.toml: ")


def test_missing_key_and_section_and_unknown_key():
    raw = _raw()
    del raw["object"]["friction"]
    with pytest.raises(KsError, match=r"lacks the key 'friction' in \[object\]"):
        parse_task_config(raw, "egg.toml")
    raw = _raw()
    del raw["randomize"]
    with pytest.raises(KsError, match=r"lacks the section \[randomize\]"):
        parse_task_config(raw, "egg.toml")
    raw = _raw()
    raw["grasp"]["forse_min"] = 1.0
    with pytest.raises(KsError, match="unknown keys"):
        parse_task_config(raw, "egg.toml")


def test_unknown_task_and_mismatch(tmp_path):
    with pytest.raises(KsError, match="unknown task 'omelette'"):
        load_task_config("omelette")
    p = tmp_path / "k.toml"
    p.write_text(task_config_path("ketchup").read_text())
    with pytest.raises(KsError, match="describes task 'ketchup', not 'egg'"):
        load_task_config("egg", p)
    with pytest.raises(KsError, match="no such config file"):
        load_task_config("egg", tmp_path / "missing.toml")


def test_a_tactile_section_is_refused_the_sensor_is_the_hands():
    """The fingertip sensors' numbers live once, in the hand config: a task config that sets them is
    refused (one line, naming the file), not silently read beside the hand's."""
    raw = _raw()
    raw["tactile"] = {"noise_std": 0.02, "sample_rate": 500.0, "latency": 0.002}
    with pytest.raises(KsError) as exc:
        parse_task_config(raw, "egg.toml")
    assert str(exc.value) == ("egg.toml: task config has a [tactile] section: the fingertip sensors are part of the "
                              "hand (set them in the hand config's [tactile]; [randomize] noise_scale scales their "
                              "noise per task)")


def test_the_slip_load_filter_is_optional_and_checked():
    """``[slip] load_tau`` (s): absent is 0 (the raw load), a time constant is read, one above 1 s is refused."""
    assert parse_task_config(_raw(), "egg.toml").slip.load_tau == 0.0
    raw = _raw()
    raw.setdefault("slip", {})["load_tau"] = 0.05
    assert parse_task_config(raw, "egg.toml").slip.load_tau == 0.05
    raw["slip"]["load_tau"] = 2.0
    with pytest.raises(KsError, match=r"'load_tau' must be <= 1"):
        parse_task_config(raw, "egg.toml")
