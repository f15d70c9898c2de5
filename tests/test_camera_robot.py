"""The depth camera sees the robot (self-occlusion) unless told to leave it out."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ks_cli.config import load_hand
from ks_cli.sim.camera import SCENE_ONLY, SEE_ALL, DepthCamera, DepthNoise, Intrinsics, look_at
from ks_cli.sim.mjcf import MjcfFragment
from ks_cli.sim.robot_handles import build_robot


@pytest.fixture(scope="module")
def world():
    """The hand alone, palm 0.25 m below a downward camera, above a 1.2 m box that fills the view."""
    hand = load_hand()
    box = MjcfFragment(worldbody='<body name="box" pos="0 0 0.05"><geom name="box_g0" type="box" '
                                 'size="0.60 0.60 0.05"/></body>')
    model, data, H = build_robot(hand, [box], arm=False, base_pos=(0.0, 0.0, 0.45))
    return model, data, H


def _camera(model, groups):
    return DepthCamera(model, Intrinsics().scaled(0.25), look_at((0.0, 0.0, 0.70), (0.0, 0.0, 0.0), up=(0, 1, 0)),
                       DepthNoise.none(), geomgroup=groups)


def test_the_camera_sees_the_hand_and_the_hand_occludes_the_box(world):
    model, data, H = world
    assert DepthCamera.__init__.__defaults__[-1] == SEE_ALL   # task worlds: the robot is visible
    box = model.geom("box_g0").id
    depth_all, gid_all = _camera(model, SEE_ALL).render(data)
    depth_scene, gid_scene = _camera(model, SCENE_ONLY).render(data)
    on_hand = np.isin(gid_all, H.hand_geoms)
    assert on_hand.sum() > 100                               # the hand is in the image ...
    assert not np.isin(gid_scene, H.robot_geoms).any()       # ... and not when it is left out
    # self-occlusion, pixel by pixel: where the hand is seen, the box is seen without it, at the
    # box top's depth (0.60 m), farther than the hand (palm at 0.25 m); everywhere else the
    # two images are identical
    assert np.all(gid_scene[on_hand] == box)
    np.testing.assert_allclose(depth_scene[on_hand], 0.60, atol=1e-6)
    assert np.all(depth_all[on_hand] < 0.35)
    np.testing.assert_array_equal(gid_all[~on_hand], gid_scene[~on_hand])
    np.testing.assert_array_equal(depth_all[~on_hand], depth_scene[~on_hand])
    # the cloud carries the hand's points at their depth
    pts, gid = _camera(model, SEE_ALL).capture(data)
    z = pts[np.isin(gid, H.hand_geoms), 2]
    assert z.size == on_hand.sum() and z.min() > 0.35 and z.max() < 0.60


@pytest.mark.parametrize("threads", [2, 3])
def test_ray_casting_in_threads_gives_the_same_image(world, threads):
    """The rows cast in parallel blocks (each on its own copy of the data) give the one-thread
    image bit for bit: depth, geom ids and the hit normals, noise drawn from the same seed."""
    model, data, H = world
    pose = look_at((0.05, -0.02, 0.70), (0.0, 0.01, 0.0), up=(0, 1, 0))
    one = DepthCamera(model, Intrinsics().scaled(0.25), pose, DepthNoise(), seed=3, threads=1)
    many = DepthCamera(model, Intrinsics().scaled(0.25), pose, DepthNoise(), seed=3, threads=threads)
    for _ in range(2):   # twice: the copies are reused, and the noise streams stay in step
        d1, g1 = one.render(data)
        dk, gk = many.render(data)
        assert np.array_equal(d1, dk) and np.array_equal(g1, gk)
        assert np.array_equal(one._rays(1).normal, many._rays(1).normal)
        assert (d1 > 0).sum() > 1000
    assert len(many._copies) == threads - 1


def test_camera_threads_must_be_positive(world):
    with pytest.raises(ValueError, match="threads"):
        DepthCamera(world[0], threads=0)


def _tabletop(seed: int) -> tuple:
    """A random three-object tabletop scene (`random_scene` of ``seed``), forward-computed: its
    `SceneConfig`, the camera pose, the model and the data."""
    from ks_cli.sim.scene_render import SceneConfig, random_scene
    from ks_cli.sim.tabletop import build_world_xml

    cfg = SceneConfig(n_objects=(3, 3))
    placements, pose = random_scene(np.random.default_rng(seed), cfg)
    model = mujoco.MjModel.from_xml_string(build_world_xml(placements, []))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return cfg, pose, model, data


def test_strided_capture_casts_exactly_the_pixels_the_decimation_keeps():
    """``capture_organised(data, stride=2)`` casts every 2nd pixel per axis: without noise they are
    the full capture's pixels bit for bit, the others NaN, and `perceive` with stride 2 finds the
    same objects in both."""
    from ks_cli.perception.pipeline import PerceptionParams, perceive
    cfg, pose, model, data = _tabletop(seed=2)
    cam = DepthCamera(model, cfg.intrinsics, pose, DepthNoise.none(), seed=0)
    full, gfull = cam.capture_organised(data)
    half, ghalf = cam.capture_organised(data, stride=2)
    assert half.shape == full.shape and ghalf.shape == gfull.shape
    np.testing.assert_array_equal(half[::2, ::2], full[::2, ::2])
    np.testing.assert_array_equal(ghalf[::2, ::2], gfull[::2, ::2])
    mask = np.ones(full.shape[:2], dtype=bool)
    mask[::2, ::2] = False
    assert np.isnan(half[mask]).all() and (ghalf[mask] == -1).all()
    params = PerceptionParams(stride=2)
    a, b = perceive(full, params, viewpoint=pose[:3, 3]), perceive(half, params, viewpoint=pose[:3, 3])
    assert len(a.objects) == len(b.objects) == 3
    for oa, ob in zip(a.objects, b.objects):
        np.testing.assert_array_equal(oa.centroid, ob.centroid)
    with pytest.raises(ValueError):
        cam.capture_organised(data, stride=0)


@pytest.mark.parametrize("stride", [2, 3])
def test_the_cast_pixels_alone_perceive_as_the_full_image(stride):
    """`organised_points` (a task's frame) is the grid of the pixels `capture_organised` casts, bit
    for bit, at 1/stride^2 of the image's memory; `perceive` of it with ``decimated=True`` gives what
    `perceive` of the full image gives at that stride (planes, objects, their points and poses; a
    pixel's weight of stride^2 in the cluster sizes), with the counts of the grid it was given."""
    from ks_cli.perception.pipeline import PerceptionParams, perceive
    cfg, pose, model, data = _tabletop(seed=3)
    noisy = DepthNoise()   # the default sensor noise: both captures draw the same noise from seed 4
    full, _ = DepthCamera(model, cfg.intrinsics, pose, noisy, seed=4).capture_organised(data, stride)
    grid = DepthCamera(model, cfg.intrinsics, pose, noisy, seed=4).organised_points(data, stride)
    H, W = cfg.intrinsics.height, cfg.intrinsics.width
    assert grid.shape == (-(-H // stride), -(-W // stride), 3)
    np.testing.assert_array_equal(grid, full[::stride, ::stride])
    params = PerceptionParams(stride=stride)
    a = perceive(full, params, viewpoint=pose[:3, 3])
    b = perceive(grid, params, viewpoint=pose[:3, 3], decimated=True)
    assert len(a.objects) == len(b.objects) >= 2
    np.testing.assert_array_equal(a.cloud, b.cloud)
    np.testing.assert_array_equal(a.cluster_labels, b.cluster_labels)
    for pa, pb in zip(a.planes, b.planes):
        np.testing.assert_array_equal(pa.coefficients, pb.coefficients)
    for oa, ob in zip(a.objects, b.objects):
        assert oa.label == ob.label and oa.support == ob.support
        np.testing.assert_array_equal(oa.points, ob.points)
        np.testing.assert_array_equal(oa.centroid, ob.centroid)
        np.testing.assert_array_equal(oa.extent, ob.extent)
    assert b.n_input_points == grid.shape[0] * grid.shape[1] and a.n_input_points == H * W
    assert b.n_dropped_invalid == int(np.isnan(grid[..., 0]).sum())
    # the grid's own instance mask: the full image's at the cast pixels
    np.testing.assert_array_equal(b.point_labels().reshape(grid.shape[:2]),
                                  a.point_labels().reshape(H, W)[::stride, ::stride])


@pytest.mark.parametrize("scale", [1.0, 0.5, 1.5])
def test_strided_rays_are_the_full_images_rays_and_the_corner_bounds_the_reach(scale):
    """The camera builds only the rays it casts: at every stride they are the full image's rays,
    unit rays and axis cosines of those pixels, bit for bit, and the smallest axis cosine (the
    cast's cutoff) read at the four corners is the whole image's."""
    from ks_cli.sim.camera import _ray_grid
    from ks_cli.world.camera import pixel_rays

    intr = Intrinsics() if scale == 1.0 else Intrinsics().scaled(scale)
    full = pixel_rays(intr)
    norm = np.linalg.norm(full, axis=1)
    unit, cos = full / norm[:, None], 1.0 / norm
    for stride in (1, 2, 3, 4):
        rows, cols = np.arange(0, intr.height, stride), np.arange(0, intr.width, stride)
        idx = (rows[:, None] * intr.width + cols[None, :]).ravel()
        r, u, c = _ray_grid(intr, rows, cols)
        np.testing.assert_array_equal(r, full[idx])
        np.testing.assert_array_equal(u, unit[idx])
        np.testing.assert_array_equal(c, cos[idx])
    corners = _ray_grid(intr, np.array([0, intr.height - 1]), np.array([0, intr.width - 1]))[2]
    assert corners.min() == cos.min()


def _reference_depth_noise(dist, geomid, cos, dirs, normals, nz: DepthNoise, rng, H: int, W: int):
    """`DepthNoise` applied to the rays' results in numpy's array form, step by step (the compiled
    `ks_cli.sim.camera._depth_image` must give its bits), the draws in the camera's order."""
    hit = (geomid >= 0) & (dist >= 0)
    z = np.where(hit, dist * cos, 0.0)
    gid = np.where(hit, geomid, -1).astype(np.int64)
    valid = (z > 0) & (z >= nz.min_range) & (z <= nz.max_range)
    if nz.max_incidence_deg < 90.0:
        valid &= np.abs(np.einsum("ij,ij->i", normals, dirs)) >= np.cos(np.radians(nz.max_incidence_deg))
    if nz.edge_dropout > 0 and nz.edge_jump < 1e8:
        img = np.where(valid, z, 0.0).reshape(H, W)
        jump = np.zeros((H, W), dtype=bool)
        thr = nz.edge_jump * np.maximum(img, 1e-6)
        ex = np.abs(np.diff(img, axis=1)) > np.minimum(thr[:, 1:], thr[:, :-1])
        ey = np.abs(np.diff(img, axis=0)) > np.minimum(thr[1:, :], thr[:-1, :])
        jump[:, 1:] |= ex
        jump[:, :-1] |= ex
        jump[1:, :] |= ey
        jump[:-1, :] |= ey
        valid &= ~(jump.ravel() & (rng.random(H * W) < nz.edge_dropout))
    if nz.random_dropout > 0:
        valid &= rng.random(H * W) >= nz.random_dropout
    if nz.sigma0 > 0 or nz.sigma_z2 > 0:
        z = z + (nz.sigma0 + nz.sigma_z2 * z ** 2) * rng.standard_normal(z.shape)
    if nz.quantisation > 0:
        z = np.round(z / nz.quantisation) * nz.quantisation
    z = np.where(valid & (z > 0), z, 0.0)
    return z, np.where(z > 0, gid, -1)


@pytest.mark.parametrize("noise", [DepthNoise(), DepthNoise.none(), DepthNoise(max_incidence_deg=60.0, edge_jump=0.01,
                                   edge_dropout=0.9, random_dropout=0.05, quantisation=0.004),
                                   DepthNoise(sigma0=0.0, sigma_z2=0.0, edge_dropout=0.0, min_range=0.5)])
@pytest.mark.parametrize("stride", [1, 3])
def test_the_compiled_depth_noise_is_the_numpy_form(world, noise, stride):
    """A render's depth and geom ids equal the numpy form of `DepthNoise` on the same rays' results
    and the same draws, bit for bit, with and without each of its steps."""
    model, data, H = world
    pose = look_at((0.05, -0.02, 0.70), (0.0, 0.01, 0.0), up=(0, 1, 0))
    cam = DepthCamera(model, Intrinsics().scaled(0.25), pose, noise, seed=9)
    z, gid = cam.render(data, stride)
    rs = cam._rays(stride)
    dirs = (rs.grid.unit @ np.ascontiguousarray(pose[:3, :3].T))
    want_z, want_gid = _reference_depth_noise(rs.dist, rs.geomid, rs.grid.cos, dirs, rs.normal.reshape(-1, 3), noise,
                                              np.random.default_rng(9), rs.h, rs.w)
    assert 0 < (want_z > 0).sum() < want_z.size or noise == DepthNoise.none()
    np.testing.assert_array_equal(z.ravel(), want_z)
    np.testing.assert_array_equal(gid.ravel(), want_gid)
