"""Damped least-squares IK with joint limits, rotations."""

from __future__ import annotations

import numpy as np

from ks_cli.control.ik import dls_step, rotation_error, slerp_quat, solve_ik
from ks_cli.transforms import matrix_from_axis_angle as axis_angle_mat
from ks_cli.transforms import matrix_from_quat_wxyz as quat_to_mat
from ks_cli.transforms import quat_wxyz_from_matrix as mat_to_quat


def _planar(q, lengths=(0.4, 0.3, 0.2)):
    """3-link planar arm in the x-y plane: position, orientation (about z) and 6 x 3 Jacobian."""
    c = np.cumsum(q)
    L = np.asarray(lengths)
    x = np.sum(L * np.cos(c))
    y = np.sum(L * np.sin(c))
    J = np.zeros((6, 3))
    for i in range(3):
        J[0, i] = -np.sum(L[i:] * np.sin(c[i:]))
        J[1, i] = np.sum(L[i:] * np.cos(c[i:]))
        J[5, i] = 1.0
    return np.array([x, y, 0.0]), axis_angle_mat([0, 0, 1], c[-1]), J


def test_quaternion_round_trip_and_rotation_error():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(mat_to_quat(quat_to_mat(q)), q, atol=1e-12)
    R0 = np.eye(3)
    R1 = axis_angle_mat([0, 1, 0], np.pi)
    err = rotation_error(R0, R1)
    np.testing.assert_allclose(np.abs(err), [0, np.pi, 0], atol=1e-6)
    np.testing.assert_allclose(rotation_error(R0, axis_angle_mat([1, 0, 0], 0.3)), [0.3, 0, 0], atol=1e-12)
    mid = quat_to_mat(slerp_quat(mat_to_quat(R0), mat_to_quat(axis_angle_mat([0, 0, 1], 1.0)), 0.5))
    np.testing.assert_allclose(mid, axis_angle_mat([0, 0, 1], 0.5), atol=1e-12)


def test_ik_reaches_position_and_orientation():
    lower, upper = np.full(3, -2.5), np.full(3, 2.5)
    q_true = np.array([0.3, 0.6, -0.4])
    p, R, _ = _planar(q_true)
    q, ok = solve_ik(lambda q: _planar(q), np.zeros(3) + 0.1, p, R, lower, upper, damping=0.01)
    assert ok
    p2, R2, _ = _planar(q)
    np.testing.assert_allclose(p2, p, atol=1e-3)
    assert np.linalg.norm(rotation_error(R2, R)) < 1e-2


def test_dls_respects_joint_limits():
    lower, upper = np.array([-0.1, -0.1, -0.1]), np.array([0.1, 2.0, 2.0])
    q = np.zeros(3)
    for _ in range(300):
        p, R, J = _planar(q)
        q = dls_step(J[:2], 0.2 * (np.array([0.0, 0.6]) - p[:2]), q, lower, upper, damping=0.02)
        assert np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12)
    p, _, _ = _planar(q)
    # joint 1 is stuck at its limit; the other joints still bring the tip close to the target
    assert q[0] > 0.09
    assert np.linalg.norm(p[:2] - [0.0, 0.6]) < 0.35
