"""3-axis fingertip force sensing like the T40S, from MuJoCo's contact sensors.

MuJoCo's ``touch`` sensor is a scalar; here each pad's 3-axis force is the net force **the pad
exerts on what it touches**, in world coordinates, summed over the pad's contacts by MuJoCo's
``contact`` sensor (`ks_cli.sim.contact_sensors`), and expressed in the pad's frame (``x`` across
the finger, ``y`` along the distal phalanx, ``z`` the pad's outward normal). A reading is ordered

    ``[normal, tangential_1, tangential_2] = [F . z_pad, F . x_pad, F . y_pad]``  (N)

so the normal component is positive when the pad presses on an object and the three components
are one vector: the contact force the object receives (what the grasp matrix of Eq. 11 needs;
the friction cone is ``hypot(t1, t2) <= mu * normal``).

The sensor model (`TactileArray.update`): the true force is pushed into a ring buffer every call;
at the sensor rate (``sample_rate``) a new sample is taken of the true force ``latency`` ago, plus
Gaussian noise (``noise_std`` per axis), clipped to ``+-range``, and held until the next sample
(sample and hold). The four numbers are the hand's ``[tactile]`` (`ks_cli.config.TactileConfig`,
whose defaults are the T40S-like sensor's); a task scales the noise through
`TactileConfig.with_noise_scale`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from ks_cli.config import TactileConfig


@njit(cache=True)
def world_to_pad(force_world: np.ndarray, pad_rot: np.ndarray) -> np.ndarray:
    """Express world forces (P, 3) in the pad frames (rotations (P, 3, 3), pad -> world) as
    ``[normal, t1, t2]`` readings (P, 3): ``R^T f`` reordered (z, x, y)."""
    P = force_world.shape[0]
    out = np.empty((P, 3))
    for p in range(P):
        for c, axis in ((0, 2), (1, 0), (2, 1)):
            out[p, c] = (pad_rot[p, 0, axis] * force_world[p, 0] + pad_rot[p, 1, axis] * force_world[p, 1]
                         + pad_rot[p, 2, axis] * force_world[p, 2])
    return out


@njit(cache=True)
def _push_and_pick(tbuf: np.ndarray, vbuf: np.ndarray, head: int, count: int, t: float, value: np.ndarray,
                   target: float) -> tuple[int, int, int]:
    """Push ``(t, value)`` into the ring ``(tbuf, vbuf)`` (oldest at ``head``, ``count`` entries) and
    return ``(head, count, pick)``: the slot of the newest entry at or before ``target`` (else the oldest)."""
    L = tbuf.shape[0]
    k = (head + count) % L
    if count == L:   # full: drop the oldest
        head = (head + 1) % L
    else:
        count += 1
    tbuf[k] = t
    for p in range(value.shape[0]):
        for c in range(3):
            vbuf[k, p, c] = value[p, c]
    pick = head
    for i in range(count):
        j = (head + i) % L
        if tbuf[j] <= target:
            pick = j
        else:
            break
    return head, count, pick


@njit(cache=True)
def _sample(value: np.ndarray, noise: np.ndarray, add_noise: bool, limit: float, out: np.ndarray) -> None:
    """A new sample into ``out`` (P, 3): ``clip(value + noise, -limit, limit)`` (``value`` alone without noise)."""
    for p in range(value.shape[0]):
        for c in range(value.shape[1]):
            v = value[p, c] + noise[p, c] if add_noise else value[p, c]
            out[p, c] = min(max(v, -limit), limit)


@njit(cache=True)
def _tick(tbuf: np.ndarray, vbuf: np.ndarray, head: int, count: int, t: float, forces_world: np.ndarray,
          pad_rot: np.ndarray, target: float, due: bool, noise: np.ndarray, add_noise: bool, limit: float,
          out: np.ndarray) -> tuple[int, int]:
    """One `TactileArray.update`: push the true readings ``world_to_pad(forces_world, pad_rot)`` at
    ``t`` into the ring and, when a sample is ``due``, `_sample` the newest entry at least the latency
    old (``target``) into ``out``. Returns the ring's new ``(head, count)``."""
    head, count, pick = _push_and_pick(tbuf, vbuf, head, count, t, world_to_pad(forces_world, pad_rot), target)
    if due:
        _sample(vbuf[pick], noise, add_noise, limit, out)
    return head, count


def true_readings(sensors: Any, data: Any, pad_geoms: np.ndarray) -> np.ndarray:
    """The pads' noise-free, delay-free readings ``[normal, t1, t2]`` (P, 3) (N) at the current
    state, from their contact sensors (`ks_cli.sim.contact_sensors.ContactSensors`)."""
    return world_to_pad(sensors.pads(data)[0], data.geom_xmat[np.asarray(pad_geoms, dtype=int)].reshape(-1, 3, 3))


class TactileArray:
    """The five fingertip sensors (order of ``pad_geoms``: thumb, index, middle, ring, little).

    Parameters
    ----------
    model : mujoco.MjModel
    pad_geoms : int array, shape (P,)
        Pad geom ids (`ks_cli.sim.robot_handles.RobotHandles.pad_geoms`).
    sensor : TactileConfig
        Sample rate (Hz), latency (s), noise per axis (N) and range (N): the hand's ``[tactile]``
        (``hand.tactile``, validated by `ks_cli.config.load_hand`); by default the T40S-like sensor.
    seed : int or None
        Seed of the noise generator (re-applied by `reset`).

    Attributes
    ----------
    reading : array, shape (P, 3)
        The held sample (N), ``[normal, t1, t2]`` per pad.
    sample_time : float
        Simulation time (s) of the held sample.
    """

    def __init__(self, model: Any, pad_geoms: np.ndarray, sensor: TactileConfig = TactileConfig(), *,
                 seed: int | None = 0) -> None:
        self.pad_geoms = np.asarray(pad_geoms, dtype=int)
        self.sensor = sensor
        self.rate_hz = float(sensor.sample_rate)
        self.latency_s = float(sensor.latency)
        self.noise_std_n = float(sensor.noise_std)
        self.range_n = float(sensor.range)
        self.seed = seed
        dt = float(model.opt.timestep)
        self._maxlen = int(np.ceil(self.latency_s / dt)) + 8
        self.reset()

    def reset(self) -> None:
        """Clear the buffer and the held sample; re-seed the noise."""
        self._rng = np.random.default_rng(self.seed)
        self._noise_block: np.ndarray | None = None
        self._noise_k = 0
        P = self.pad_geoms.size
        self._tbuf = np.full(self._maxlen, -np.inf)   # a ring of (time, true reading), oldest first from _head
        self._vbuf = np.zeros((self._maxlen, P, 3))
        self._head, self._count = 0, 0
        self._next = -np.inf
        self.reading = np.zeros((P, 3))
        self.sample_time = -np.inf

    def _noise(self) -> np.ndarray:
        """The next sample's noise (P, 3): ``rng.normal(0, noise_std_n, (P, 3))``, drawn 256 samples
        at a time (the generator fills an array element by element, so a block holds the same
        numbers as the separate draws, in the same order; the generator serves nothing else)."""
        blk = self._noise_block
        if blk is None or self._noise_k >= blk.shape[0]:
            blk = self._noise_block = self._rng.normal(0.0, self.noise_std_n, (256, *self.reading.shape))
            self._noise_k = 0
        out = blk[self._noise_k]
        self._noise_k += 1
        return out

    def update(self, t: float, forces_world: np.ndarray, pad_rot: np.ndarray) -> np.ndarray:
        """Advance the sensor to time ``t`` (s) with the pads' true contact forces (P, 3) (world, N)
        and rotations (P, 3, 3) at that time; call it every control step.

        Returns
        -------
        reading : array, shape (P, 3)
            The sample held now (a copy), N.
        """
        due = t + 1e-12 >= self._next
        noisy = self.noise_std_n > 0
        noise = self._noise() if due and noisy else self.reading   # (unread without noise)
        out = np.empty_like(self.reading) if due else self.reading
        # the newest buffered reading at least latency_s old (else the oldest)
        self._head, self._count = _tick(self._tbuf, self._vbuf, self._head, self._count, t, forces_world, pad_rot,
                                        t - self.latency_s + 1e-12, due, noise, noisy, self.range_n, out)
        if due:
            self.reading = out
            self.sample_time = t
            period = 1.0 / self.rate_hz
            self._next = self._next + period if math.isfinite(self._next) and self._next + period > t else t + period
        return self.reading.copy()
