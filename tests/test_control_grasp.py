"""Grasp matrix, friction cone and the tactile grip regulator (Eq. 11) on known forces."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.control.grasp import (
    GripRegulator,
    RegulatorConfig,
    balancing_forces,
    contact_margin,
    friction_margin,
    grasp_matrix,
    inside_friction_cone,
    internal_force_basis,
    object_wrench,
    squeeze_for_wrench,
    to_contact_frames,
)


def test_friction_cone_known_forces():
    mu = 0.5
    forces = np.array([
        [2.0, 0.0, 0.0],   # pure normal: margin 1
        [2.0, 0.6, 0.8],   # |Ft| = 1.0 = mu Fn: on the cone, margin 0
        [2.0, 0.3, 0.4],   # |Ft| = 0.5: margin 0.5
        [1.0, 1.0, 0.0],   # |Ft| = 1 > 0.5: outside, margin -1
        [0.0, 0.1, 0.0],   # no contact
    ])
    m = friction_margin(forces, mu)
    np.testing.assert_allclose(m[:4], [1.0, 0.0, 0.5, -1.0], atol=1e-12)
    assert np.isnan(m[4])
    np.testing.assert_array_equal(inside_friction_cone(forces, mu), [True, True, True, False, False])


def test_the_band_boosts_exactly_when_a_contact_leaves_its_cone():
    """The band regulator's slip test is `contact_margin` < 0, the margin `friction_margin` reports:
    a contact on the cone (margin 0) or off contact (no normal force) does not boost the target, one
    just outside does, by ``slip_boost``."""
    mu = 0.5
    reg = GripRegulator(RegulatorConfig(force_min=0.1, force_max=10.0, force_limit=50.0, margin_target=0.5,
                                        slip_boost=1.5), mu=mu)
    need = 1.0 / (mu * 0.5)   # |F_t| = 1 N at the margin target 0.5
    on_cone = np.array([[2.0, 1.0, 0.0]])          # |F_t| = mu F_n exactly: margin 0
    outside = np.array([[2.0, 1.0 + 2.0 ** -40, 0.0]])   # just outside
    off = np.array([[0.0, 1.0, 0.0]])              # tangential load, no normal force: not in contact
    for f, boosted in ((on_cone, False), (outside, True), (off, False)):
        assert (contact_margin(f[0, 0], float(np.hypot(f[0, 1], f[0, 2])), mu) < 0) == boosted
        np.testing.assert_array_equal(friction_margin(f, mu) < 0, [boosted])
        assert reg.force_target(f) == pytest.approx(need * (1.5 if boosted else 1.0), rel=1e-6)
    assert np.isnan(contact_margin(1e-3, 0.1, mu))   # at min_normal: off contact


def test_coulomb_not_paper_printed_form():
    # The paper prints Fz / |Ft| > mu; Coulomb is |Ft| <= mu Fz. With mu = 0.64 and
    # Fz = 1, |Ft| = 1.2: the printed form says 0.83 > 0.64 "stable", Coulomb says slipping.
    f = np.array([[1.0, 1.2, 0.0]])
    assert not inside_friction_cone(f, 0.64)[0]
    assert friction_margin(f, 0.64)[0] < 0


def test_grasp_matrix_symmetric_two_finger_grasp():
    # Two contacts at +-r on x, object at the origin: pinv(G) of the weight gives each contact
    # half the weight, straight up (tangential to the contact normals +-x).
    r, m = 0.03, 0.1
    p = np.array([[r, 0.0, 0.0], [-r, 0.0, 0.0]])
    G = grasp_matrix(p, np.zeros(3))
    assert G.shape == (6, 6)
    w = object_wrench(m)
    f = balancing_forces(G, w)
    np.testing.assert_allclose(f, [[0, 0, m * 9.81 / 2]] * 2, atol=1e-12)
    np.testing.assert_allclose(G @ f.ravel(), w, atol=1e-12)
    # the internal forces are the squeeze along the line between the contacts
    N = internal_force_basis(G)
    assert N.shape == (6, 1)
    d = N[:, 0].reshape(2, 3)
    d = d / np.sign(d[1, 0])
    np.testing.assert_allclose(d / np.linalg.norm(d), np.array([[-1, 0, 0], [1, 0, 0]]) / np.sqrt(2), atol=1e-12)
    # contact-frame split: normals point into the object
    normals = -p / r
    cf = to_contact_frames(f, normals)
    np.testing.assert_allclose(cf[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(cf[:, 1], m * 9.81 / 2, atol=1e-12)
    need = squeeze_for_wrench(G, w, normals, mu=0.5, margin_target=0.0)
    assert need == pytest.approx(m * 9.81 / 2 / 0.5)


def test_grasp_matrix_torque_balance_tripod():
    # three contacts 120 deg apart in a horizontal plane: G f = w holds for a torque too
    ang = np.deg2rad([90, 210, 330])
    p = 0.025 * np.stack([np.cos(ang), np.sin(ang), np.zeros(3)], axis=1)
    G = grasp_matrix(p, np.zeros(3))
    w = np.array([0.1, -0.2, 0.7, 0.001, -0.002, 0.003])
    f = balancing_forces(G, w)
    np.testing.assert_allclose(G @ f.ravel(), w, atol=1e-12)


def test_regulator_tracks_window_and_respects_limit():
    cfg = RegulatorConfig(force_min=2.4, force_max=3.2, force_limit=5.0, safety=0.8, gain=0.02, max_rate=1.0)
    reg = GripRegulator(cfg, mu=0.64)
    dt = 0.002
    stiffness = 400.0  # N per m of closure
    for _ in range(2000):
        fn = stiffness * max(reg.s, 0.0)
        forces = np.array([[fn, 0.1, 0.0], [fn, 0.1, 0.0]])
        reg.update(forces, dt)
    assert 2.3 < stiffness * reg.s < 2.5
    # large tangential load: the target rises to keep the margin, but stays under the window top
    forces = np.array([[2.4, 1.4, 0.0], [2.4, 1.4, 0.0]])
    assert reg.force_target(forces) == pytest.approx(3.2)
    # a finger pressing above safety * limit makes the regulator back off
    s0 = reg.s
    reg.update(np.array([[4.5, 0.0, 0.0], [1.0, 0.0, 0.0]]), dt)
    assert reg.s < s0


def test_back_off_reaches_the_force_target():
    """The per-contact back-off lowers the force target too: with current-driven fingers the
    target (the desired grip of the force loop), not the squeeze s, is what the motors get."""
    cfg = RegulatorConfig(force_min=1.0, force_max=1.5, force_limit=1.7, safety=0.8, gain=0.02, max_rate=1.0)
    reg = GripRegulator(cfg, mu=0.5)
    w = np.array([0.5, 0.5])
    # no contact above the ceiling 0.8 x 1.7 = 1.36 N: the target is the floor (no tangential load)
    reg.update(np.array([[1.2, 0.0, 0.0], [1.0, 0.0, 0.0]]), 0.002, grip=w)
    assert reg.target_ == pytest.approx(1.0)
    # a tangential load of 0.5 N needs 0.5 / (0.5 (1 - 0.5)) = 2 N: the window top min(1.5, 1.36)
    reg.update(np.array([[1.2, 0.5, 0.0], [1.0, 0.0, 0.0]]), 0.002, grip=w)
    assert reg.target_ == pytest.approx(1.36)
    # the thumb at 1.6 N > 1.36 N: error min(1.36 - 1.4, 4 (1.36 - 1.6)) = -0.96 -> target 1.4 - 0.96
    s0 = reg.s
    reg.update(np.array([[1.6, 0.0, 0.0], [1.2, 0.0, 0.0]]), 0.002, grip=w)
    assert reg.target_ == pytest.approx(0.44)
    assert reg.s == pytest.approx(s0 - 0.02 * 0.96 * 0.002)
    # far above the ceiling the target bottoms out at 0 N, never negative
    reg.update(np.array([[2.5, 0.0, 0.0], [1.2, 0.0, 0.0]]), 0.002, grip=w)
    assert reg.target_ == 0.0
