"""The control step's small compiled helpers equal the numpy forms they replace: bit for bit where they
are element-wise arithmetic, to round-off (`LIBRARY_TOL`) where they call LAPACK and BLAS. Numba's
``np.linalg.svd`` and ``np.dot`` call the same routines as numpy's, from SciPy's OpenBLAS build rather
than numpy's; on the locked stack here they give numpy's bits (the episodes are identical bit for bit),
but another CPU's OpenBLAS kernels, or another pair of OpenBLAS versions, may round the two differently."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.control.grasp import grasp_matrix, skew
from ks_cli.control.ik import largest_change, same_pose
from ks_cli.sim.mechanics import BreakageMonitor
from ks_cli.sim.monitors import _sane_state
from ks_cli.sim.robot_handles import _clip_currents
from ks_cli.sim.rows import as_rows

#: Compiled against numpy's library calls: the same routines, possibly other kernels (module docstring).
LIBRARY_TOL = dict(rtol=1e-12, atol=1e-14)


def test_as_rows_slices_progressions() -> None:
    assert as_rows(np.array([3, 4, 5, 6])) == slice(3, 7, 1)
    assert as_rows(np.array([28, 31, 34, 37, 40])) == slice(28, 41, 3)
    assert as_rows(np.array([9])) == slice(9, 10, 1)
    assert as_rows(np.array([], dtype=int)) == slice(0, 0)
    for ids in ([14, 15, 17, 19], [5, 3, 1], [2, 2, 2]):
        assert isinstance(as_rows(np.array(ids)), np.ndarray)
    values = np.arange(60.0).reshape(20, 3)
    for ids in ([3, 4, 5], [1, 4, 7, 10], [0, 2, 3]):
        np.testing.assert_array_equal(values[as_rows(np.array(ids))], values[ids])


def test_same_pose_and_largest_change_match_numpy() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        p, R = rng.normal(size=3), rng.normal(size=(3, 3))
        p2, R2 = p.copy(), R.copy()
        if rng.random() < 0.5:
            (p2 if rng.random() < 0.5 else R2).flat[0] += 1e-15 * rng.choice([1, 1e3])
        expected = np.array_equal(p, p2) and np.array_equal(R, R2)
        assert same_pose(p, R, p2, R2) == expected
        q, q2 = rng.normal(size=7), rng.normal(size=7)
        assert largest_change(q2, q) == float(np.abs(q2 - q).max())
    nan = np.full(3, np.nan)
    assert not same_pose(nan, np.eye(3), nan, np.eye(3))   # as np.array_equal: NaN is never equal
    assert largest_change(np.array([0.0, np.nan]), np.zeros(2)) == np.inf   # NaN: never settled


def test_grasp_matrix_equals_its_block_definition() -> None:
    rng = np.random.default_rng(4)
    pts, o = rng.normal(size=(3, 3)), rng.normal(size=3)
    ref = np.zeros((6, 9))
    for i in range(3):
        ref[:3, 3 * i:3 * i + 3] = np.eye(3)
        ref[3:, 3 * i:3 * i + 3] = skew(pts[i] - o)
    np.testing.assert_array_equal(grasp_matrix(pts, o), ref)


def test_current_clip_refuses_non_finite_and_equals_numpy() -> None:
    """The clipped currents go to the actuators' controls; a non-finite current writes no control."""
    limit = np.array([0.5, 1.0, 2.0])
    cur = np.array([-3.0, 0.25, 7.0])
    out = np.full(3, np.nan)
    ctrl, acts = np.full(6, -9.0), np.array([4, 1, 2])
    assert _clip_currents(cur, limit, out, ctrl, acts)
    want = np.minimum(np.maximum(cur, -limit), limit)
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(ctrl, [-9.0, want[1], want[2], -9.0, want[0], -9.0])
    for bad in (np.nan, np.inf, -np.inf):
        before = ctrl.copy()
        assert not _clip_currents(np.array([0.0, 0.1, bad]), limit, np.empty(3), ctrl, acts)
        np.testing.assert_array_equal(ctrl, before)


@pytest.mark.parametrize("case, ok", [((np.zeros(4), np.zeros(3)), True), ((np.zeros(4), np.array([0.0, 1e4, -1e4])), True),
                                      ((np.zeros(4), np.array([0.0, 1.0001e4, 0.0])), False),
                                      ((np.zeros(4), np.array([-2e4, 0.0, 0.0])), False),
                                      ((np.array([0.0, np.nan, 0, 0]), np.zeros(3)), False),
                                      ((np.zeros(4), np.array([np.inf, 0.0, 0.0])), False),
                                      ((np.zeros(4), np.array([np.nan, 0.0, 0.0])), False)])
def test_sane_state(case: tuple, ok: bool) -> None:
    assert _sane_state(case[0], case[1], 1e4) is ok


def test_breakage_filter_is_the_mean_of_its_ring() -> None:
    """The filtered force is numpy's sum of the ring of the last three raw forces (in the ring's
    order) over their number: the arithmetic of ``np.mean`` over that ring."""
    mon = BreakageMonitor.__new__(BreakageMonitor)
    mon.force_limit, mon.window_steps, mon.body = 10.0, 3, 1
    mon.reset()
    rng = np.random.default_rng(5)
    raw = rng.random(40) * rng.choice([1e-3, 1.0, 1e3], 40)
    ring = np.zeros(3)
    for k in range(raw.size):
        ring[k % 3] = raw[k]
        n = min(k + 1, 3)
        assert mon.update(raw[k], 0.001 * k) == float(np.mean(ring[:n]))


def test_balancing_forces_is_numpys_pinv() -> None:
    """`balancing_forces` runs np.linalg.pinv's steps itself, compiled: the same numbers (to the
    libraries' round-off), for full-rank and rank-deficient (two-contact) grasp matrices."""
    from ks_cli.control.grasp import balancing_forces

    rng = np.random.default_rng(6)
    for _ in range(300):
        n = int(rng.integers(2, 6))
        G = grasp_matrix(rng.normal(size=(n, 3)) * 0.03, rng.normal(size=3) * 0.01)
        w = rng.normal(size=6)
        expected = (np.linalg.pinv(G, rcond=1e-6) @ w).reshape(-1, 3)
        np.testing.assert_allclose(balancing_forces(G, w), expected, **LIBRARY_TOL)
    assert balancing_forces(grasp_matrix(np.zeros((0, 3)), np.zeros(3)), np.ones(6)).shape == (0, 3)


def test_held_contact_summary_equals_the_numpy_reductions() -> None:
    """`held_contact_state`'s least margin and slip flag are the numpy reductions of the margins it
    computes (the finite minimum; any below 0, NaN never), its arrays the contact frames, normals and
    points of the per-pad steps, and a pad that presses on nothing is taken at its centre."""
    from ks_cli.control.grasp import friction_margin, to_contact_frames
    from ks_cli.sim.monitors import held_contact_state
    from ks_cli.sim.surface_normals import normals_at

    rng = np.random.default_rng(3)
    gi = np.array([0, 1, 2])
    R_obj, c_obj, size = np.eye(3), np.zeros(3), np.array([0.02, 0.02, 0.025])
    for case in range(30):
        force = rng.normal(size=(5, 3)) * [1.0, 1.0, 3.0]
        if case % 3 == 0:
            force[rng.integers(0, 3)] = 0.0   # a pad pressing on nothing
        point = rng.normal(size=(5, 3)) * 0.02
        centres = rng.normal(size=(5, 3)) * 0.02
        mu = float(rng.uniform(0.1, 1.0))
        out = [np.full((3, 3), np.nan) for _ in range(3)]
        least, slipping, moved = held_contact_state(force, point, gi, centres, R_obj, c_obj, 4, size, c_obj, mu,
                                                    np.eye(3), np.zeros(3), np.zeros(3), *out)
        pressed = np.any(force[gi] != 0.0, axis=1)
        pts = np.where(pressed[:, None], point[gi], centres[gi])
        normals = normals_at(R_obj, c_obj, 4, size, pts, c_obj)
        true = to_contact_frames(force[gi], normals)
        mg = friction_margin(true, mu)
        np.testing.assert_array_equal(out[0], true)
        np.testing.assert_array_equal(out[1], normals)
        np.testing.assert_array_equal(out[2], pts)
        finite = mg[np.isfinite(mg)]
        assert (np.isnan(least) and finite.size == 0) or least == finite.min()
        assert slipping == bool((mg < 0.0).any()) and moved == 0.0


def test_wrench_need_is_the_numpy_composition() -> None:
    """`wrench_need` (one compiled pass, `inertial_squeeze`) equals its numpy composition: the grasp
    matrix, the wrench ``m (a - g)``, ``np.linalg.pinv(G) @ w``, the contact frames towards the
    centre and ``max(|F_t| / (mu (1 - m*)) - F_n)`` at least 0, for 1-5 contacts, coincident ones
    (a rank-deficient G) and no acceleration."""
    from ks_cli.control.grasp import object_wrench, required_normal_force, to_contact_frames
    from ks_cli.control.sensed_contact import wrench_need
    from ks_cli.control.synergy import ObjectPrior

    rng = np.random.default_rng(8)
    for k in range(400):
        n = int(rng.integers(1, 6))
        pads, centre = rng.normal(size=(n, 3)) * 0.03, rng.normal(size=3) * 0.01
        if k % 5 == 0 and n > 1:
            pads[1] = pads[0]
        prior = ObjectPrior(float(rng.uniform(0.003, 0.5)), float(rng.uniform(0.1, 1.0)), 10.0)
        accel = None if k % 3 == 0 else rng.normal(size=3)
        margin = float(rng.uniform(0.0, 0.8))
        fb = (np.linalg.pinv(grasp_matrix(pads, centre), rcond=1e-6) @ object_wrench(prior.mass, accel)).reshape(-1, 3)
        cf = to_contact_frames(fb, centre[None, :] - pads)
        expected = max(float((required_normal_force(cf[:, 1], prior.friction, margin) - cf[:, 0]).max()), 0.0)
        assert wrench_need(pads, centre, prior, accel, margin) == pytest.approx(expected, rel=1e-12, abs=1e-14)
    assert wrench_need(np.zeros((0, 3)), np.zeros(3), ObjectPrior(0.1, 0.5, 10.0), None, 0.5) == 0.0


def _level_by_level(geom, theta):
    """The finger chains as numpy stacked products, level by level (the form the compiled
    `_chain_poses`, `_pad_points` and `_pad_jacobian` replaced): link frames, pad points and the
    pad-point Jacobian (5, 3, J)."""
    import math

    c = geom.link_consts
    depth = np.zeros(len(c.parent), dtype=int)
    for link, up in enumerate(c.parent):
        depth[link] = 0 if up < 0 else depth[up] + 1
    a = (c.coeff * theta[c.actuator]).tolist()
    s = np.array([math.sin(x) for x in a])[:, None, None]
    cm = np.array([1.0 - math.cos(x) for x in a])[:, None, None]
    local = c.rot + s * c.rk + cm * c.rk2
    R, p = np.empty_like(local), np.empty((len(a), 3))
    for d in range(depth.max() + 1):
        idx = np.flatnonzero(depth == d)
        parent = c.parent[idx]
        if d == 0:
            p[idx] = c.pos[idx] + 0.0
            R[idx] = local[idx]
        else:
            p[idx] = p[parent] + np.matmul(R[parent], c.pos[idx][:, :, None])[:, :, 0]
            R[idx] = np.matmul(R[parent], local[idx])
    tips = np.matmul(R[c.last], geom.pad_point[:, :, None])[:, :, 0] + p[c.last]
    w = np.einsum("lij,lj->li", R, c.axis)
    dv = tips[c.finger] - p
    cols = np.stack([w[:, 1] * dv[:, 2] - w[:, 2] * dv[:, 1], w[:, 2] * dv[:, 0] - w[:, 0] * dv[:, 2],
                     w[:, 0] * dv[:, 1] - w[:, 1] * dv[:, 0]], axis=1)
    J = np.zeros((len(tips), theta.size, 3))
    np.add.at(J, (c.finger, c.actuator), c.coeff[:, None] * cols)
    return R, p, tips, J.transpose(0, 2, 1)


def test_finger_chain_kernels_equal_the_stacked_numpy_form() -> None:
    """The compiled chains (link by link, BLAS's gemv / gemm as numpy's ``@``) give the numbers of
    the level-by-level stacked numpy products (to the libraries' round-off): link frames, pad frames
    and the pad-point Jacobian."""
    from ks_cli.config import load_hand
    from ks_cli.control.hand_geometry import hand_geometry
    from ks_cli.control.kinematics import _link_frames, fingertip_frames_jacobian

    hand = load_hand()
    geom = hand_geometry(hand)
    rng = np.random.default_rng(9)
    for i in range(200):
        theta = rng.uniform(hand.lower, hand.upper) * (rng.random(hand.n_joints) > 0.3 * (i % 2))
        R0, p0, tips0, J0 = _level_by_level(geom, theta)
        R, p = _link_frames(geom, theta)
        frames, J = fingertip_frames_jacobian(hand, theta, geom)
        np.testing.assert_allclose(R, R0, **LIBRARY_TOL)
        np.testing.assert_allclose(p, p0, **LIBRARY_TOL)
        np.testing.assert_allclose(frames[:, :3, 3], tips0, **LIBRARY_TOL)
        np.testing.assert_allclose(frames[:, :3, :3], R0[geom.link_consts.last], **LIBRARY_TOL)
        np.testing.assert_allclose(J, J0, **LIBRARY_TOL)


def test_the_monitors_views_follow_the_simulated_state() -> None:
    """The held-contact check reads MuJoCo's buffers through views made once (`Monitors._held_views`):
    after the world moves they hold what a fresh read of the state gives."""
    import mujoco

    from ks_cli.config import load_hand
    from ks_cli.tasks.rollout import EpisodeOptions, build_env
    from ks_cli.tasks.task_config import load_task_config
    from ks_cli.tasks.variation import Variation

    env = build_env(load_task_config("egg"), load_hand(), EpisodeOptions(perception=False), Variation(), 0)
    m, d = env.model, env.data
    views = env.monitors._held_views()
    egg_before = views[6].copy()
    d.qvel[:] = np.random.default_rng(0).normal(size=m.nv) * 0.5   # the arm, the hand and the egg all move
    mujoco.mj_step(m, d, 20)
    fresh = env.monitors._held_views()
    for v, f in zip(views, fresh):
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(v, f)
        else:
            assert v == f
    np.testing.assert_array_equal(views[6], d.xpos[env.obj_body])
    assert not np.array_equal(views[6], egg_before)   # the egg moved: the view shows where it is now


def test_frame_point_is_numpys_product() -> None:
    """`frame_point` (the carried object's centre, ``p + R @ x``) gives numpy's numbers (to the
    libraries' round-off), also on a rotation that is a view of a larger buffer (the observation's read-out)."""
    from ks_cli.transforms import frame_point

    rng = np.random.default_rng(10)
    buf = np.empty(12)
    for _ in range(500):
        buf[:] = rng.normal(size=12)
        p, R, x = buf[:3], buf[3:].reshape(3, 3), rng.normal(size=3) * 0.05
        np.testing.assert_allclose(frame_point(p, R, x), p + R @ x, **LIBRARY_TOL)


def test_the_closing_direction_kernels_equal_the_numpy_forms() -> None:
    """`_without_closing` (``e - ((e - e_g) . de) de``, to the libraries' round-off: a BLAS dot) and
    `_along` (``e + de c``, bit for bit; ``e - de c`` is ``_along(e, de, -c)`` exactly)."""
    from ks_cli.control.synergy import _along, _without_closing

    rng = np.random.default_rng(11)
    for _ in range(300):
        k = int(rng.integers(1, 6))
        e, e_g, de = rng.normal(size=k), rng.normal(size=k), rng.normal(size=k)
        c = float(rng.normal() * 10.0 ** rng.integers(-4, 2))
        np.testing.assert_allclose(_without_closing(e, e_g, de), e - float(np.dot(e - e_g, de)) * de, **LIBRARY_TOL)
        np.testing.assert_array_equal(_along(e, de, c), e + de * c)
        np.testing.assert_array_equal(_along(e, de, -c), e - de * c)
