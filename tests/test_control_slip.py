"""The slip-aware grip regulator (`ks_cli.control.slip`): load-following target, slip detection from the
3-axis readings, boost and relaxation, the friction estimate, the ceiling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ks_cli.control.slip import SlipConfig, SlipRegulator

DT = 0.002
W = np.full(3, 0.5)   # a thumb-opposition tripod: grip = (F_thumb + F_index + F_middle) / 2


def _frames(grip: float, ratio: float = 0.0) -> np.ndarray:
    """Contact-frame forces of a balanced tripod at grip ``grip``: thumb g, fingers g / 2, each with a
    tangential load of ``ratio`` times its normal force."""
    fn = np.array([grip, grip / 2, grip / 2])
    return np.column_stack([fn, ratio * fn, np.zeros(3)])


def test_target_follows_the_sensed_load():
    """No slip: the target is the grip that holds the load L at the margin: L mean(w) / (mu (1 - m)),
    never below the floor, never above safety x limit."""
    cfg = SlipConfig(force_limit=25.0, margin_target=0.5)
    for load, want in ((0.0, cfg.floor), (0.67, 0.67 * 0.5 / (0.64 * 0.5)), (40.0, 0.8 * 25.0)):
        reg = SlipRegulator(cfg, mu=0.64)
        reg.update(_frames(1.0), DT, grip=W, load=load)
        assert reg.target_ == pytest.approx(want, rel=1e-12)
        assert reg.detections_ == []
    # the wrench need predicted from the class prior counts too
    reg = SlipRegulator(cfg, mu=0.64)
    reg.update(_frames(1.0), DT, grip=W, f_wrench=3.0, load=0.67)
    assert reg.target_ == pytest.approx(3.0)


def test_ratio_near_the_cone_is_a_slip_boosted_then_relaxed():
    """A contact's ratio within 10 % of the cone is one slip onset (a steady ratio is no new one): the
    target jumps to 1.5 x the grip for 0.2 s and then relaxes with 0.3 s towards the load-following
    target; the friction estimate stays the prior (a ratio bounds the coefficient from below only)."""
    cfg = SlipConfig(force_limit=25.0)
    reg = SlipRegulator(cfg, mu=0.64)
    readings = _frames(2.0, ratio=0.6)[:, [0, 1, 2]]   # normal, t1, t2: ratio 0.6 > 0.9 x 0.64
    reg.update(_frames(2.0), DT, grip=W, load=0.2, readings=readings)
    assert len(reg.detections_) == 1 and reg.detections_[0][1] == 0
    assert reg.mu == 0.64
    assert reg.target_ == pytest.approx(1.5 * 2.0)
    for _ in range(int(0.2 / DT) - 1):   # held, and the steady ratio is no new onset
        reg.update(_frames(2.0), DT, grip=W, load=0.2, readings=readings)
    assert len(reg.detections_) == 1 and reg.target_ == pytest.approx(3.0)
    calm = _frames(2.0, ratio=0.1)
    for _ in range(int(0.3 / DT)):       # one relaxation time later: e^-1 of the boost
        reg.update(_frames(2.0), DT, grip=W, load=0.2, readings=calm)
    assert reg.target_ == pytest.approx(3.0 * math.exp(-1.0), rel=0.02)


def test_a_load_rising_past_half_the_capacity_is_incipient_slip():
    """The load rising faster than 2 N/s while it uses more than half of the grip's friction capacity
    (mu grip / mean(w)) is an onset even below the ratio threshold; a slow rise is not."""
    cfg = SlipConfig(force_limit=25.0)
    fast, slow = SlipRegulator(cfg, mu=0.64), SlipRegulator(cfg, mu=0.64)
    cap = 0.64 * 1.0 / 0.5   # 1.28 N of load at a grip of 1 N
    for k in range(100):
        fast.update(_frames(1.0), DT, grip=W, load=min(0.2 + 10.0 * k * DT, 2.0 * cap))
        slow.update(_frames(1.0), DT, grip=W, load=0.2 + 0.5 * k * DT)
    assert len(fast.detections_) == 1
    assert slow.detections_ == []


def test_backs_off_hard_above_the_ceiling():
    cfg = SlipConfig(force_limit=2.0)     # ceiling 1.6 N
    reg = SlipRegulator(cfg, mu=0.64)
    f = _frames(2.0)                      # the thumb presses with 2 N
    s = reg.update(f, DT, grip=W, load=0.1)
    assert s < 0.0 and reg.target_ < reg.grip_


def test_the_learned_working_ratio_keeps_the_pinch_from_false_alarming():
    """``ratio_tau`` > 0: a settled pinch whose pads read ratios around the prior's cone (0.36-0.70 on a
    grape against mu 0.5) raises no onset, neither before the grasp settles (the cue is not armed)
    nor after `learn_contact` (each pad's threshold is its working ratio plus 10 % of the cone); a
    ratio rising past that is one onset. With the raw cue the same readings are an onset at once."""
    cfg = SlipConfig(force_limit=25.0, ratio_tau=0.01)
    raw = SlipRegulator(SlipConfig(force_limit=25.0), mu=0.5)
    reg = SlipRegulator(cfg, mu=0.5)
    work = np.array([[1.0, 0.70, 0.0], [0.5, 0.18, 0.0], [0.5, 0.30, 0.0]])   # ratios 0.70, 0.36, 0.60
    rng = np.random.default_rng(0)
    for _ in range(200):
        noisy = work + rng.normal(0.0, 0.01, size=work.shape)
        raw.update(_frames(1.0), DT, grip=W, load=0.05, readings=noisy)
        reg.update(_frames(1.0), DT, grip=W, load=0.05, readings=noisy)
    assert len(raw.detections_) >= 1
    assert reg.detections_ == []
    reg.learn_contact()
    for _ in range(200):
        reg.update(_frames(1.0), DT, grip=W, load=0.05, readings=work + rng.normal(0.0, 0.01, size=work.shape))
    assert reg.detections_ == []
    slipping = work.copy()
    slipping[1, 1] = 0.23   # the index pad's ratio 0.46 > its threshold max(0.9 x 0.5, 0.36 + 0.1 x 0.5) = 0.45
    for _ in range(50):
        reg.update(_frames(1.0), DT, grip=W, load=0.05, readings=slipping)
    assert len(reg.detections_) == 1 and reg.detections_[0][1] == 1


def test_the_low_passed_load_vector_takes_the_pads_noise_out_of_the_target():
    """``load_tau`` > 0: the target follows the magnitude of the low-passed load vector. A berry's weight
    (0.049 N, straight down) read through three pads' noise (0.025 N per axis each) has a raw magnitude
    biased up by the noise (mean ~0.09 N, so a target ~0.18 N against the weight's 0.10 N at mu 0.5 and
    margin 0.5); low-passed over 50 ms the vector's magnitude is the weight within a few mN, and the
    target the weight's. A scalar load is used as given (the filter needs the vector)."""
    weight = np.array([0.0, 0.0, -0.049])
    rng = np.random.default_rng(1)
    raw = SlipRegulator(SlipConfig(force_limit=25.0, floor=0.0), mu=0.5)
    filt = SlipRegulator(SlipConfig(force_limit=25.0, floor=0.0, load_tau=0.05), mu=0.5)
    t_raw, t_filt = [], []
    for k in range(1000):
        v = weight + rng.normal(0.0, 0.025 * math.sqrt(3.0), size=3)
        raw.update(_frames(1.0), DT, grip=W, load=v)
        filt.update(_frames(1.0), DT, grip=W, load=v)
        if k >= 250:   # past five time constants
            t_raw.append(raw.target_)
            t_filt.append(filt.target_)
    want = 0.049 * 0.5 / (0.5 * 0.5)
    assert np.mean(t_raw) > 1.6 * want
    assert np.mean(t_filt) == pytest.approx(want, rel=0.05)
    # the raw magnitude of a vector is what a scalar load gives
    a, b = SlipRegulator(SlipConfig(force_limit=25.0), mu=0.5), SlipRegulator(SlipConfig(force_limit=25.0), mu=0.5)
    a.update(_frames(1.0), DT, grip=W, load=np.array([0.3, 0.4, 1.2]))
    b.update(_frames(1.0), DT, grip=W, load=1.3)
    assert a.target_ == pytest.approx(b.target_, rel=1e-12)
