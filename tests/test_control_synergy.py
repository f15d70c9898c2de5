"""The numpy synergy controller (no MuJoCo): KMP plan through via-points, the hand law, the
wrench need from priors, the robot's own points in a depth cloud."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from ks_cli.control.grasp import RegulatorConfig
from ks_cli.control.mapping import GraspMapping
from ks_cli.control.sensed_contact import wrench_need
from ks_cli.control.synergy import (
    ObjectPrior,
    SynergyController,
    SynergyPlan,
    SynergyReference,
)
from ks_cli.errors import KsError


def _reference(k: int = 2, J: int = 6) -> SynergyReference:
    t = np.linspace(0.0, 1.0, 60)
    mu = np.column_stack([np.sin(np.pi * t), 0.5 * t][:k])
    sigma = np.repeat((0.01 * np.eye(k))[None], t.size, axis=0)
    E = np.linalg.qr(np.random.default_rng(0).normal(size=(J, k)))[0]
    return SynergyReference(joints=tuple(f"j{i}" for i in range(J)), E=E, theta0=np.full(J, 0.5), t=t, mu=mu,
                            sigma=sigma, tau_pre=0.25, tau_grasp=0.5, tau_manip=0.8, e_grasp=np.array([0.9, 0.3]))


def test_controller_modules_import_no_simulator():
    code = ("import sys; import ks_cli.control.synergy, ks_cli.control.grasp, ks_cli.control.mapping, "
            "ks_cli.transforms, ks_cli.world.catalogue, ks_cli.world.camera; "
            "bad = [m for m in ('mujoco', 'ks_cli.sim') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("kernel", ["cauchy", "gaussian", "exponential"])
def test_plan_passes_through_via_points_without_a_ramp(kernel):
    ref = _reference()
    via_t = np.array([0.25, 0.5, 0.8])
    via_e = np.array([[-0.2, 0.1], [1.3, 0.6], [1.2, 0.9]])
    plan = SynergyPlan(ref, via_t, via_e, kernel=kernel, grid=1001)
    for t, e in zip(via_t, via_e):
        np.testing.assert_allclose(plan.mean(t), e, atol=2e-3)
    # far from the via-points the plan returns to the demonstration (no hand-made shift of it)
    np.testing.assert_allclose(plan.mean(0.0), ref.mu[0], atol=0.05)


def test_unknown_kernel_is_refused():
    with pytest.raises(KsError, match="unknown KMP kernel"):
        SynergyPlan(_reference(), np.array([0.5]), np.array([[1.0, 0.3]]), kernel="laplace")


def _controller(ref: SynergyReference) -> SynergyController:
    de = np.array([0.6, 0.8])
    mp = GraspMapping(e_grasp=np.array([1.0, 0.4]), theta_grasp=np.zeros(6), aperture=0.04, aperture_target=0.04,
                      center_palm=np.zeros(3), squeeze_direction=de, aperture_rate=0.05, fingertips=np.zeros((5, 3)),
                      residual=0.0)
    plan = SynergyPlan(ref, np.array([0.5, 0.8]), np.array([[1.0, 0.4], [1.0 + 0.3, 0.4 + 0.1]]))
    reg = RegulatorConfig(force_min=2.4, force_max=3.2, force_limit=25.0)
    return SynergyController(ref, mp, plan, np.full(6, -10.0), np.full(6, 10.0), reg,
                             ObjectPrior(mass=0.068, friction=0.64, force_limit=25.0), s_max=0.02,
                             grip_weights=np.full(3, 0.5), e_open=np.array([0.5, 0.2]), dt=0.002)


def test_touch_owns_the_closing_direction():
    """With touch the reference's component along de (relative to e_g) is removed and the
    regulator's squeeze added: e = e_ref - ((e_ref - e_g).de) de + de s / a."""
    ref = _reference()
    c = _controller(ref)
    c.set_mode("hold")
    contact = np.tile([2.8, 0.0, 0.0], (3, 1))     # inside the window: the regulator barely moves
    c.update(contact, tau=0.8, tactile=True)
    e_ref = c.plan.mean(0.8)
    de, eg = c.mapping.squeeze_direction, c.mapping.e_grasp
    expect = e_ref - np.dot(e_ref - eg, de) * de + de * c.s / c.mapping.aperture_rate
    np.testing.assert_allclose(c.e_cmd, expect, atol=1e-12)
    np.testing.assert_allclose(c.theta_cmd, ref.theta0 + ref.E @ c.e_cmd, atol=1e-12)   # Eq. 7
    # open loop follows the reference and its squeeze as planned
    c.set_mode("fixed")
    c.set_squeeze(0.004)
    c.update(contact, tau=0.8, tactile=False)
    np.testing.assert_allclose(c.e_cmd, e_ref + de * 0.004 / 0.05, atol=1e-12)


def test_release_fades_the_squeeze_to_the_open_posture():
    """`begin_release` / `release_step(u)`: the squeeze fades to s0 (1 - u) and the posture moves
    from the held one to the open one; an unknown mode is refused."""
    c = _controller(_reference())
    c.set_mode("fixed")
    c.set_squeeze(0.004)
    c.update(np.zeros((3, 3)), tau=0.8, tactile=False)
    held = c.squeezed(c.e_cmd, -0.004)
    c.begin_release()
    c.release_step(0.5)
    c.update(np.zeros((3, 3)), tactile=False)
    assert c.s == pytest.approx(0.002)
    np.testing.assert_allclose(c.e_cmd, c.squeezed(held + 0.5 * (c.e_open - held), 0.002), atol=1e-12)
    c.release_step(1.0)
    c.update(np.zeros((3, 3)), tactile=False)
    np.testing.assert_allclose(c.e_cmd, c.e_open, atol=1e-12)
    with pytest.raises(ValueError, match="unknown hand-law mode"):
        c.set_mode("squeeze-harder")


def test_regulator_raises_the_squeeze_when_the_grip_is_weak():
    c = _controller(_reference())
    c.set_mode("grip")
    for _ in range(50):
        c.update(np.tile([0.5, 0.0, 0.0], (3, 1)), tau=0.5, tactile=True)
    assert c.s > 0.0


def test_wrench_need_uses_the_prior_and_the_perceived_centre():
    pads = np.array([[0.0, -0.02, 0.0], [0.0, 0.02, 0.005], [0.0, 0.02, -0.005]])
    centre = np.zeros(3)
    light = wrench_need(pads, centre, ObjectPrior(0.05, 0.6, 25.0), None, 0.5)
    heavy = wrench_need(pads, centre, ObjectPrior(0.10, 0.6, 25.0), None, 0.5)
    assert light > 0 and heavy == pytest.approx(2 * light, rel=1e-9)     # linear in the prior mass
    rough = wrench_need(pads, centre, ObjectPrior(0.05, 1.2, 25.0), None, 0.5)
    assert rough == pytest.approx(light / 2, rel=1e-9)                   # 1 / mu


def test_robot_point_mask_removes_points_on_the_link_capsules():
    from ks_cli.tasks.perceived_scene import robot_point_mask

    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # palm turned 90 deg about z
    p = np.array([0.5, 0.1, 0.9])
    seg = np.array([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]])                # along palm x = world y
    pts = np.array([p + [0.0, 0.05, 0.0], p + [0.009, 0.05, 0.0], p + [0.05, 0.05, 0.0], p + [0.0, 0.2, 0.0]])
    mask = robot_point_mask(pts, p, R, seg, np.array([0.005]), margin=0.006)
    assert mask.tolist() == [True, True, False, False]
    # the palm box (half sizes in the palm frame: 0.03 along palm x = world y) grown by the margin
    box = robot_point_mask(np.array([p + [0.0, 0.035, 0.0], p + [0.0, -0.04, 0.0]]), p, R, seg[:0], np.zeros(0),
                           margin=0.006, palm_half_size=np.array([0.03, 0.01, 0.01]))
    assert box.tolist() == [True, False]
