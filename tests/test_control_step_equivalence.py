"""The control step's fast forms compute the reference forms' numbers, bit for bit: the KMP
reference's one-search interpolation (`interp_rows`) against ``np.interp`` per column, and the
level-by-level finger chains against the chain-by-chain loop they replaced."""

from __future__ import annotations

import math

import numpy as np

from ks_cli.config import load_hand
from ks_cli.control.grasp import to_contact_frames
from ks_cli.control.hand_geometry import hand_geometry
from ks_cli.control.kinematics import fingertip_frames_jacobian, hand_link_frames
from ks_cli.control.synergy import interp_rows


def test_interp_rows_is_np_interp_per_column():
    rng = np.random.default_rng(0)
    xp = np.linspace(0.0, 1.0, 201)
    fp = rng.normal(size=(201, 3)) * 10.0 ** rng.uniform(-3, 3, (201, 3))
    fp[50:55, 1] = np.inf            # non-finite segments take numpy's fallbacks
    xs = np.concatenate([rng.uniform(-0.1, 1.1, 3000), xp, [0.0, 1.0, np.nextafter(1.0, 0.0), 0.2501, 0.2499]])
    for x in xs.tolist():
        want = np.array([np.interp(x, xp, fp[:, j]) for j in range(3)])
        got = interp_rows(x, xp.tolist(), fp.tolist())
        assert got.tobytes() == want.tobytes(), x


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
            assert got[name].tobytes() == ref[name].tobytes(), (i, name)
        tips, J = fingertip_frames_jacobian(hand, theta, geom)
        for f, chain in enumerate(geom.chains):
            T = ref[chain[-1].name]
            np.testing.assert_array_equal(tips[f, :3, :3], T[:3, :3])
            np.testing.assert_array_equal(tips[f, :3, 3], T[:3, :3] @ geom.pad_point[f] + T[:3, 3])
        assert J.shape == (5, 3, hand.n_joints) and np.isfinite(J).all()


def test_few_contact_frames_in_python_floats_equal_the_numpy_path():
    """`to_contact_frames` of up to 8 contacts runs in Python floats; its numbers are the numpy
    path's (taken for 9 and more rows, row by row the same formula), bit for bit."""
    rng = np.random.default_rng(4)
    for n in range(1, 9):
        for _ in range(200):
            f = rng.normal(size=(n, 3)) * rng.uniform(0.0, 5.0)
            nrm = rng.normal(size=(n, 3)) * rng.uniform(1e-3, 1.0)
            pad = np.vstack([f, np.ones((9 - n + 1, 3))]), np.vstack([nrm, np.ones((9 - n + 1, 3))])
            np.testing.assert_array_equal(to_contact_frames(f, nrm), to_contact_frames(*pad)[:n])
    zero = to_contact_frames(np.ones((1, 3)), np.zeros((1, 3)))   # a zero normal: no division by 0
    assert np.isfinite(zero).all()


def test_sensed_contact_forces_equal_the_einsum_form():
    """The control step's sensed contact forces (Python floats) are the numbers of the numpy form
    (`einsum` of the pad rotations and the readings, then `contact_frame_forces`) for 2-5 pads
    (for one pad numpy's einsum takes another kernel: the agent keeps the numpy form there)."""
    from ks_cli.control.synergy import contact_frame_forces, sensed_contact_forces

    rng = np.random.default_rng(5)
    for _ in range(300):
        tac = rng.normal(size=(5, 3))
        rot = np.linalg.qr(rng.normal(size=(5, 3, 3)))[0]
        pos, centre = rng.normal(size=(5, 3)) * 0.05, rng.normal(size=3) * 0.05
        idx = sorted(rng.choice(5, size=int(rng.integers(2, 6)), replace=False).tolist())
        fw = np.einsum("pij,pj->pi", rot[idx], tac[idx][:, [1, 2, 0]])
        np.testing.assert_array_equal(sensed_contact_forces(tac, rot, pos, idx, centre),
                                      contact_frame_forces(fw, pos[idx], centre))


def test_force_target_of_few_contacts_equals_the_numpy_form():
    """`GripRegulator.force_target` (Python floats for a few contacts) against its numpy formula:
    ``max(force_min, f_wrench, max |F_t| / (mu (1 - m)))``, boosted when a contact slips, capped."""
    from ks_cli.control.grasp import GripRegulator, RegulatorConfig, _margin, required_normal_force

    rng = np.random.default_rng(6)
    cfg = RegulatorConfig(force_min=0.8, force_max=2.0, force_limit=3.0)
    reg = GripRegulator(cfg, mu=0.6)
    for _ in range(500):
        f = np.abs(rng.normal(size=(int(rng.integers(1, 6)), 3))) * rng.uniform(0.0, 3.0)
        f[rng.random(len(f)) < 0.2, 0] = 0.0          # some pads without contact
        wrench = float(rng.uniform(0.0, 2.0))
        ft = np.hypot(f[:, 1], f[:, 2])
        target = max(cfg.force_min, wrench, float(np.max(required_normal_force(ft, 0.6, cfg.margin_target))))
        if (_margin(f[:, 0], ft, 0.6) < 0.0).any():
            target *= cfg.slip_boost
        top = min(cfg.force_max, cfg.safety * cfg.force_limit)
        assert reg.force_target(f, wrench) == min(max(target, cfg.force_min), max(top, cfg.force_min))


def test_python_float_forms_equal_the_numpy_forms():
    """The position loop's currents and the friction margins of a few contacts (Python floats in
    the control step) equal their numpy formulas bit for bit."""
    from ks_cli.control.grasp import _margin
    from ks_cli.control.motor import motor_params, position_loop_currents

    hand = load_hand()
    params = motor_params(hand)
    lim = params.current_limit
    rng = np.random.default_rng(7)
    for _ in range(500):
        ref, th, qd = (rng.normal(size=hand.n_joints) for _ in range(3))
        kp, kv = float(rng.uniform(0.1, 5.0)), float(rng.uniform(0.0, 0.1))
        want = np.clip((kp * (ref - th) - kv * qd) / params.torque_per_amp, -lim, lim)
        np.testing.assert_array_equal(position_loop_currents(ref, th, qd, kp=kp, kv=kv, params=params), want)
        fn, ft = np.abs(rng.normal(size=4)), np.abs(rng.normal(size=4))
        fn[rng.random(4) < 0.3] = 0.0
        mu = float(rng.uniform(0.2, 1.0))
        want = np.full(4, np.nan)
        on = fn > 1e-3
        want[on] = 1.0 - ft[on] / (mu * fn[on])
        np.testing.assert_array_equal(_margin(fn, ft, mu), want)
