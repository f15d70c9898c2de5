"""A slip-aware grip regulator from the 3-axis fingertip signals (``[grasp] regulation = "slip"``).

The paper's regulator (`ks_cli.control.grasp.GripRegulator`) keeps the grip inside a fixed force
window (2.4-3.2 N for the egg), which would crush a raspberry and let a wet bottle slip. This one
follows the load the fingertips sense, in the manner of Romano et al. (2011): hold the least grip
that keeps every contact inside its friction cone with a margin, detect slip, raise the grip on
slip, and relax it again.

Every control step, per grasping contact ``i`` (readings in contact frames ``[F_n, |F_t|, 0]``):

* **Load-following target.** The load the fingertips carry is the magnitude of the sum of the
  grasping pads' sensed forces in the world, ``L = |sum_i f_i|``: the internal (squeezing) forces
  cancel in that sum, the object's weight, inertia and pushes do not. Friction holds it when
  ``mu sum_i F_n,i >= L / (1 - m*)``; with the grip ``g = w . F_n`` (`ks_cli.control.grasp.grip_weights`:
  ``sum_i F_n,i = g / mean(w)``) the grip that holds it at the margin target ``m*`` is
  ``need = L mean(w) / (mu_est (1 - m*))``, with the controller's friction estimate ``mu_est``
  (the class prior: a sensed ratio only bounds the true
  coefficient from below, so the readings cannot lower it). The target is ``max(floor, f_wrench, need, boost)``
  within ``safety x force_limit``: ``floor`` the least grip kept, ``f_wrench`` the wrench need the
  caller predicts from the class's nominal mass and the commanded acceleration (``pinv(G) w``).
  (A target from each contact's own tangential force would chase the tangential part of the
  internal squeeze at contacts that are not antipodal: it grows with the grip itself.)
  With ``load_tau`` > 0 the load is the magnitude of the sum low-passed over ``load_tau`` s (for the
  target and the rate cue below): the pads' noise adds in the raw sum's magnitude (~0.07 N on three
  pads at ~0.025 N per axis, more than a berry's weight, and tens of N/s in its rate) and averages
  out in the filtered vector.
* **Slip detection,** from sensed data only: a contact's tangential/normal ratio within
  ``detect_margin`` of the cone (``|F_t| / F_n > (1 - detect_margin) mu_est``, per finger, in the
  sensor's own frame: a pad's face contact has the pad's normal), or the
  load rising faster than ``rate_threshold`` N/s (filtered over ``rate_tau`` s) while it uses more
  than half of the grip's friction capacity (incipient slip: the load grows faster than the grip).
* **The pinch's own ratio** (``ratio_tau`` > 0). A tripod pinch's contacts are not antipodal: the
  settled grip of a grape reads tangential/normal ratios of 0.36-0.70 in the pads' frames with no
  slip at all, around the friction prior of 0.5, so the cone test above fires on the pinch itself
  (~130 false onsets per trial). With ``ratio_tau`` > 0 the readings are low-passed over
  ``ratio_tau`` s, the ratio cue is off until the grasp has settled (`learn_contact`, called when the
  squeeze hands over to the hold), and a pad's threshold is then ``max((1 - detect_margin) mu,
  r0_i + detect_margin mu)`` with ``r0_i`` its working ratio at that moment: a stuck contact reading
  ``r0_i`` shows that the true friction is at least ``r0_i``, so only a rise beyond it is slip.
* **Response.** At a slip onset the target jumps to ``(1 + boost) x`` the present grip,
  held for ``hold`` s and then relaxed with the time constant ``relax_time`` back to the
  load-following target: the least force that holds with the margin.

The squeeze ``s`` then integrates the target error as the band regulator does, with the same
hard back-off when the strongest contact exceeds ``safety x force_limit``. Detections are logged
(`detections_`: time, contact) for the episode's slip metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ks_cli.control.grasp import cone_capacity


@dataclass(frozen=True)
class SlipConfig:
    """Parameters of `SlipRegulator` (forces in N, times in s)."""

    force_limit: float           # N: the class's nominal damage threshold per contact
    floor: float = 0.15          # N: the least grip force kept (contact)
    margin_target: float = 0.5   # keep every contact this far inside its friction cone
    safety: float = 0.8          # never above safety x force_limit
    gain: float = 0.02           # squeeze amplitude change per N of force error per second
    max_rate: float = 0.05       # max squeeze amplitude change per second
    detect_margin: float = 0.1   # slip when the ratio is within this fraction of the cone
    rate_threshold: float = 2.0  # N/s of filtered load rise (with the load above half the friction capacity)
    rate_tau: float = 0.01       # s: low-pass time constant of the tangential force rate
    boost: float = 0.5           # on slip, the target jumps to (1 + boost) x the grip
    hold: float = 0.2            # s the boosted target is held
    relax_time: float = 0.3      # s: time constant of the relaxation to the load-following target
    ratio_tau: float = 0.0       # s: > 0, the ratio cue on readings low-passed over this, armed at the settled
                                 # grasp against each pad's learned working ratio (`learn_contact`); 0: raw, the prior's cone
    load_tau: float = 0.0        # s: > 0, the target and the rate cue from the load vector low-passed over this; 0: raw


@dataclass
class SlipRegulator:
    """The slip-aware grip regulator (module docstring); the interface of `GripRegulator`."""

    config: SlipConfig
    mu: float                    # the controller's friction estimate: the class prior
    s: float = 0.0
    target_: float = field(default=0.0, init=False)
    grip_: float = field(default=0.0, init=False)
    slipping_: bool = field(default=False, init=False)
    detections_: list[tuple[float, int]] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.mu_prior = float(self.mu)
        self._t = 0.0
        self._load = 0.0              # N, the filtered load
        self._load_rate = 0.0         # N/s, its filtered rate
        self._rising = False
        self._slip = np.zeros(0, dtype=np.bool_)
        self._boost = 0.0             # the boosted grip level
        self._boost_t = -np.inf       # when it was set
        self._rf: np.ndarray | None = None   # the low-passed readings (ratio_tau > 0)
        self._thr: np.ndarray | None = None  # per-pad ratio thresholds once learned (ratio_tau > 0)
        self._load_v: np.ndarray | None = None   # the low-passed load vector (load_tau > 0)

    def learn_contact(self) -> None:
        """The grasp has settled: each pad's present (low-passed) ratio is its working ratio ``r0_i``,
        and the ratio cue is armed at ``max((1 - detect_margin) mu, r0_i + detect_margin mu)``
        (module docstring; only with ``ratio_tau`` > 0)."""
        c = self.config
        if c.ratio_tau <= 0.0 or self._rf is None:
            return
        r = self._rf
        fn = r[:, 0]
        r0 = np.where(fn > c.floor, np.hypot(r[:, 1], r[:, 2]) / np.maximum(fn, 1e-9), 0.0)
        self._thr = np.maximum((1.0 - c.detect_margin) * self.mu, r0 + c.detect_margin * self.mu)
        self._slip = np.zeros(len(r0), dtype=np.bool_)

    def _load_magnitude(self, load: float | np.ndarray, dt: float) -> float:
        """The magnitude (N) of the sensed load, the one the slip cue's rate and the load-following target
        use: with ``load_tau`` > 0 of the load vector low-passed over ``load_tau`` s. The pads' noise adds
        in the raw sum's magnitude (three pads at ~0.025 N per axis: ~0.07 N, more than a berry's weight,
        and tens of N/s in its rate); it averages out in the filtered vector. A load given as its magnitude
        (a scalar) is used as it is."""
        v = np.asarray(load, dtype=float)
        tau = self.config.load_tau
        if tau > 0.0 and v.ndim == 1:
            self._load_v = v = _low_pass(self._load_v, v, dt, tau)
        return float(v) if v.ndim == 0 else _magnitude(v)

    def reset(self, s: float = 0.0) -> None:
        self.s = float(s)
        self.target_ = self.grip_ = 0.0

    def set_squeeze(self, s: float) -> None:
        """The squeeze after the caller's clamp (its servo range)."""
        self.s = float(s)

    def update(self, forces: np.ndarray, dt: float, f_wrench: float = 0.0,
               grip: np.ndarray | None = None, load: float | np.ndarray = 0.0,
               readings: np.ndarray | None = None) -> float:
        """One regulation step on the grasping contacts' forces (n, 3) ``[F_n, |F_t|, 0]`` (N), the
        load they carry (N: its world vector (3,), or its magnitude) and their raw readings ``[normal,
        t1, t2]`` (n, 3) in the sensors' frames (module docstring; default: ``forces``); returns the
        new squeeze amplitude ``s``."""
        c = self.config
        load = self._load_magnitude(load, dt)
        f = np.ascontiguousarray(forces, dtype=float).reshape(-1, 3)
        n = len(f)
        if self._slip.shape[0] != n:
            self._slip = np.zeros(n, dtype=np.bool_)
        w = np.full(n, 1.0 / max(n, 1)) if grip is None else np.asarray(grip, dtype=float)
        self._t += dt
        d = (load - self._load) / dt if self._t > dt else 0.0
        a = dt / (c.rate_tau + dt)
        self._load += a * (load - self._load)
        self._load_rate += a * (d - self._load_rate)
        r = f if readings is None else np.ascontiguousarray(readings, dtype=float).reshape(-1, 3)
        if c.ratio_tau > 0.0:   # the low-passed readings, against the learned thresholds (module docstring)
            self._rf = r = _low_pass(self._rf, r, dt, c.ratio_tau)
            thr = self._thr if self._thr is not None and len(self._thr) == n else np.full(n, np.inf)
        else:
            thr = np.full(n, (1.0 - c.detect_margin) * self.mu)
        onset, ratio, level = _detect(f, r, self._slip, thr, c.floor, w)
        capacity = self.mu * level / max(float(w.mean()), 1e-9)   # N of load the grip holds by friction
        rising = bool(self._load_rate > c.rate_threshold and self._load > 0.5 * capacity)
        if onset < 0 and rising and not self._rising:   # the load outgrows the grip: incipient slip
            onset = int(np.argmax(f[:, 1]))
        self._rising = rising
        self.grip_ = level
        self.slipping_ = bool(self._slip.any())
        if onset >= 0:   # a slip onset: the grip boosted
            self.detections_.append((self._t, int(onset)))
            self._boost = (1.0 + c.boost) * max(level, c.floor)
            self._boost_t = self._t
        age = self._t - self._boost_t
        boost = self._boost if age <= c.hold else self._boost * math.exp(-(age - c.hold) / c.relax_time)
        need = load * float(w.mean()) / cone_capacity(self.mu, c.margin_target)
        self.s, self.target_ = _step(f, self.s, level, dt, max(f_wrench, need), boost, c.floor,
                                     c.safety * c.force_limit, c.gain, c.max_rate)
        return self.s


def _low_pass(prev: np.ndarray | None, x: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """One step of a first-order low-pass over ``tau`` s of ``x``: ``prev`` moved by ``dt / (tau + dt)``
    of the way to ``x``; starts at ``x`` (no ``prev``, or another shape)."""
    if prev is None or prev.shape != x.shape:
        return x.copy()
    return prev + dt / (tau + dt) * (x - prev)


@njit(cache=True)
def _magnitude(v: np.ndarray) -> float:
    """``|v|`` of a load vector (the sum of squares in order, then its square root)."""
    acc = 0.0
    for i in range(v.shape[0]):
        acc += v[i] * v[i]
    return acc ** 0.5


@njit(cache=True)
def _detect(f: np.ndarray, r: np.ndarray, slip: np.ndarray, thr: np.ndarray, floor: float,
            w: np.ndarray) -> tuple[int, float, float]:
    """Update the per-contact slip flags (in place: a touching contact's tangential/normal ratio in
    its sensor's frame, readings ``r``, above its threshold ``thr``); returns (the contact of a slip
    onset this step or -1, its ratio, the grip ``w . F_n`` of the contact-frame forces ``f``)."""
    onset, onset_ratio, level = -1, 0.0, 0.0
    for i in range(f.shape[0]):
        level += w[i] * f[i, 0]
        fn, t = r[i, 0], math.hypot(r[i, 1], r[i, 2])
        touching = fn > floor
        ratio = t / fn if touching else 0.0
        now = touching and ratio > thr[i]
        if now and not slip[i] and onset < 0:
            onset, onset_ratio = i, ratio
        slip[i] = now
    return onset, onset_ratio, level


@njit(cache=True)
def _step(f: np.ndarray, s: float, level: float, dt: float, need: float, boost: float, floor: float,
          ceiling: float, gain: float, max_rate: float) -> tuple[float, float]:
    """The load-following target ``max(floor, need, boost)`` within the ceiling, and one integration
    step of the squeeze with the hard back-off above the ceiling: ``(s, target)``."""
    strongest = 0.0
    for i in range(f.shape[0]):
        strongest = max(strongest, f[i, 0])
    target = min(max(floor, need, boost), max(ceiling, floor))
    err = target - level
    if strongest > ceiling:   # about to damage the object: back off hard (the force loop's target too)
        err = min(err, 4.0 * (ceiling - strongest))
        target = max(min(target, level + err), 0.0)
    return s + min(max(gain * err, -max_rate), max_rate) * dt, target
