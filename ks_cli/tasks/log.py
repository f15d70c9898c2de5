"""The one episode-log schema: the time series of an episode and the per-trial record.

`SERIES` names every recorded time series with its unit and per-sample shape; the artifact
writer (`ks_cli.io.task_run`), the plots (`ks_cli.plots.task`) and ``--json`` read these names
from here. `TrialRecord` is one row of the ``trials`` list of ``--json`` and of the artifact.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: name -> (unit, description). Shapes: (T,) or (T, ...) as noted.
SERIES: dict[str, tuple[str, str]] = {
    "t": ("s", "simulation time"),
    "phase": ("", "index into PHASES"),
    "arm_q": ("rad", "arm joint encoders (T, 7)"),
    "hand_q": ("rad", "hand joint encoders (T, J)"),
    "hand_cmd": ("rad", "hand joint targets (T, J)"),
    "synergy": ("", "commanded synergy coefficients e (T, k)"),
    "synergy_ref": ("", "KMP reference e(tau) (T, k)"),
    "synergy_ref_std": ("", "KMP reference standard deviation (T, k)"),
    "fingertip_force": ("N", "fingertip sensor readings, pad frames (T, 5, 3)"),
    "friction_margin": ("", "sensed friction margin per finger (T, 5), NaN off contact"),
    "grip_force": ("N", "sensed grip force"),
    "force_target": ("N", "regulator's grip force target"),
    "squeeze": ("m", "regulator's squeeze amplitude"),
    "object_pos": ("m", "object position, ground truth, for the plots only (T, 3)"),
    "object_quat": ("", "object orientation (w, x, y, z), ground truth, plots only (T, 4)"),
    "poured": ("g", "ketchup poured so far (0 for other tasks)"),
}

#: Phases of an episode, in order (`phase` indexes this).
PHASES = ("perceive", "approach", "descend", "grasp", "lift", "carry", "manipulate", "place", "release",
          "retreat", "done")


class EpisodeLog:
    """Accumulates the `SERIES` samples of one episode."""

    def __init__(self) -> None:
        self._rows: dict[str, list[Any]] = {k: [] for k in SERIES}

    def append(self, **sample: Any) -> None:
        if sample.keys() != SERIES.keys():
            missing = set(SERIES) - set(sample)
            extra = set(sample) - set(SERIES)
            raise ValueError(f"episode log sample: missing {sorted(missing)}, unknown {sorted(extra)}")
        rows = self._rows
        for k, v in sample.items():   # copies as Python floats / nested lists (exact; cheaper than arrays)
            rows[k].append(v.tolist() if isinstance(v, np.ndarray) else float(v))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=float) for k, v in self._rows.items()}


@dataclass
class TrialRecord:
    """One trial of ``--trials``: what ``--json`` lists under ``trials`` (units: N, s)."""

    index: int
    seed: int
    success: bool
    failure: str                 # "" on success, else a FAILURE_KINDS entry
    reason: str
    peak_grip_force: float       # N, largest grip force while held (ground truth contact forces)
    peak_object_force: float     # N, largest contact force on the object (breakage monitor)
    metrics: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
