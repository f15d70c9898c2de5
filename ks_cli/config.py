"""Configuration files (TOML, stdlib ``tomllib``) turned into frozen dataclasses.

The hand description ``ks_cli/data/hand.toml`` (package data) is the single source of the hand's joint list,
limits, nominal posture theta_0 and link sizes for every stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.errors import KsError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as a package
    import tomli as tomllib  # type: ignore[no-redef]



def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file is a `KsError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise KsError("no such config file", path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise KsError(f"not valid TOML ({exc})", path) from None
    except UnicodeDecodeError as exc:
        raise KsError(f"not UTF-8 text, as TOML must be (byte {exc.start}: damaged file or another encoding)",
                      path) from None
    except OSError as exc:
        raise KsError(f"cannot read the config ({exc.strerror or exc})", path) from None


@dataclass(frozen=True)
class ServoConfig:
    """``hand.toml`` ``[servo]``: the finger joints' position loop (the MuJoCo position servos, or
    the joint-space loop written as motor currents before contact).

    kp : stiffness (N m / rad), > 0.      kv : damping (N m s / rad), >= 0.
    joint_damping : passive joint damping (N m s / rad), >= 0.
    armature : reflected rotor inertia (kg m^2), >= 0.
    """

    kp: float = 2.0
    kv: float = 0.02
    joint_damping: float = 0.01
    armature: float = 0.0002


#: Valid ranges [lo, hi] of the ``[servo]`` keys (lo exclusive for kp, inclusive otherwise).
SERVO_RANGES: dict[str, tuple[float, float]] = {"kp": (0.0, 100.0), "kv": (0.0, 10.0), "joint_damping": (0.0, 10.0),
                                                "armature": (0.0, 0.1)}


def parse_servo(table: Any, source: str | Path) -> ServoConfig:
    """`ServoConfig` from the ``[servo]`` table: unknown keys, non-numbers and values out of
    `SERVO_RANGES` are a `KsError` naming the file and the key; missing keys take the defaults."""
    if table is None:
        return ServoConfig()
    if not isinstance(table, dict):
        raise KsError("hand config [servo] must be a table", source)
    unknown = sorted(set(table) - set(SERVO_RANGES))
    if unknown:
        raise KsError(f"hand config [servo] has unknown key(s) {', '.join(unknown)} (allowed: "
                      f"{', '.join(SERVO_RANGES)})", source)
    vals: dict[str, float] = {}
    for key, (lo, hi) in SERVO_RANGES.items():
        if key not in table:
            continue
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise KsError(f"hand config [servo] {key} must be a finite number, got {v!r}", source)
        v = float(v)
        if not ((lo < v if key == "kp" else lo <= v) and v <= hi):
            bound = f"in ({lo:g}, {hi:g}]" if key == "kp" else f"in [{lo:g}, {hi:g}]"
            raise KsError(f"hand config [servo] {key} = {v:g} is out of range (must be {bound})", source)
        vals[key] = v
    return ServoConfig(**vals)


@dataclass(frozen=True)
class HandConfig:
    """The hand: joint names, limits (rad), nominal posture theta_0 (rad) and link sizes (m).

    ``servo`` is the parsed ``[servo]`` table (`ServoConfig`); ``raw`` keeps every table of the
    TOML file (palm, fingers, thumb, actuation, tactile) for the simulated hand.
    """

    name: str
    joints: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    nominal: np.ndarray
    coupling: float
    source: str
    raw: dict[str, Any] = field(repr=False, compare=False)
    servo: ServoConfig = field(default_factory=ServoConfig)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary stored in artifacts' ``config``."""
        return {
            "name": self.name,
            "joints": list(self.joints),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "nominal": self.nominal.tolist(),
            "coupling": self.coupling,
            "source": self.source,
        }


def load_hand(path: str | Path | None = None) -> HandConfig:
    """Load and validate a hand description (default: the shipped ``ks_cli/data/hand.toml``)."""
    from ks_cli.resources import hand_config_path

    path = Path(path) if path is not None else hand_config_path()
    raw = load_toml(path)
    try:
        joints = tuple(str(j) for j in raw["joints"])
        lower = np.asarray(raw["lower"], dtype=float)
        upper = np.asarray(raw["upper"], dtype=float)
        nominal = np.asarray(raw["nominal"], dtype=float)
    except KeyError as exc:
        raise KsError(f"hand config lacks the key {exc.args[0]!r}", path) from None
    except (TypeError, ValueError) as exc:
        raise KsError(f"hand config has a non-numeric value ({exc})", path) from None
    n = len(joints)
    if n == 0 or len(set(joints)) != n:
        raise KsError("hand config needs a non-empty list of distinct joint names", path)
    for key, arr in (("lower", lower), ("upper", upper), ("nominal", nominal)):
        if arr.shape != (n,):
            raise KsError(f"hand config '{key}' has {arr.size} values for {n} joints", path)
        if not np.all(np.isfinite(arr)):
            raise KsError(f"hand config '{key}' has a non-finite value", path)
    if np.any(lower >= upper):
        raise KsError("hand config has a joint whose lower limit is not below its upper limit", path)
    if np.any(nominal < lower) or np.any(nominal > upper):
        raise KsError("hand config nominal posture lies outside the joint limits", path)
    return HandConfig(
        name=str(raw.get("name", path.stem)),
        joints=joints,
        lower=lower,
        upper=upper,
        nominal=nominal,
        coupling=float(raw.get("coupling", 1.0)),
        source=str(path),
        raw=raw,
        servo=parse_servo(raw.get("servo"), path),
    )
