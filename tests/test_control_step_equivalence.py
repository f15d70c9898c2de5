"""The control step's compiled kernels compute what their numpy references (written here, in the
textbook form) compute: the KMP reference's interpolation against ``np.interp`` per column, the
contact frames, the sensed contact forces, the friction margins, the regulator's force target and
step, the position loop's currents, the damped least-squares IK step and the rotation error, and
the compiled finger chains against the chain-by-chain loop. The kernels sum in
their own order, so they agree to round-off (1e-12 relative), not bit for bit. Four kernels that
fuse others (the force loop's currents with the position loop, the squeezed posture, the palm's
pose and Jacobian out of MuJoCo's kinematics, the planner's IK iteration) equal the calls they fuse
exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ks_cli.config import load_hand
from ks_cli.control.grasp import GripRegulator, RegulatorConfig, friction_margin, to_contact_frames
from ks_cli.control.hand_geometry import hand_geometry
from ks_cli.control.ik import dls_step, rotation_error, tracking_step
from ks_cli.control.kinematics import fingertip_frames_jacobian, hand_link_frames
from ks_cli.control.sensed_contact import sensed_contact_forces
from ks_cli.control.synergy import interp_rows

TOL = dict(rtol=1e-12, atol=1e-12)


def test_interp_rows_is_np_interp_per_column():
    rng = np.random.default_rng(0)
    xp = np.linspace(0.0, 1.0, 201)
    fp = rng.normal(size=(201, 3)) * 10.0 ** rng.uniform(-3, 3, (201, 3))
    xs = np.concatenate([rng.uniform(-0.1, 1.1, 3000), xp, [0.0, 1.0, np.nextafter(1.0, 0.0), 0.2501, 0.2499]])
    for x in xs.tolist():
        want = np.array([np.interp(x, xp, fp[:, j]) for j in range(3)])
        got = np.empty(3)
        interp_rows(x, xp, fp, got)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(fp).max())


def _reference_chain_frames(geom, theta):
    """The chain-by-chain loop: ``p += R @ pos; R = R @ (rot + sin a rot K + (1 - cos a) rot K^2)``."""
    out = {}
    for chain in geom.chains:
        R, p = np.eye(3), np.zeros(3)
        for link in chain:
            u = link.axis / np.linalg.norm(link.axis)
            K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
            a = link.coeff * float(theta[link.actuator])
            p = p + R @ link.pos
            R = R @ (link.rot + math.sin(a) * (link.rot @ K) + (1.0 - math.cos(a)) * (link.rot @ K @ K))
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, p
            out[link.name] = T
    return out


def test_level_by_level_chains_equal_the_chain_loop():
    hand = load_hand()
    geom = hand_geometry(hand)
    rng = np.random.default_rng(1)
    for i in range(300):
        theta = rng.uniform(hand.lower, hand.upper) * (rng.random(hand.n_joints) > 0.3 * (i % 2))
        ref = _reference_chain_frames(geom, theta)
        got = hand_link_frames(hand, theta, geom)
        assert got.keys() == ref.keys()
        for name in ref:
            np.testing.assert_allclose(got[name], ref[name], **TOL)
        tips, J = fingertip_frames_jacobian(hand, theta, geom)
        for f, chain in enumerate(geom.chains):
            T = ref[chain[-1].name]
            np.testing.assert_allclose(tips[f, :3, :3], T[:3, :3], **TOL)
            np.testing.assert_allclose(tips[f, :3, 3], T[:3, :3] @ geom.pad_point[f] + T[:3, 3], **TOL)
        assert J.shape == (5, 3, hand.n_joints) and np.isfinite(J).all()


def _reference_contact_frames(f, nrm):
    n = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    fn = np.sum(f * n, axis=1)
    out = np.zeros((len(f), 3))
    out[:, 0] = fn
    out[:, 1] = np.linalg.norm(f - fn[:, None] * n, axis=1)
    return out


def test_contact_frames_and_sensed_forces_equal_the_numpy_forms():
    rng = np.random.default_rng(4)
    for n in range(1, 9):
        for _ in range(100):
            f = rng.normal(size=(n, 3)) * rng.uniform(0.0, 5.0)
            nrm = rng.normal(size=(n, 3)) * rng.uniform(1e-3, 1.0)
            np.testing.assert_allclose(to_contact_frames(f, nrm), _reference_contact_frames(f, nrm), **TOL)
    assert np.isfinite(to_contact_frames(np.ones((1, 3)), np.zeros((1, 3)))).all()   # a zero normal: no division by 0
    for _ in range(300):
        tac = rng.normal(size=(5, 3))
        rot = np.ascontiguousarray(np.linalg.qr(rng.normal(size=(5, 3, 3)))[0])
        pos, centre = rng.normal(size=(5, 3)) * 0.05, rng.normal(size=3) * 0.05
        idx = np.sort(rng.choice(5, size=int(rng.integers(1, 6)), replace=False))
        fw = np.einsum("pij,pj->pi", rot[idx], tac[idx][:, [1, 2, 0]])   # R [t1, t2, normal]
        want = _reference_contact_frames(fw, centre[None, :] - pos[idx])
        got = np.empty((idx.size, 3))
        sensed_contact_forces(tac, rot, pos, idx, centre, got)
        np.testing.assert_allclose(got, want, **TOL)


def test_friction_margin_and_regulator_equal_the_numpy_forms():
    """The margins; `GripRegulator.force_target` = ``max(force_min, f_wrench, max |F_t| / (mu (1 - m)))``,
    boosted when a contact slips, capped; one `update` step of the squeeze with its back-off."""
    rng = np.random.default_rng(6)
    cfg = RegulatorConfig(force_min=0.8, force_max=2.0, force_limit=3.0)
    for _ in range(500):
        f = np.abs(rng.normal(size=(int(rng.integers(1, 6)), 3))) * rng.uniform(0.0, 3.0)
        f[rng.random(len(f)) < 0.2, 0] = 0.0          # some pads without contact
        mu = float(rng.uniform(0.2, 1.0))
        ft = np.hypot(f[:, 1], f[:, 2])
        margin = np.where(f[:, 0] > 1e-3, 1.0 - ft / (mu * np.where(f[:, 0] > 1e-3, f[:, 0], 1.0)), np.nan)
        np.testing.assert_allclose(friction_margin(f, mu), margin, **TOL)
        reg = GripRegulator(cfg, mu=mu)
        wrench = float(rng.uniform(0.0, 2.0))
        target = max(cfg.force_min, wrench, float(np.max(ft / (mu * (1 - cfg.margin_target)))))
        if (margin < 0.0).any():
            target *= cfg.slip_boost
        top = min(cfg.force_max, cfg.safety * cfg.force_limit)
        target = min(max(target, cfg.force_min), max(top, cfg.force_min))
        assert reg.force_target(f, wrench) == pytest.approx(target, rel=1e-12)
        w = np.full(len(f), 1.0 / len(f))
        level, err = float(w @ f[:, 0]), target - float(w @ f[:, 0])
        if f[:, 0].max() > cfg.safety * cfg.force_limit:
            err = min(err, 4.0 * (cfg.safety * cfg.force_limit - f[:, 0].max()))
            target = max(min(target, level + err), 0.0)
        s = reg.update(f, 0.002, wrench)
        assert s == pytest.approx(np.clip(cfg.gain * err, -cfg.max_rate, cfg.max_rate) * 0.002, rel=1e-12, abs=1e-15)
        assert reg.target_ == pytest.approx(target, rel=1e-12) and reg.grip_ == pytest.approx(level, rel=1e-12)


def test_position_loop_currents_equal_the_numpy_form():
    from ks_cli.control.motor import motor_params, position_loop_currents

    hand = load_hand()
    params = motor_params(hand)
    lim = params.current_limit
    rng = np.random.default_rng(7)
    for _ in range(500):
        ref, th, qd = (rng.normal(size=hand.n_joints) for _ in range(3))
        kp, kv = float(rng.uniform(0.1, 5.0)), float(rng.uniform(0.0, 0.1))
        want = np.clip((kp * (ref - th) - kv * qd) / params.torque_per_amp, -lim, lim)
        np.testing.assert_allclose(position_loop_currents(ref, th, qd, kp=kp, kv=kv, params=params), want, **TOL)


def _reference_rotation_error(Rc, Rt):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(Rt @ Rc.T).as_rotvec()


def _reference_dls(J, err, q, lower, upper, damping, q_rest, null_gain, max_step):
    """The textbook step with numpy's solve, the active set re-solved up to four times."""
    n = J.shape[1]
    active = np.ones(n, dtype=bool)
    dq = np.zeros(n)
    for _ in range(4):
        Ja = J[:, active]
        dq0 = null_gain * (q_rest[active] - q[active])
        dqa = dq0 + Ja.T @ np.linalg.solve(Ja @ Ja.T + damping ** 2 * np.eye(J.shape[0]), err - Ja @ dq0)
        dq = np.zeros(n)
        dq[active] = dqa
        peak = np.abs(dq).max()
        if peak > max_step:
            dq *= max_step / peak
        q_new = q + dq
        blocked = active & (((q_new < lower) & (dq < 0)) | ((q_new > upper) & (dq > 0)))
        if not blocked.any():
            break
        active &= ~blocked
        if not active.any():
            break
    return np.clip(q + dq, lower, upper)


def test_dls_step_and_rotation_error_equal_the_numpy_forms():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(8)
    for i in range(400):
        J = rng.normal(size=(6, 7))
        err = rng.normal(size=6) * 0.01
        q = rng.uniform(-1, 1, 7)
        lower, upper = q - rng.uniform(0.0, 0.02, 7) * (i % 2), q + rng.uniform(0.001, 0.5, 7)
        rest = rng.uniform(-1, 1, 7)
        want = _reference_dls(J, err, q, lower, upper, 0.02, rest, 0.004, 0.05)
        got = dls_step(J, err, q, lower, upper, damping=0.02, q_rest=rest, null_gain=0.004, max_step=0.05)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
        Rc, Rt = Rotation.random(2, random_state=i).as_matrix()
        np.testing.assert_allclose(rotation_error(Rc, Rt), _reference_rotation_error(Rc, Rt), atol=1e-9)
        # the tracking step: the pose error capped at 2 cm / 0.1 rad, then the same step
        p, pt = rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.01
        q_new = np.empty(7)
        ep_n, er_n = tracking_step(p, Rc, J, pt, Rt, q, lower, upper, rest, 0.02, 0.1, 0.02, 0.05, 0.004, q_new)
        e = np.concatenate([pt - p, rotation_error(Rc, Rt)])
        e[:3] *= min(1.0, 0.02 / np.linalg.norm(e[:3]))
        e[3:] *= min(1.0, 0.1 / np.linalg.norm(e[3:]))
        np.testing.assert_allclose(q_new, _reference_dls(J, e, q, lower, upper, 0.02, rest, 0.004, 0.05),
                                   rtol=1e-10, atol=1e-12)
        assert ep_n == pytest.approx(np.linalg.norm(pt - p)) and er_n == pytest.approx(np.linalg.norm(rotation_error(Rc, Rt)))


def test_force_currents_are_the_position_loop_with_the_force_joints_replaced():
    """`_force_currents` (one compiled call: the position loop about the surface posture, the force
    joints' currents plus its impedance share, clipped) against its numpy form, exactly: the same
    operations on each element."""
    from ks_cli.control.current_law import _force_currents
    from ks_cli.control.motor import motor_params, position_loop_currents

    hand = load_hand()
    params = motor_params(hand)
    lim = params.current_limit
    joints = np.array([1, 2, 4])
    rng = np.random.default_rng(11)
    for _ in range(300):
        ref, th, qd, force = (rng.normal(size=hand.n_joints) for _ in range(4))
        kp, kv, imp = float(rng.uniform(0.1, 5.0)), float(rng.uniform(0.0, 0.1)), float(rng.uniform(0.0, 1.0))
        want = position_loop_currents(ref, th, qd, kp=kp, kv=kv, params=params)
        want[joints] = force[joints] + imp * want[joints]
        want = np.clip(want, -lim, lim)
        got = _force_currents(ref, th, qd, kp, kv, params.torque_per_amp, force, joints, imp, lim)
        np.testing.assert_array_equal(got, want)


def test_squeezed_posture_is_the_posture_of_the_squeeze():
    """`_squeezed_posture` writes ``e + de c`` and Eq. 1's clipped posture of it: the bits of the two
    separate kernels (`_along`, `joint_posture`), and the textbook form to round-off."""
    from ks_cli.control.mapping import joint_posture
    from ks_cli.control.synergy import _along, _squeezed_posture

    rng = np.random.default_rng(12)
    J, k = 6, 3
    lower, upper = -np.ones(J), np.ones(J)
    for _ in range(300):
        E, theta0 = np.ascontiguousarray(rng.normal(size=(J, k))), rng.normal(scale=0.5, size=J)
        e, de, c = rng.normal(size=k), rng.normal(size=k), float(rng.normal())
        e_out, theta = np.empty(k), np.empty(J)
        _squeezed_posture(e, de, c, E, theta0, lower, upper, e_out, theta)
        np.testing.assert_array_equal(e_out, _along(e, de, c))
        np.testing.assert_array_equal(theta, joint_posture(_along(e, de, c), E, theta0, lower, upper))
        np.testing.assert_allclose(theta, np.clip(theta0 + E @ (e + de * c), lower, upper), **TOL)


def test_palm_fk_is_mujocos_site_pose_and_jacobian():
    """`ArmModel.palm_fk` copies the palm site's pose and the arm's columns of ``mj_jacSite`` out of its
    own kinematics data: exactly MuJoCo's numbers at that posture, and the simulated state untouched."""
    import mujoco

    from ks_cli.sim.arm_model import ArmModel
    from ks_cli.tasks.rollout import EpisodeOptions, build_env, episode_variation
    from ks_cli.tasks.task_config import load_task_config

    hand, cfg = load_hand(), load_task_config("egg")
    opt = EpisodeOptions(seed=3, randomize=True)
    env = build_env(cfg, hand, opt, *episode_variation(cfg, opt))
    m, h = env.model, env.h
    arm = ArmModel(m, h)
    qpos0 = env.data.qpos.copy()
    rng = np.random.default_rng(13)
    for _ in range(20):
        q = rng.uniform(env.arm_lower, env.arm_upper)
        p, R, J = arm.palm_fk(q)
        d = mujoco.MjData(m)
        d.qpos[np.asarray(h.arm_qpos)] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, h.palm_site)
        np.testing.assert_array_equal(p, d.site_xpos[h.palm_site])
        np.testing.assert_array_equal(R, d.site_xmat[h.palm_site].reshape(3, 3))
        np.testing.assert_array_equal(J, np.vstack([jp[:, h.arm_dof], jr[:, h.arm_dof]]))
    np.testing.assert_array_equal(env.data.qpos, qpos0)


def test_an_ik_iteration_is_the_pose_error_its_norm_and_the_dls_step():
    """`ik_iteration` (the planner's IK loop body in one compiled call) gives the bits of its three
    numpy-level steps: `pose_error` with its caps, ``np.linalg.norm`` of it and `dls_step`."""
    from scipy.spatial.transform import Rotation

    from ks_cli.control.ik import ik_iteration, pose_error

    rng = np.random.default_rng(14)
    lower, upper = -2.5 * np.ones(7), 2.5 * np.ones(7)
    for _ in range(300):
        J = np.ascontiguousarray(rng.normal(size=(6, 7)))
        p, pt = rng.normal(scale=0.3, size=3), rng.normal(scale=0.3, size=3)
        R, Rt = (Rotation.from_rotvec(rng.normal(scale=1.0, size=3)).as_matrix() for _ in range(2))
        q, rest = rng.uniform(-2.0, 2.0, size=7), rng.uniform(-1.0, 1.0, size=7)
        err = pose_error(p, R, pt, Rt, max_pos=0.05, max_rot=0.2)
        # the shared kernel (`capped_pose_error`) against the textbook form: each part scaled to its cap
        ep, er = pt - p, _reference_rotation_error(R, Rt)
        want_err = np.concatenate([ep * min(1.0, 0.05 / np.linalg.norm(ep)), er * min(1.0, 0.2 / np.linalg.norm(er))])
        np.testing.assert_allclose(err, want_err, rtol=1e-9, atol=1e-9)
        want = dls_step(J, err, q, lower, upper, damping=0.05, q_rest=rest, null_gain=0.05, max_step=0.1)
        got, norm = ik_iteration(p, R, J, pt, Rt, q, lower, upper, rest, 0.05, 0.2, 0.05, 0.05, 0.1)
        np.testing.assert_array_equal(got, want)
        assert norm == np.linalg.norm(err)
