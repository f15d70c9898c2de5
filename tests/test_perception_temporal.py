"""Camera-rate streams: the previous frame's split reused for unchanged clusters
(`ks_cli.perception.temporal`): known answers on synthetic clusters, the pipeline's stream on a
stacked-box tabletop, and a noisy stream of the real cluttered mOSD test55 (skipped without
../shared/real_clouds/)."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.perception.pipeline import PerceptionParams, perceive
from ks_cli.perception.temporal import cell_keys, remember, reuse_split


def _blob(rng, centre, n=600, r=0.03):
    d = rng.normal(size=(n, 3))
    return np.asarray(centre) + r * d / np.linalg.norm(d, axis=1, keepdims=True)


def _voxels(points, voxel):
    """One point per occupied cell (its first point), as the pipeline's voxel grid gives."""
    _, first = np.unique(cell_keys(points, voxel), return_index=True)
    return points[np.sort(first)]


def test_cell_keys_are_the_frame_anchored_cells():
    voxel = 0.004
    p = np.array([[0.0, 0.0, 0.0], [0.0039, 0.0, 0.0], [0.0041, 0.0, 0.0], [-0.0001, 0.0, 0.0], [1.0, -2.0, 3.0]])
    k = cell_keys(p, voxel)
    assert k[0] == k[1] != k[2] and k[3] != k[0] and len(set(k.tolist())) == 4
    q = p + np.array([voxel, 0.0, 0.0])          # one cell along x: the keys move by one x step
    assert ((cell_keys(q, voxel) - k) == 1 << 42).all()


def test_unchanged_clusters_take_the_previous_objects_and_changed_ones_are_split_again():
    rng = np.random.default_rng(0)
    voxel = 0.004
    a, b = _voxels(_blob(rng, (0.0, 0.0, 0.5)), voxel), _voxels(_blob(rng, (0.2, 0.0, 0.5)), voxel)
    pts = np.concatenate([a, b])
    clusters = np.r_[np.zeros(len(a), int), np.ones(len(b), int)]
    # the previous frame split cluster 0 into two objects (x < 0 / x >= 0) and kept cluster 1 whole
    pieces = np.where(clusters == 0, np.where(pts[:, 0] < 0, 0, 1), 2)
    memory = remember(pts, clusters, pieces, voxel)
    # the next frame: the same surfaces with sub-millimetre noise
    nxt = pts + rng.normal(0.0, 0.0007, pts.shape)
    got, fresh = reuse_split(nxt, clusters, memory)
    assert not fresh.any()
    agree = np.mean(got == pieces)
    assert agree >= 0.97   # a point moved across a cell border may take its neighbour cell's object
    assert set(np.unique(got[clusters == 1])) == {2}
    # an object added against cluster 0 (its cluster grows by half): cluster 0 is split anew, 1 kept
    extra = _voxels(_blob(rng, (-0.05, 0.0, 0.5), n=400, r=0.02), voxel)
    grown = np.concatenate([nxt, extra])
    cl2 = np.r_[clusters, np.zeros(len(extra), int)]
    got2, fresh2 = reuse_split(grown, cl2, memory)
    assert fresh2.tolist() == [True, False]
    assert (got2[cl2 == 0] == -1).all() and (got2[cl2 == 1] == 2).all()
    # a cluster that moved by 5 cm: no cell in common, split anew
    moved = pts + np.where(clusters[:, None] == 1, 0.05, 0.0)
    assert reuse_split(moved, clusters, memory)[1].tolist() == [False, True]
    # points in no cluster stay out
    cl3 = clusters.copy()
    cl3[:10] = -1
    got3, _ = reuse_split(pts, cl3, memory)
    assert (got3[:10] == -1).all()


def test_two_clusters_that_were_one_are_split_again():
    rng = np.random.default_rng(1)
    voxel = 0.004
    a, b = _voxels(_blob(rng, (0.0, 0.0, 0.5)), voxel), _voxels(_blob(rng, (0.2, 0.0, 0.5)), voxel)
    pts = np.concatenate([a, b])
    one = np.zeros(len(pts), int)                   # the previous frame saw them as one cluster
    memory = remember(pts, one, one.copy(), voxel)
    two = np.r_[np.zeros(len(a), int), np.ones(len(b), int)]
    _, fresh = reuse_split(pts, two, memory)
    assert fresh.all()                              # neither matches the previous cluster's size


def _stack(rng, shift=(0.0, 0.0, 0.0)):
    from tests.test_perception_split import _box_surface

    s = np.asarray(shift)
    xy = rng.uniform(-0.4, 0.4, size=(30000, 2))
    table = np.c_[xy + [0.06, 0.0], rng.normal(0, 0.001, 30000)]
    lower = _box_surface((0.0, -0.06, 0.0), (0.12, 0.06, 0.06), skip_top_inside=((0.03, -0.03), (0.09, 0.03))) + s
    upper = _box_surface((0.03, -0.03, 0.06), (0.09, 0.03, 0.12)) + s
    other = _box_surface((-0.25, 0.15, 0.0), (-0.17, 0.23, 0.05))
    pts = np.concatenate([table, lower, upper, other])
    return pts + rng.normal(0.0, 0.0008, pts.shape)


def test_a_stream_reuses_the_split_of_unchanged_clusters_with_the_same_objects():
    rng = np.random.default_rng(2)
    params = PerceptionParams()
    vp = np.array([0.6, 0.0, 0.6])
    first = perceive(_stack(rng), params, viewpoint=vp)
    assert first.n_splits_reused == 0 and len(first.objects) == 3   # the stack split in two, and the lone box
    nxt = _stack(rng)                                                # the next frame: fresh noise
    steady = perceive(nxt, params, viewpoint=vp, previous=first)
    cold = perceive(nxt, params, viewpoint=vp)
    assert steady.n_splits_reused == 2
    # the objects of the first frame's split (a fresh split of each frame moves the crease by a few
    # points with the noise: 308 / 1105 points, then 376 / 1042, for the stack's two boxes)
    assert sorted(o.n_points for o in steady.objects) == pytest.approx(sorted(o.n_points for o in first.objects), rel=0.05)
    for o in steady.objects:   # where a fresh split of this frame puts them
        assert min(np.linalg.norm(o.centroid - c.centroid) for c in cold.objects) < 0.01
    # an object carried over whose points did not move keeps its pose: the same pose object as
    # one of the previous frame's (the pose fit of a static object differs only by the noise)
    assert steady.n_poses_reused >= 1
    kept = [o for o in steady.objects if any(o.centroid is p.centroid for p in first.objects)]
    assert len(kept) == steady.n_poses_reused
    # the stack pushed 3 cm: its cluster is split anew, the lone box keeps its split; the pushed
    # boxes get fresh poses where they are now
    pushed = perceive(_stack(rng, shift=(0.03, 0.0, 0.0)), params, viewpoint=vp, previous=steady)
    assert pushed.n_splits_reused == 1 and len(pushed.objects) == 3
    assert pushed.n_poses_reused <= 1
    fresh = perceive(_stack(rng, shift=(0.03, 0.0, 0.0)), params, viewpoint=vp)
    for o in pushed.objects:
        assert min(np.linalg.norm(o.centroid - c.centroid) for c in fresh.objects) < 0.01
    off = perceive(nxt, PerceptionParams(reuse_split=False), viewpoint=vp, previous=first)
    assert off.n_splits_reused == 0


def test_a_noisy_stream_of_the_cluttered_mosd_scene_keeps_the_iou_target(real_clouds_dir):
    """mOSD test55 (14 objects in clutter) as a stream: the recorded frame, then frames with fresh
    depth noise of the camera model (`ks_cli.world.camera.next_frame`: 0.5 mm + 1.5 mm/m^2 z^2
    along the ray, 1 mm depth steps, 0.2 % dropout). Most clusters keep their split, and >= 80 %
    of the objects stay at IoU >= 0.5."""
    from ks_cli.perception.io import read_cloud, read_pcd_field
    from ks_cli.world.camera import DepthNoise, next_frame

    path = real_clouds_dir / "mosd_test55.pcd"
    org = read_cloud(path).organised()
    truth = read_pcd_field(path, "label").astype(np.int64)
    obj = np.where(truth >= 10, truth // 10, 0)
    nz = DepthNoise()
    rng = np.random.default_rng(3)
    params = PerceptionParams(up=None)
    res = perceive(org, params)
    for _ in range(4):
        res = perceive(next_frame(org, nz, rng), params, previous=res)
        assert res.n_splits_reused >= 0.8 * int(res.split_memory.sizes.size)
    labels = res.point_labels()
    ious = []
    for k in np.unique(obj[obj > 0]):
        t = obj == k
        cands = [j for j in np.unique(labels[t]) if j >= 0]
        ious.append(max(((labels == j) & t).sum() / ((labels == j) | t).sum() for j in cands) if cands else 0.0)
    assert np.mean(np.asarray(ious) >= 0.5) >= 0.8


def test_next_frame_moves_each_pixel_along_its_ray_by_the_noise_model():
    from ks_cli.world.camera import DepthNoise, next_frame

    rng = np.random.default_rng(4)
    H, W = 60, 80
    X, Y = np.meshgrid(np.linspace(-0.4, 0.4, W), np.linspace(-0.3, 0.3, H))
    d = np.stack([X, Y, np.ones((H, W))], axis=-1)
    org = d * 1.2                                   # a wall 1.2 m away
    org[0, 0] = np.nan
    nz = DepthNoise(quantisation=0.0, random_dropout=0.0)
    out = next_frame(org, nz, rng)
    ok = np.isfinite(out[..., 2])
    assert not ok[0, 0] and ok.sum() == H * W - 1
    # along the ray: the direction is kept
    u = org[ok] / np.linalg.norm(org[ok], axis=1, keepdims=True)
    v = out[ok] / np.linalg.norm(out[ok], axis=1, keepdims=True)
    np.testing.assert_allclose(u, v, atol=1e-12)
    dz = out[..., 2][ok] - 1.2
    assert abs(dz.std() - (nz.sigma0 + nz.sigma_z2 * 1.44)) < 0.1 * (nz.sigma0 + nz.sigma_z2 * 1.44)
    q = next_frame(org, DepthNoise(random_dropout=0.2), np.random.default_rng(5))
    assert 0.15 < np.isnan(q[..., 2]).mean() < 0.25
    z = q[..., 2][np.isfinite(q[..., 2])]
    np.testing.assert_allclose(z, np.round(z / 0.001) * 0.001, atol=1e-9)   # quantised depth
    with pytest.raises(ValueError):
        next_frame(org.reshape(-1, 3), nz, rng)


def test_a_carried_object_never_spans_two_clusters():
    """Two clusters 1.5 voxels apart: noisy cells of one find the other's cells among their
    neighbours, but every point keeps an object of its own cluster."""
    rng = np.random.default_rng(6)
    voxel = 0.004
    a = _voxels(_blob(rng, (0.0, 0.0, 0.5), r=0.02), voxel)
    b = _voxels(_blob(rng, (0.046, 0.0, 0.5), r=0.02), voxel)   # 6 mm gap: neighbour cells across it
    pts = np.concatenate([a, b])
    clusters = np.r_[np.zeros(len(a), int), np.ones(len(b), int)]
    memory = remember(pts, clusters, clusters.copy(), voxel)     # one object per cluster
    got, fresh = reuse_split(pts + rng.normal(0.0, 0.0015, pts.shape), clusters, memory)
    assert not fresh.any()
    assert set(np.unique(got[clusters == 0])) <= {0, -1} and set(np.unique(got[clusters == 1])) <= {1, -1}
    assert (got >= 0).mean() > 0.99
