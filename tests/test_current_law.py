"""Current-driven fingers: the currents of the control loop (numpy, no MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.config import load_hand
from ks_cli.control.current_law import CurrentLaw
from ks_cli.control.motor import (
    ForceToCurrentMLP,
    calibration_features,
    currents_from_forces,
    motor_params,
    position_loop_currents,
    readings_to_palm,
)


def test_desired_forces_make_the_grip_force():
    hand = load_hand()
    law = CurrentLaw(hand, motor_params(hand), np.array([0, 1, 2]), kp=2.0, kv=0.02)
    f = law.desired_forces(3.0, np.full(3, 0.5))
    assert f.tolist() == [3.0, 1.5, 1.5]
    assert 0.5 * f.sum() == pytest.approx(3.0)            # grip = (thumb + opposing) / 2


def test_analytic_fallback_and_position_loop():
    hand = load_hand()
    params = motor_params(hand)
    law = CurrentLaw(hand, params, np.array([0, 1, 2]), kp=2.0, kv=0.02, integral_gain=0.0, impedance=0.5)
    theta = np.clip(hand.nominal, hand.lower, hand.upper)
    ref = theta + 0.01
    f = np.array([2.0, 1.0, 1.0])
    cur = law.force(f, f, ref, theta, np.zeros(hand.n_joints), 0.002)
    readings = np.zeros((5, 3))
    readings[[0, 1, 2], 0] = f
    analytic = currents_from_forces(hand, theta, readings_to_palm(hand, theta, readings), params)
    pos = position_loop_currents(ref, theta, np.zeros(hand.n_joints), kp=2.0, kv=0.02, params=params)
    expect = pos.copy()
    expect[law.force_joints] = analytic[law.force_joints] + 0.5 * pos[law.force_joints]
    np.testing.assert_allclose(cur, np.clip(expect, -params.current_limit, params.current_limit), atol=1e-12)
    others = np.setdiff1d(np.arange(hand.n_joints), law.force_joints)
    np.testing.assert_allclose(cur[others], pos[others], atol=1e-12)   # ring and little: the position loop


def test_sensed_force_error_is_integrated():
    hand = load_hand()
    law = CurrentLaw(hand, motor_params(hand), np.array([0, 1, 2]), kp=2.0, kv=0.02, integral_gain=2.0)
    theta = np.clip(hand.nominal, hand.lower, hand.upper)
    for _ in range(10):   # the pads sense 0.5 N of grip less than desired: the command grows
        law.force(np.array([2.0, 1.0, 1.0]), np.array([1.5, 0.5, 1.0]), theta, theta, np.zeros(6), 0.01)
    np.testing.assert_allclose(law.force_error_, [0.5, 0.5, 0.0])
    # one integral of the grip error (0.5 N x gain 2 x 0.1 s = 0.1 N), shared as the desired forces are
    assert law.grip_correction == pytest.approx(0.1)
    np.testing.assert_allclose(law.correction, [0.1, 0.05, 0.05], atol=1e-12)


def test_no_integration_without_the_pinch():
    hand = load_hand()
    law = CurrentLaw(hand, motor_params(hand), np.array([0, 1, 2]), kp=2.0, kv=0.02, integral_gain=2.0)
    theta = np.clip(hand.nominal, hand.lower, hand.upper)
    for _ in range(10):   # only the thumb touches: no wind-up before the opposing pads touch
        law.force(np.array([2.0, 1.0, 1.0]), np.array([1.0, 0.0, 0.0]), theta, theta, np.zeros(6), 0.01)
    assert law.grip_correction == 0.0


def test_opposing_share_goes_to_the_touching_pads():
    hand = load_hand()
    law = CurrentLaw(hand, motor_params(hand), np.array([0, 1, 2]), kp=2.0, kv=0.02)
    f = law.desired_forces(1.5, np.full(3, 0.5), np.array([1.4, 1.2, 0.01]))   # the middle pad misses
    np.testing.assert_allclose(f, [1.5, 1.5, 0.0])                            # index balances the thumb
    f = law.desired_forces(1.5, np.full(3, 0.5), np.array([0.0, 0.0, 0.0]))    # nothing touches yet
    np.testing.assert_allclose(f, [1.5, 0.75, 0.75])


@pytest.mark.parametrize("layers, activation", [((8,), "tanh"), ((8, 6), "relu"), ((8,), "logistic"),
                                               ((6, 6, 6), "tanh"), ((8,), "identity"), ((), "identity")])
def test_network_forward_pass_equals_predict(layers, activation):
    """The loop's forward pass (compiled affine layers, numpy's or SciPy's activation between them) gives
    ``network.predict``'s numbers, for every activation scikit-learn offers and 0-3 hidden layers: bit for
    bit on the locked stack here; to round-off where numba's BLAS (SciPy's OpenBLAS) rounds otherwise
    than numpy's."""
    hand = load_hand()
    rng = np.random.default_rng(0)
    R = rng.normal(size=(80, 5, 3))
    T = rng.uniform(hand.lower, hand.upper, size=(80, hand.n_joints))
    X = calibration_features(R, T)
    y = X[:, :hand.n_joints] * 0.1 + 0.05 * np.tanh(X[:, -hand.n_joints:])
    net = ForceToCurrentMLP(hidden_layer_sizes=layers, activation=activation, max_iter=50).fit(X, y)
    law = CurrentLaw(hand, motor_params(hand), np.array([0, 1, 2]), kp=2.0, kv=0.02, network=net)
    for x in X[:40]:
        np.testing.assert_allclose(law.network_currents(x), net.predict(x[None, :])[0], rtol=1e-12, atol=1e-14)


def test_analytic_check_beside_the_network_is_sampled_and_leaves_the_command_unchanged():
    """With a network the analytic currents are a check: computed on every ``check_every``-th
    force step (``checked_``), equal to the fallback's numbers then, and the commanded currents
    do not depend on the sampling."""
    hand = load_hand()
    params = motor_params(hand)
    rng = np.random.default_rng(1)
    R = rng.normal(size=(80, 5, 3))
    T = rng.uniform(hand.lower, hand.upper, size=(80, hand.n_joints))
    X = calibration_features(R, T)
    net = ForceToCurrentMLP(hidden_layer_sizes=(8,), max_iter=50).fit(X, X[:, :hand.n_joints] * 0.1)
    theta = np.clip(hand.nominal, hand.lower, hand.upper)
    f = np.array([2.0, 1.0, 1.0])
    every = CurrentLaw(hand, params, np.array([0, 1, 2]), kp=2.0, kv=0.02, network=net, check_every=1)
    sampled = CurrentLaw(hand, params, np.array([0, 1, 2]), kp=2.0, kv=0.02, network=net, check_every=3)
    fallback = CurrentLaw(hand, params, np.array([0, 1, 2]), kp=2.0, kv=0.02)
    flags = []
    for k in range(7):
        th = theta + 0.01 * k
        a = every.force(f, 0.9 * f, th, th, np.zeros(hand.n_joints), 0.002)
        b = sampled.force(f, 0.9 * f, th, th, np.zeros(hand.n_joints), 0.002)
        fallback.force(f, 0.9 * f, th, th, np.zeros(hand.n_joints), 0.002)
        np.testing.assert_array_equal(a, b)
        flags.append(sampled.checked_)
        assert every.checked_ and fallback.checked_
        np.testing.assert_allclose(every.analytic_, fallback.analytic_, atol=1e-12)
        if sampled.checked_:
            np.testing.assert_array_equal(sampled.analytic_, every.analytic_)
    assert flags == [True, False, False, True, False, False, True]


def test_desired_forces_share_of_the_touching_pads_is_exact():
    hand = load_hand()
    law = CurrentLaw(hand, motor_params(hand), np.array([0, 1, 2, 3]), kp=2.0, kv=0.02)
    f = law.desired_forces(1.0, np.full(4, 0.5), np.array([0.9, 0.3, 0.0, 0.4]))
    assert f.dtype == np.float64 and f.tolist() == [1.0, 0.5, 0.0, 0.5]
    assert law.desired_forces(0.9, np.full(4, 0.5)).tolist() == [0.9, 0.9 / 3, 0.9 / 3, 0.9 / 3]


def test_force_inputs_of_the_wrong_shape_are_refused():
    """The compiled step reads its inputs without bounds checks: arrays of the wrong length are
    refused before it, never read past their end."""
    hand = load_hand()
    law = CurrentLaw(hand, motor_params(hand), np.array([0, 1, 2]), kp=2.0, kv=0.02)
    th = np.clip(hand.nominal, hand.lower, hand.upper)
    zero = np.zeros(hand.n_joints)
    with pytest.raises(ValueError, match="3 sensed normal forces"):
        law.desired_forces(1.0, np.full(3, 0.5), np.array([1.0, 1.0]))
    bad = ((np.ones(2), np.ones(3), th), (np.ones(3), np.ones(4), th), (np.ones(3), np.ones(3), th[:-1]))
    for f_des, sensed, theta in bad:
        with pytest.raises(ValueError, match="expected 3 desired"):
            law.force(f_des, sensed, th, theta, zero, 0.002)
    assert law.force(np.ones(3), np.ones(3), th, th, zero, 0.002).shape == (hand.n_joints,)


def test_force_step_inputs_equal_their_numpy_reference():
    """`_force_inputs` (one compiled call) against the numpy steps it replaces: the force error, the
    commanded forces (in the feature row) and their correction, the joints clipped with ``np.minimum(np.maximum(...))``
    and the network's row ``calibration_features`` of the commanded normal forces on the grasping pads."""
    from ks_cli.control.current_law import _commanded_forces, _force_inputs

    hand = load_hand()
    rng = np.random.default_rng(4)
    idx = np.array([0, 1, 3])
    w = np.array([0.5, 0.25, 0.25])
    J = hand.n_joints
    for _ in range(20):
        f_des, sensed = rng.uniform(0.0, 2.0, 3), rng.uniform(0.0, 2.0, 3)
        theta = rng.uniform(hand.lower - 0.3, hand.upper + 0.3)   # some outside the limits
        corr0 = float(rng.uniform(-1.0, 1.0))
        out = [np.full(3, np.nan), np.full(3, np.nan), np.full(J, np.nan)]
        feats = np.zeros(15 + J)
        g = _force_inputs(f_des, sensed, w, corr0, 0.004, 0.15, theta, hand.lower, hand.upper, idx, *out, feats)
        f_cmd, correction, g_ref = _commanded_forces(f_des, sensed, w, corr0, 0.004, 0.15)
        th = np.minimum(np.maximum(theta, hand.lower), hand.upper)
        readings = np.zeros((5, 3))
        readings[idx, 0] = f_cmd
        np.testing.assert_array_equal(out[0], f_des - sensed)
        np.testing.assert_array_equal(out[1], correction)
        np.testing.assert_array_equal(feats[3 * idx], f_cmd)
        np.testing.assert_array_equal(out[2], th)
        np.testing.assert_array_equal(feats, calibration_features(readings[None], th[None])[0])
        assert g == g_ref
