"""Index arrays of MuJoCo's state as slices where they can be (the control step's reads and writes).

numpy gathers an integer-array index element by element behind a fixed overhead of a few
microseconds; a basic slice is a view. The robot's handles (`ks_cli.sim.robot_handles`) keep their
per-step index arrays in this form (the arm's targets and the hand's currents, the arm model's
Jacobian columns); the observation's reads go through one compiled pass (`ks_cli.sim.state_readout`).
"""

from __future__ import annotations

import numpy as np


def as_rows(ids: np.ndarray) -> slice | np.ndarray:
    """Index ids (n,) as a slice when they form an increasing arithmetic progression, else the ids:
    ``a[as_rows(ids)]`` holds the same elements as ``a[ids]`` without numpy's gather (a basic slice is
    a view)."""
    a = np.asarray(ids, dtype=int)
    if a.size == 0:
        return slice(0, 0)
    step = int(a[1] - a[0]) if a.size > 1 else 1
    if a[0] >= 0 and step > 0 and np.array_equal(a, a[0] + step * np.arange(a.size)):
        return slice(int(a[0]), int(a[-1]) + 1, step)
    return a
