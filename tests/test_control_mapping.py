"""Eq. 7 synergy mapping with the real hand kinematics: the requested aperture is reached."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.config import load_hand
from ks_cli.control.mapping import aperture_of, default_fingertips, manipulation_via_points, map_grasp, posture


@pytest.fixture(scope="module")
def hand():
    return load_hand()


def _synergies(hand):
    # a "closing" synergy and a "thumb against fingers" synergy, orthonormal columns
    E = np.array([[0.3, 0.4, 0.45, 0.45, 0.45, 0.4], [0.6, 0.5, -0.3, -0.3, -0.2, -0.2]]).T
    q, _ = np.linalg.qr(E)
    return q * np.sign(q.sum(axis=0))


@pytest.mark.parametrize("width", [0.022, 0.043, 0.055])
def test_mapping_reaches_requested_aperture(hand, width):
    E = _synergies(hand)
    tips = default_fingertips(hand)
    m = map_grasp(width, E, hand.nominal, hand.lower, hand.upper, tips, pad_thickness=0.001)
    assert abs(m.aperture - (width + 0.002)) < 5e-4
    # the reported posture and fingertips are consistent with the hand FK
    th = posture(m.e_grasp, E, hand.nominal, hand.lower, hand.upper)
    np.testing.assert_allclose(th, m.theta_grasp)
    a, c = aperture_of(tips(th), ("thumb", "index", "middle"))
    assert a == pytest.approx(m.aperture)
    np.testing.assert_allclose(c, m.center_palm)
    # squeezing along de closes the aperture by the requested amount (to first order)
    e_sq = m.squeeze(0.003)
    a_sq, _ = aperture_of(tips(posture(e_sq, E, hand.nominal, hand.lower, hand.upper)), ("thumb", "index", "middle"))
    assert a_sq == pytest.approx(m.aperture - 0.003, abs=5e-4)


def test_manipulation_via_points(hand):
    E = _synergies(hand)
    tips = default_fingertips(hand)
    m = map_grasp(0.043, E, hand.nominal, hand.lower, hand.upper, tips)
    delta = np.array([0.064, 0.031])
    e_align = manipulation_via_points(m, "align", delta)
    assert abs(np.dot(e_align - m.e_grasp, m.squeeze_direction)) < 1e-12   # aperture-preserving
    e_pour = manipulation_via_points(m, "pour", delta)
    assert np.dot(e_pour - m.e_grasp, m.squeeze_direction) > 0                # closes: squeezes
    np.testing.assert_allclose(manipulation_via_points(m, "none", delta), m.e_grasp)
