"""The demos artifact adapter: round trip, order, optional fields, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.artifacts import read_artifact
from ks_cli.config import load_hand
from ks_cli.demos.model import Demonstration
from ks_cli.errors import KsError
from ks_cli.io.demos import load_demos, save_demos

HAND = load_hand()


def _demo(name: str, n: int = 30, **kw) -> Demonstration:
    t = np.arange(n) / 100.0
    q = HAND.nominal + 0.1 * np.sin(t[:, None] * np.arange(1, 7))
    return Demonstration(name=name, t=t, q=q, joints=HAND.joints, **kw)


def test_round_trip_keeps_order_fields_and_units(tmp_path):
    demos = [
        _demo("zeta", object="egg", object_size=np.array([0.043, 0.043, 0.057]), object_shape="ellipsoid",
              phases={"grasp": (0.1, 0.2), "approach": (0.0, 0.1)}, source="a.csv", fmt="csv"),
        _demo("alpha", n=12),  # unknown object, no phases
    ]
    path = save_demos(tmp_path / "d.h5", demos, HAND, rate=100.0, config={"rate": 100.0}, inputs=[])
    got, info = load_demos(path)
    assert [d.name for d in got] == ["zeta", "alpha"]
    a, b = got
    assert np.array_equal(a.t, demos[0].t) and np.array_equal(a.q, demos[0].q)
    assert a.object == "egg" and a.object_shape == "ellipsoid" and a.source == "a.csv" and a.fmt == "csv"
    assert list(a.phases) == ["approach", "grasp"] and a.phases["grasp"] == (0.1, 0.2)
    assert b.object == "" and np.all(np.isnan(b.object_size)) and b.phases == {}
    assert a.duration == pytest.approx(0.29)
    assert info["rate"] == 100.0 and info["joints"] == list(HAND.joints) and info["hand"] == HAND.to_dict()
    assert info["config"] == {"rate": 100.0} and info["schema_version"] == 1
    art = read_artifact(path, "demos")
    units = art.tree["demos"]["zeta"]["@units"]
    assert units == {"t": "s", "q": "rad", "phase_start": "s", "phase_end": "s"}


def test_refusals(tmp_path):
    with pytest.raises(KsError, match="no demonstrations"):
        save_demos(tmp_path / "e.h5", [], HAND, rate=100.0, config={}, inputs=[])
    with pytest.raises(KsError, match="duplicate"):
        save_demos(tmp_path / "e.h5", [_demo("a"), _demo("a")], HAND, rate=100.0, config={}, inputs=[])
    other = _demo("b")
    other.joints = tuple(reversed(HAND.joints))
    with pytest.raises(KsError, match="not the hand's"):
        save_demos(tmp_path / "e.h5", [other], HAND, rate=100.0, config={}, inputs=[])
    assert not (tmp_path / "e.h5").exists()
    path = save_demos(tmp_path / "d.h5", [_demo("a")], HAND, rate=100.0, config={}, inputs=[])
    with pytest.raises(KsError, match="--force"):
        save_demos(path, [_demo("a")], HAND, rate=100.0, config={}, inputs=[])
    with pytest.raises(KsError, match="no such file"):
        load_demos(tmp_path / "missing.h5")


def test_phase_lookup():
    d = _demo("a", phases={"approach": (0.0, 0.1), "grasp": (0.1, 0.2)})
    assert list(d.phase_at(np.array([0.05, 0.1, 0.15, 0.25]))) == ["approach", "approach", "grasp", ""]
