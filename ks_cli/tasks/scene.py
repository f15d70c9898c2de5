"""What the controller knows of the scene: `PerceivedScene`, from the depth camera (or, with
``--no-perception``, from an explicit ground-truth oracle, labelled as such).

The perceived scene holds the object's class, centroid, size and long axis, the receptacle's
footprint centre and yaw, and the table plane's height, all from one depth cloud through
`ks_cli.perception.pipeline.perceive`. Heights the controller needs come from the table plane
and the classes' nominal sizes (catalogue priors), never from the simulator's layout.

`reperceive_held` looks again while the hand holds the object. The arm and hand are in the
camera's view, so their own points are removed first with the robot's known geometry at the
encoder readings (`robot_point_mask`: every point within a hand link's capsule radius + a
margin, the link poses by forward kinematics); what is left near the expected object position is
the held object, or the function says it cannot see it (None).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ks_cli.errors import KsError
from ks_cli.sim.env import EpisodeFailure, SimEnv
from ks_cli.sim.task_config import TaskConfig
from ks_cli.transforms import matrix_from_quat_wxyz
from ks_cli.world.catalogue import CATALOGUE


@dataclass
class PerceivedScene:
    """The controller's view of the scene (world frame)."""

    object_pos: np.ndarray           # (3,) centroid
    object_width: float | None       # median extent (m); None: use the class prior
    long_axis: np.ndarray            # (3,) unit
    target_pos: np.ndarray           # (3,) receptacle's footprint centre at its nominal centre height
    target_yaw: float
    table_z: float                   # table plane height at the object
    source: str                      # "camera" or "ground_truth"
    info: dict[str, Any]


def yaw_axis(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw), np.sin(yaw), 0.0])


def ground_truth_scene(env: SimEnv) -> PerceivedScene:
    """The ``--no-perception`` oracle: the true initial poses (an explicit, labelled mode)."""
    sc = env.scene
    pos = env.data.xpos[env.obj_body].copy()
    return PerceivedScene(object_pos=pos, object_width=None, long_axis=yaw_axis(sc.object_yaw),
                          target_pos=np.asarray(sc.target_pos, dtype=float).copy(), target_yaw=float(sc.target_yaw),
                          table_z=float(env.table_height), source="ground_truth", info={})


class CameraPerception:
    """The episode's depth camera and the perception pipeline (`perceive`)."""

    def __init__(self, env: SimEnv, cfg: TaskConfig, classifier: Any, seed: int, noise_scale: float = 1.0) -> None:
        from ks_cli.perception.pipeline import PerceptionParams
        from ks_cli.world.camera import DepthNoise, Intrinsics, look_at

        pc = cfg.perception
        intr = Intrinsics().scaled(pc.width / 640.0) if pc.width != 640 else Intrinsics()
        noise = DepthNoise() if pc.noise else DepthNoise.none()
        if pc.noise and noise_scale != 1.0:
            noise = replace(noise, sigma0=noise.sigma0 * noise_scale, sigma_z2=noise.sigma_z2 * noise_scale)
        rng = np.random.default_rng(seed)
        self.env, self.cfg, self.classifier = env, cfg, classifier
        self.camera = env.make_camera(intr, look_at(pc.camera_position, pc.camera_target), noise,
                                      int(rng.integers(2 ** 31)))
        trained = (getattr(classifier, "training_config_", None) or {}).get("perception")
        params = PerceptionParams.from_dict(trained) if trained else PerceptionParams()
        self.params = replace(params, seed=int(seed) % (2 ** 31))
        self.viewpoint = np.asarray(pc.camera_position, dtype=float)
        self.capture_time = 0.0

    def _run(self, points: np.ndarray, classifier: Any) -> Any:
        from ks_cli.perception.pipeline import perceive

        return perceive(points, self.params, classifier, viewpoint=self.viewpoint)

    def scene(self) -> PerceivedScene:
        """Object and receptacle from one depth cloud."""
        import time

        t0 = time.perf_counter()
        # perception's organised fast path; only the pixels its image-space stride keeps are cast
        points = self.env.capture(self.camera, organised=True, stride=self.params.stride)
        self.capture_time += time.perf_counter() - t0
        try:
            result = self._run(points, self.classifier)
        except KsError as exc:
            raise EpisodeFailure("perception", f"perception failed: {exc}") from None
        return scene_from_result(result, self.cfg.object.kind, self.cfg.target.kind)

    def reperceive_held(self, expected: np.ndarray, robot_mask_fn: Any) -> np.ndarray | None:
        """The held object's centroid, robot points removed first (module docstring); None when
        nothing is left within 5 cm (horizontally) of ``expected``."""
        org = self.env.capture(self.camera, organised=True, stride=self.params.stride)
        flat = org.reshape(-1, 3).copy()
        valid = np.flatnonzero(np.isfinite(flat).all(axis=1))
        flat[valid[robot_mask_fn(flat[valid])]] = np.nan   # the robot's own points become holes
        try:
            res = self._run(flat.reshape(org.shape), None)
        except KsError:
            return None
        best = None
        for o in res.objects:
            # horizontal distance: the pipeline's shape-prior pose assumes an object standing on the
            # table, so a held object's height is not what it reports; only x, y are used
            dist = float(np.linalg.norm(np.asarray(o.centroid)[:2] - np.asarray(expected)[:2]))
            if dist < 0.05 and (best is None or dist < best[0]):
                best = (dist, np.asarray(o.centroid, dtype=float))
        return None if best is None else best[1]


def _size_ok(o: Any, label: str) -> bool:
    prior = np.sort(2.0 * CATALOGUE[label].half_extents)
    ext = np.sort(np.asarray(o.extent, dtype=float))
    return bool(np.all(np.abs(ext - prior) <= 0.35 * prior + 0.005))


def _pick(objs: list[Any], label: str) -> Any:
    cands = [o for o in objs if o.label == label]
    if not cands:
        # the task knows what it looks for: a cluster the classifier left below its confidence
        # threshold is accepted when the wanted class is among its two most probable ones and
        # its size matches the class's shape prior
        def top2(o: Any) -> list[str]:
            return sorted(o.probabilities, key=o.probabilities.get, reverse=True)[:2] if o.probabilities else []
        cands = [o for o in objs if label in top2(o) and _size_ok(o, label)]
    if not cands:
        return None
    return max(cands, key=lambda o: o.probabilities.get(label, o.confidence))


def scene_from_result(result: Any, want: str, target: str) -> PerceivedScene:
    """The `PerceivedScene` of a `PerceptionResult` for object class ``want`` and receptacle ``target``."""
    objs = list(result.objects)
    o, t = _pick(objs, want), _pick(objs, target)
    labels = sorted({ob.label for ob in objs})
    if o is None:
        raise EpisodeFailure("perception", f"perception did not find the {want} (found {labels or 'no objects'})")
    if t is None:
        raise EpisodeFailure("perception", f"perception did not find the {target} (found {labels or 'no objects'})")
    Ro = matrix_from_quat_wxyz(np.asarray(o.orientation_wxyz))
    ext = np.asarray(o.extent, dtype=float)
    long_axis = Ro[:, int(np.argmax(ext))]
    Rt = matrix_from_quat_wxyz(np.asarray(t.orientation_wxyz))
    t_ext = np.asarray(t.extent, dtype=float)
    t_major = Rt[:, int(np.argmax(t_ext[:2]))] if t_ext.size >= 2 else Rt[:, 0]
    t_yaw = float(np.arctan2(t_major[1], t_major[0]))
    a, b, c, d = np.asarray(result.table.coefficients, dtype=float)
    oc = np.asarray(o.centroid, dtype=float)

    def plane_z(x: float, y: float) -> float:
        return float(-(a * x + b * y + d) / c) if abs(c) > 1e-6 else float(oc[2] - CATALOGUE[want].half_height)

    table_z = plane_z(oc[0], oc[1])
    # the receptacle stands on the table: its footprint centre at the table height plus its
    # class's nominal half height
    tz = plane_z(t.centroid[0], t.centroid[1]) + CATALOGUE[target].half_height
    tpos = np.array([t.centroid[0], t.centroid[1], tz])
    return PerceivedScene(object_pos=oc, object_width=float(np.median(ext)), long_axis=long_axis, target_pos=tpos,
                          target_yaw=t_yaw, table_z=table_z, source="camera",
                          info={"labels": labels, "object_confidence": float(o.confidence)})


def robot_point_mask(points: np.ndarray, palm_pos: np.ndarray, palm_rot: np.ndarray, link_segments: np.ndarray,
                     link_radii: np.ndarray, margin: float = 0.006, palm_half_size: np.ndarray | None = None) -> np.ndarray:
    """True for the points (N, 3) within ``radius + margin`` of a hand link's capsule segment, or
    inside the palm box grown by ``margin``.

    ``link_segments`` (L, 2, 3) are the capsule end points in the palm frame (forward kinematics
    of the encoder readings), ``palm_pos`` / ``palm_rot`` the palm pose (forward kinematics of the
    arm's encoders), ``palm_half_size`` (3,) the palm box's half extents (palm frame).
    """
    P = np.asarray(points, dtype=float)
    if P.size == 0:
        return np.zeros(0, dtype=bool)
    R = np.asarray(palm_rot, dtype=float)
    local = (P - np.asarray(palm_pos, dtype=float)) @ R
    box = np.zeros(len(P), dtype=bool) if palm_half_size is None else \
        np.all(np.abs(local) <= np.asarray(palm_half_size, dtype=float) + margin, axis=1)
    seg = np.asarray(link_segments, dtype=float) @ np.asarray(palm_rot, dtype=float).T + np.asarray(palm_pos)
    a, b = seg[:, 0], seg[:, 1]                          # (L, 3)
    ab = b - a
    L2 = np.maximum(np.einsum("li,li->l", ab, ab), 1e-12)
    out = np.zeros(len(P), dtype=bool)
    for j in range(len(seg)):
        u = np.clip(((P - a[j]) @ ab[j]) / L2[j], 0.0, 1.0)
        near = P - (a[j] + u[:, None] * ab[j])
        out |= np.einsum("ni,ni->n", near, near) <= (link_radii[j] + margin) ** 2
    return out | box
