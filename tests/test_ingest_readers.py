"""Every ingest reader on small files written here, resampling, multi-file / folder ingest."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ks_cli.cli import main
from ks_cli.config import load_hand
from ks_cli.demos.ingest import IngestOptions, discover, ingest, parse_joint_map, parse_size
from ks_cli.demos.model import Demonstration
from ks_cli.demos.resample import interpolate_linear, resample_demo, uniform_grid
from ks_cli.demos.rosbag import write_bag
from ks_cli.io.demos import load_demos

HAND = load_hand()
J = HAND.joints


def signal(t: np.ndarray) -> np.ndarray:
    """Smooth analytic joint trajectories inside the hand's limits, (T, 6)."""
    k = np.arange(1, 7)
    return HAND.nominal + 0.2 * np.sin(2 * np.pi * 0.3 * t[:, None] * k / 3 + k)


def write_csv(path: Path, t: np.ndarray, q: np.ndarray, joints=J, phase=None, meta=None) -> Path:
    cols = ["time", *joints] + (["phase"] if phase is not None else [])
    lines = [",".join(cols)]
    for i in range(t.size):
        row = [f"{t[i]:.6f}"] + [f"{v:.8f}" for v in q[i]] + ([phase[i]] if phase is not None else [])
        lines.append(",".join(row))
    path.write_text("\n".join(lines) + "\n")
    if meta is not None:
        path.with_suffix(".json").write_text(json.dumps(meta))
    return path


def demo(name="d", duration=2.0, rate=200.0, phases=True, joints=J) -> Demonstration:
    t = np.arange(int(duration * rate) + 1) / rate
    ph = {"approach": (0.0, 0.5), "grasp": (0.5, 1.0), "manipulate": (1.0, 1.5), "release": (1.5, duration)}
    return Demonstration(name=name, t=t, q=signal(t), joints=tuple(joints), object="egg",
                         object_size=np.array([0.043, 0.043, 0.057]), object_shape="ellipsoid",
                         phases=ph if phases else {})


def run_ingest(tmp_path: Path, *args: str) -> tuple[list[Demonstration], dict]:
    out = tmp_path / "demos.h5"
    assert main(["ingest", *args, "--out", str(out), "--force"]) == 0
    return load_demos(out)


# ----------------------------------------------------------------------------- resampling


def test_uniform_grid_and_interpolation_against_analytic_signal():
    t = np.sort(np.concatenate([[0.0, 3.0], np.random.default_rng(0).uniform(0, 3.0, 3000)]))
    q = signal(t)
    tg = uniform_grid(3.0, 100.0)
    assert tg.size == 301 and tg[0] == 0 and tg[-1] == pytest.approx(3.0)
    assert np.allclose(np.diff(tg), 0.01)
    qi = interpolate_linear(t, q, tg)
    assert np.max(np.abs(qi - signal(tg))) < 2e-4  # linear interpolation error ~ h^2 q''/8
    # exact at the knots and for linear signals
    lin = np.column_stack([2 * t + 1, -t])
    assert np.allclose(interpolate_linear(t, lin, tg), np.column_stack([2 * tg + 1, -tg]))


def test_resample_demo_keeps_phases_and_duration():
    d = demo(duration=2.0, rate=1000.0)
    r = resample_demo(d, 50.0)
    assert r.n_samples == 101 and r.duration == pytest.approx(2.0)
    assert r.phases == d.phases
    assert np.max(np.abs(r.q - signal(r.t))) < 1e-5


# ----------------------------------------------------------------------------- readers


def test_csv_reader_phases_sidecar_and_irregular_time(tmp_path):
    t = np.sort(np.random.default_rng(1).uniform(0.2, 2.2, 400))
    labels = np.where(t < 0.7, "approach", np.where(t < 1.2, "grasp", np.where(t < 1.8, "manipulate", "release")))
    write_csv(tmp_path / "a.csv", t, signal(t), phase=list(labels),
              meta={"object": "egg", "object_size": [0.043, 0.043, 0.057], "object_shape": "ellipsoid"})
    demos, info = run_ingest(tmp_path, str(tmp_path / "a.csv"), "--rate", "50")
    (d,) = demos
    assert info["rate"] == 50 and info["joints"] == list(J) and info["hand"]["name"] == HAND.name
    assert d.t[0] == 0 and np.allclose(np.diff(d.t), 0.02)
    assert d.object == "egg" and np.allclose(d.object_size, [0.043, 0.043, 0.057]) and d.object_shape == "ellipsoid"
    assert list(d.phases) == ["approach", "grasp", "manipulate", "release"]
    assert d.phases["grasp"][0] == pytest.approx(t[labels == "grasp"][0] - t[0], abs=2e-6)
    assert np.max(np.abs(d.q - signal(d.t + t[0]))) < 2e-3
    assert d.fmt == "csv" and d.source.endswith("a.csv")


def test_csv_degrees_joint_order_and_cli_object(tmp_path):
    t = np.linspace(0, 1, 101)
    q = signal(t)
    order = [5, 3, 1, 0, 2, 4]
    write_csv(tmp_path / "deg.csv", t, np.rad2deg(q[:, order]), joints=[J[i] for i in order])
    demos, info = run_ingest(tmp_path, str(tmp_path / "deg.csv"), "--degrees", "--object", "cup",
                             "--object-size", "0.08,0.08,0.1")
    (d,) = demos
    assert np.allclose(d.q, q, atol=1e-6)
    assert d.object == "cup" and np.allclose(d.object_size, [0.08, 0.08, 0.1])
    assert info["config"]["degrees"] is True


def test_csv_joint_map_and_extra_columns(tmp_path):
    t = np.linspace(0, 1, 51)
    q = signal(t)
    foreign = ["j0", "j1", "j2", "j3", "j4", "j5"]
    extra = np.column_stack([q, np.full(t.size, 100.0)])  # an unmapped extra joint (e.g. a wheel) is ignored
    write_csv(tmp_path / "f.csv", t, extra, joints=foreign + ["wheel"])
    mapping = ",".join(f"{a}={b}" for a, b in zip(foreign, J))
    demos, info = run_ingest(tmp_path, str(tmp_path / "f.csv"), "--joint-map", mapping)
    assert np.allclose(demos[0].q, signal(demos[0].t), atol=1e-3)
    assert info["config"]["ignored_joints"] == {str(tmp_path / "f.csv"): ["wheel"]}
    assert parse_joint_map("a=b, c=") == {"a": "b", "c": ""}
    assert parse_size("0.02") == (0.02, 0.02, 0.02)


@pytest.mark.parametrize("ros,storage", [(1, ""), (2, "sqlite3"), (2, "mcap")])
def test_bag_readers(tmp_path, ros, storage):
    demos = [demo("first", 2.0, 200.0), demo("second", 1.5, 200.0, phases=False)]
    demos[1].object, demos[1].object_size = "grape", np.array([0.02, 0.02, 0.02])
    path = tmp_path / ("demos.bag" if ros == 1 else f"bag_{storage}")
    write_bag(path, demos, ros=ros, storage=storage or "mcap", start_time=1.6e9 + 0.123)
    got, info = run_ingest(tmp_path, str(path))
    assert [d.name for d in got] == ["first", "second"]
    a, b = got
    assert a.fmt == "bag" and a.object == "egg" and b.object == "grape" and np.allclose(b.object_size, 0.02)
    assert a.n_samples == 201 and b.n_samples == 151
    assert np.max(np.abs(a.q - signal(a.t))) < 1e-4
    assert list(a.phases) == ["approach", "grasp", "manipulate", "release"]
    assert a.phases["grasp"] == pytest.approx((0.5, 1.0), abs=1e-6)
    assert b.phases == {}


def test_bag_single_demo_custom_topic_sidecar_and_phase_topic(tmp_path):
    path = tmp_path / "one"
    write_bag(path, [demo("x", 1.0, 100.0)], ros=2, storage="sqlite3", topic="/hand/joints",
              phase_topic="/task_phase", demo_topic=None)
    (tmp_path / "one.json").write_text(json.dumps({"object": "ketchup", "object_size": [0.055, 0.055, 0.19]}))
    got, _ = run_ingest(tmp_path, str(path), "--topic", "/hand/joints", "--phase-topic", "/task_phase")
    (d,) = got
    assert d.name == "one" and d.object == "ketchup" and "grasp" in d.phases


def test_robomimic_reader(tmp_path):
    import h5py

    path = tmp_path / "rm.hdf5"
    rate = 20.0
    with h5py.File(path, "w") as fh:
        data = fh.create_group("data")
        data.attrs["joint_names"] = json.dumps(list(J))
        for k, n in enumerate((30, 45)):
            g = data.create_group(f"demo_{k}")
            g.attrs["object"] = "cube_m"
            g.attrs["object_size"] = [0.05, 0.05, 0.05]
            t = np.arange(n) / rate
            g.create_dataset("obs/joint_pos", data=signal(t))
            g.create_dataset("actions", data=np.zeros((n, 6)))
        # per-joint keys variant
        g = data.create_group("demo_10")
        t = np.arange(25) / rate
        for j, name in enumerate(J):
            g.create_dataset(f"obs/{name}", data=signal(t)[:, j])
    got, _ = run_ingest(tmp_path, str(path), "--rate", "20")
    assert [d.name for d in got] == ["rm_demo_0", "rm_demo_1", "rm_demo_10"]
    assert got[1].n_samples == 45 and got[1].object == "cube_m"
    for d in got:
        assert np.allclose(d.q, signal(d.t), atol=1e-9)


def write_lerobot(root: Path, episodes: list[int], fps: float = 30.0, names=J) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "meta").mkdir(parents=True)
    info = {"codebase_version": "v2.0", "fps": fps, "total_episodes": len(episodes),
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "features": {"observation.state": {"dtype": "float32", "shape": [6], "names": {"motors": list(names)}},
                         "timestamp": {"dtype": "float32", "shape": [1]}}}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "data" / "chunk-000").mkdir(parents=True)
    for ep, n in enumerate(episodes):
        t = np.arange(n) / fps
        q = signal(t).astype(np.float32)
        table = pa.table({
            "observation.state": pa.array(list(q), type=pa.list_(pa.float32())),
            "timestamp": pa.array(t.astype(np.float32)), "frame_index": pa.array(np.arange(n)),
            "episode_index": pa.array(np.full(n, ep)), "index": pa.array(np.arange(n)),
        })
        pq.write_table(table, root / "data" / "chunk-000" / f"episode_{ep:06d}.parquet")
    return root


def test_lerobot_reader(tmp_path):
    root = write_lerobot(tmp_path / "ds", [40, 61])
    (tmp_path / "ds.json").write_text(json.dumps({"object": "sphere_s", "object_size": 0.03}))
    got, _ = run_ingest(tmp_path, str(root), "--rate", "30")
    assert [d.name for d in got] == ["ds_ep000000", "ds_ep000001"]
    assert got[1].n_samples == 61 and got[1].fmt == "lerobot" and got[0].object == "sphere_s"
    assert np.allclose(got[1].q, signal(got[1].t), atol=1e-5)


def test_folder_mixing_formats_and_discovery(tmp_path):
    folder = tmp_path / "logs"
    (folder / "sub").mkdir(parents=True)
    t = np.linspace(0, 1, 101)
    write_csv(folder / "a.csv", t, signal(t))
    write_csv(folder / "sub" / "b.csv", t, signal(t))
    write_bag(folder / "sub" / "ros2bag", [demo("c", 1.0)], ros=2, storage="mcap")
    write_lerobot(folder / "lr", [20])
    (folder / "README.md").write_text("notes")
    items, skipped = discover([folder])
    assert [k for _, k in items] == ["csv", "lerobot", "csv", "bag"]
    assert skipped == [folder / "README.md"]
    extra = tmp_path / "x.csv"
    write_csv(extra, t, signal(t))
    res = ingest([folder, extra], HAND, IngestOptions(rate=100.0))
    assert [d.name for d in res.demos] == ["a", "lr_ep000000", "b", "c", "x"]
    # the same stem twice gets a distinct name
    res = ingest([folder / "a.csv", folder / "a.csv"], HAND, IngestOptions())
    assert [d.name for d in res.demos] == ["a", "a__2"]


def test_json_summary_is_the_only_stdout(tmp_path, capsys):
    t = np.linspace(0, 1, 11)
    write_csv(tmp_path / "a.csv", t, signal(t))
    assert main(["ingest", str(tmp_path / "a.csv"), "--out", str(tmp_path / "o.h5"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_demos"] == 1 and out["demos"][0]["samples"] == 101 and out["joints"] == list(J)


def test_bag_with_varying_joint_order_uses_the_generic_decoder(tmp_path, capsys):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    T = store.types
    path = tmp_path / "mixed.bag"
    t = np.arange(40) / 20
    q = signal(t)
    with Writer(path) as w:
        conn = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        for k in range(t.size):
            order = list(range(6)) if k % 2 == 0 else [5, 4, 3, 2, 1, 0]
            ns = int(1e9) + int(t[k] * 1e9)
            header = T["std_msgs/msg/Header"](seq=k, stamp=T["builtin_interfaces/msg/Time"](
                sec=ns // 10**9, nanosec=ns % 10**9), frame_id="hand")
            names = [J[i] for i in order] + (["wrist"] if k == 3 else [])
            pos = np.concatenate([q[k, order], [0.0] if k == 3 else []])
            msg = T["sensor_msgs/msg/JointState"](header=header, name=names, position=pos,
                                                  velocity=np.zeros(0), effort=np.zeros(0))
            w.write(conn, ns, store.serialize_ros1(msg, "sensor_msgs/msg/JointState"))
    got, _ = run_ingest(tmp_path, str(path), "--rate", "20")
    assert np.allclose(got[0].q, q, atol=1e-12)


def test_mcap_fast_scan_equals_the_rosbags_decoder(tmp_path, monkeypatch):
    import ks_cli.demos.rosbag as rb

    demos = [demo("first", 2.0, 200.0), demo("second", 1.5, 200.0, phases=False)]
    path = write_bag(tmp_path / "b", demos, ros=2, storage="mcap")
    fast = rb.read_bag(path)
    monkeypatch.setattr(rb, "_read_mcap_fast", lambda *a, **k: None)
    slow = rb.read_bag(path)
    monkeypatch.setattr(rb, "_fast_joint_states", lambda *a, **k: None)
    slowest = rb.read_bag(path)
    for a, b, c in zip(fast, slow, slowest):
        assert a.name == b.name == c.name and a.phases == b.phases == c.phases and a.object == b.object
        assert np.array_equal(a.t, b.t) and np.array_equal(a.q, b.q)
        assert np.array_equal(a.t, c.t) and np.array_equal(a.q, c.q)


def test_unnamed_columns_match_by_position_or_are_refused(tmp_path, capsys):
    import h5py

    t = np.arange(20) / 10.0
    good, bad = tmp_path / "unnamed.h5", tmp_path / "seven.h5"
    with h5py.File(good, "w") as fh:
        fh.create_dataset("data/demo_0/obs/qpos", data=signal(t))
    with h5py.File(bad, "w") as fh:
        fh.create_dataset("data/demo_0/obs/qpos", data=np.column_stack([signal(t), t]))
    got, _ = run_ingest(tmp_path, str(good), "--rate", "10")
    assert np.allclose(got[0].q, signal(got[0].t), atol=1e-3)
    assert main(["ingest", str(bad), "--rate", "10", "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "7 unnamed joint columns" in err
