"""Cloud readers (issue 4): every format on files the tests write, NaN handling, extrinsics, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ks_cli._o3d import o3d
from ks_cli.errors import KsError
from ks_cli.perception.io import read_cloud, read_extrinsic, read_intrinsics, read_pcd_field
from ks_cli.sim.camera import Intrinsics, depth_to_points


@pytest.fixture()
def cloud():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (500, 3))
    return pts


def _with_nans(pts):
    out = pts.copy()
    out[::10] = np.nan
    out[5, 2] = np.inf
    return out, int(np.count_nonzero(~np.all(np.isfinite(out), axis=1)))


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
def test_open3d_formats_keep_then_drop_nans(tmp_path, cloud, suffix):
    pts, n_bad = _with_nans(cloud)
    path = tmp_path / f"c{suffix}"
    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)),
                             write_ascii=suffix == ".pcd")
    c = read_cloud(path)
    assert c.n_input_points == len(pts) and c.n_dropped_invalid == n_bad
    assert np.allclose(c.points, pts[np.all(np.isfinite(pts), axis=1)], atol=1e-6)


def test_text_and_numpy_formats(tmp_path, cloud):
    pts, n_bad = _with_nans(cloud)
    np.savetxt(tmp_path / "c.xyz", pts)
    np.save(tmp_path / "c.npy", pts)
    np.save(tmp_path / "org.npy", pts[:480].reshape(24, 20, 3))
    np.savez(tmp_path / "c.npz", points=pts)
    for name in ("c.xyz", "c.npy", "c.npz"):
        c = read_cloud(tmp_path / name)
        assert c.n_input_points == len(pts) and c.n_dropped_invalid == n_bad, name
        assert np.allclose(c.points, pts[np.all(np.isfinite(pts), axis=1)])
    c = read_cloud(tmp_path / "org.npy")
    assert c.n_input_points == 480 and c.format == "npy-organised"


def test_depth_png_and_npy_with_intrinsics(tmp_path):
    intr = Intrinsics().scaled(0.1)
    depth = np.full((intr.height, intr.width), 0.8)
    depth[:5] = 0.0  # no return
    mm = np.round(depth * 1000).astype(np.uint16)
    o3d.io.write_image(str(tmp_path / "d.png"), o3d.geometry.Image(mm))
    js = tmp_path / "intr.json"
    js.write_text(json.dumps({**intr.to_dict(), "depth_scale": 1000}))
    c = read_cloud(tmp_path / "d.png", intrinsics=js)
    assert c.n_input_points == depth.size and c.n_dropped_invalid == 5 * intr.width
    assert np.allclose(c.points, depth_to_points(depth, intr), atol=1e-9)
    np.save(tmp_path / "d.npy", np.where(depth > 0, depth, np.nan))
    c2 = read_cloud(tmp_path / "d.npy", intrinsics=js)
    assert np.allclose(c2.points, c.points)
    # Open3D-style intrinsics JSON
    o3d_json = tmp_path / "o3d.json"
    K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1]])
    o3d_json.write_text(json.dumps({"width": intr.width, "height": intr.height,
                                    "intrinsic_matrix": K.T.ravel().tolist()}))
    assert read_intrinsics(o3d_json)[0] == intr
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**intr.to_dict(), "width": intr.width + 1}))
    with pytest.raises(KsError, match="intrinsics say"):
        read_cloud(tmp_path / "d.png", intrinsics=bad)
    with pytest.raises(KsError, match="intrinsics"):
        read_cloud(tmp_path / "d.png")


def _pointcloud2(typestore, pts, frame="camera_depth_optical_frame", stamp=0):
    msg_t = typestore.types["sensor_msgs/msg/PointCloud2"]
    field_t = typestore.types["sensor_msgs/msg/PointField"]
    header_t = typestore.types["std_msgs/msg/Header"]
    time_t = typestore.types["builtin_interfaces/msg/Time"]
    data = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    data["x"], data["y"], data["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    fields = [field_t(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "intensity"))]
    extra = {"seq": stamp} if "seq" in header_t.__dataclass_fields__ else {}  # ROS 1 headers have a sequence number
    header = header_t(stamp=time_t(sec=stamp, nanosec=0), frame_id=frame, **extra)
    return msg_t(header=header, height=1, width=len(pts),
                 fields=fields, is_bigendian=False, point_step=16, row_step=16 * len(pts),
                 data=np.frombuffer(data.tobytes(), dtype=np.uint8), is_dense=False)


def test_pointcloud2_from_ros2_and_ros1_bags(tmp_path, cloud):
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    pts, n_bad = _with_nans(cloud.astype(np.float32).astype(np.float64))
    ts2 = get_typestore(Stores.ROS2_HUMBLE)
    bag2 = tmp_path / "bag2"
    with Writer2(bag2, version=9) as w:
        conn = w.add_connection("/camera/depth/points", "sensor_msgs/msg/PointCloud2", typestore=ts2)
        for i in range(3):
            msg = _pointcloud2(ts2, pts + i, stamp=i)
            w.write(conn, i * 1_000_000, ts2.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    c = read_cloud(bag2, frame_index=2)
    assert c.n_input_points == len(pts) and c.n_dropped_invalid == n_bad
    assert np.allclose(c.points, pts[np.all(np.isfinite(pts), axis=1)] + 2, atol=1e-5)
    assert c.frame_id == "camera_depth_optical_frame"
    with pytest.raises(KsError, match="out of range"):
        read_cloud(bag2, frame_index=5)
    with pytest.raises(KsError, match="no PointCloud2"):
        read_cloud(bag2, topic="/nope")

    ts1 = get_typestore(Stores.ROS1_NOETIC)
    bag1 = tmp_path / "c.bag"
    with Writer1(bag1) as w:
        conn = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts1)
        w.write(conn, 1_000_000, ts1.serialize_ros1(_pointcloud2(ts1, pts), "sensor_msgs/msg/PointCloud2"))
    c1 = read_cloud(bag1, topic="/points")
    assert np.allclose(c1.points, pts[np.all(np.isfinite(pts), axis=1)], atol=1e-5)


def test_extrinsic_files(tmp_path):
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 1.3]
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    np.save(tmp_path / "T.npy", T)
    (tmp_path / "T.json").write_text(json.dumps(T.tolist()))
    (tmp_path / "Tm.json").write_text(json.dumps({"matrix": T.tolist()}))
    (tmp_path / "Tq.json").write_text(json.dumps({"translation": [0.1, 0.2, 1.3],
                                                  "quat_wxyz": [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]}))
    for name in ("T.npy", "T.json", "Tm.json", "Tq.json"):
        assert np.allclose(read_extrinsic(tmp_path / name), T, atol=1e-12), name
    S = T.copy()
    S[:3, :3] *= 2.0
    (tmp_path / "S.json").write_text(json.dumps(S.tolist()))
    with pytest.raises(KsError, match="S.json.*not a rigid transform"):
        read_extrinsic(tmp_path / "S.json")


def test_reader_errors(tmp_path):
    with pytest.raises(KsError, match="no such file"):
        read_cloud(tmp_path / "missing.pcd")
    (tmp_path / "empty.pcd").write_bytes(b"")
    with pytest.raises(KsError, match="empty"):
        read_cloud(tmp_path / "empty.pcd")
    (tmp_path / "junk.ply").write_text("hello")
    with pytest.raises(KsError, match="not a PLY"):
        read_cloud(tmp_path / "junk.ply")
    (tmp_path / "junk.npy").write_text("hello")
    with pytest.raises(KsError, match="numpy"):
        read_cloud(tmp_path / "junk.npy")
    (tmp_path / "c.foo").write_text("1 2 3")
    with pytest.raises(KsError, match="unknown cloud format"):
        read_cloud(tmp_path / "c.foo")
    (tmp_path / "two.xyz").write_text("1 2\n3 4\n")
    with pytest.raises(KsError, match="3 columns"):
        read_cloud(tmp_path / "two.xyz")


def test_pcd_extra_field(tmp_path):
    pts = np.random.default_rng(1).uniform(0, 1, (20, 3)).astype(np.float32)
    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts))
    t.point["label"] = o3d.core.Tensor(np.arange(20, dtype=np.uint32).reshape(-1, 1))
    o3d.t.io.write_point_cloud(str(tmp_path / "l.pcd"), t)
    assert np.array_equal(read_pcd_field(tmp_path / "l.pcd", "label"), np.arange(20))
    with pytest.raises(KsError, match="no per-point field"):
        read_pcd_field(tmp_path / "l.pcd", "nope")
