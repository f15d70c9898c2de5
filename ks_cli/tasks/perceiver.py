"""The policy's perception: depth frames in, the scene (or the held object) out.

`Perceiver.scene(cloud)` runs the perception pipeline (`ks_cli.perception.pipeline.perceive`:
table plane, Euclidean clusters, splitting, SVM labels, poses) on one organised depth frame and
picks the task's object and receptacle (`ks_cli.tasks.perceived_scene.scene_from_result`).

`Perceiver.held_object(cloud, robot_mask, expected)` looks again while the hand holds the object.
The arm and hand are in the camera's view, so their own points are removed first with the robot's
known geometry at the encoder readings (``robot_mask``: every point within a hand link's capsule
radius + a margin, the link poses by forward kinematics); what is left within 5 cm (horizontally)
of the expected position is the held object, or it cannot be seen (None).

`camera_spec` gives the depth camera a task's perception needs (`ks_cli.sim.env.CameraSpec`): the
task config's pose and resolution, the depth noise model, a seed, and the image stride at which
the pipeline reads the frame (only those pixels are cast).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ks_cli.errors import KsError
from ks_cli.perception.voxel import valid_pixels
from ks_cli.sim.env import CameraSpec, EpisodeFailure
from ks_cli.tasks.perceived_scene import PerceivedScene, scene_from_result
from ks_cli.tasks.task_config import TaskConfig


def perception_params(classifier: Any, seed: int) -> Any:
    """The pipeline's parameters: those the classifier was trained with (else the defaults), seeded."""
    from ks_cli.perception.pipeline import PerceptionParams

    trained = (getattr(classifier, "training_config_", None) or {}).get("perception")
    params = PerceptionParams.from_dict(trained) if trained else PerceptionParams()
    return replace(params, seed=int(seed) % (2 ** 31))


def camera_spec(cfg: TaskConfig, seed: int, noise_scale: float, stride: int) -> CameraSpec:
    """The episode's depth camera (module docstring); its noise generator's seed is drawn from ``seed``."""
    from ks_cli.world.camera import DepthNoise, Intrinsics, look_at

    pc = cfg.perception
    intr = Intrinsics().scaled(pc.width / 640.0) if pc.width != 640 else Intrinsics()
    noise = DepthNoise() if pc.noise else DepthNoise.none()
    if pc.noise and noise_scale != 1.0:
        noise = replace(noise, sigma0=noise.sigma0 * noise_scale, sigma_z2=noise.sigma_z2 * noise_scale)
    rng = np.random.default_rng(seed)
    return CameraSpec(intrinsics=intr, pose=look_at(pc.camera_position, pc.camera_target), noise=noise,
                      seed=int(rng.integers(2 ** 31)), stride=int(stride))


class Perceiver:
    """Perception of the task's scene from depth frames (module docstring)."""

    can_look = True

    def __init__(self, cfg: TaskConfig, classifier: Any, params: Any) -> None:
        self.cfg, self.classifier, self.params = cfg, classifier, params
        self.viewpoint = np.asarray(cfg.perception.camera_position, dtype=float)

    def _run(self, points: np.ndarray, classifier: Any, params: Any = None) -> Any:
        """`perceive` of a frame's cast pixels (`ks_cli.sim.env.SimEnv.frame`: the grid of every
        ``stride``-th pixel, read with ``decimated=True``)."""
        from ks_cli.perception.pipeline import perceive

        return perceive(points, self.params if params is None else params, classifier, viewpoint=self.viewpoint,
                        decimated=True)

    def scene(self, cloud: np.ndarray) -> PerceivedScene:
        """The object and the receptacle from one frame's cast pixels (h, w, 3) (world frame, NaN holes)."""
        try:
            result = self._run(cloud, self.classifier)
        except KsError as exc:
            raise EpisodeFailure("perception", f"perception failed: {exc}") from None
        return scene_from_result(result, self.cfg.object.kind, self.cfg.target.kind)

    def held_object(self, cloud: np.ndarray, robot_mask: Any, expected: np.ndarray) -> np.ndarray | None:
        """The held object's centroid (3,), robot points removed first; None when nothing is left
        within 5 cm (horizontally) of ``expected``."""
        pts, idx = valid_pixels(np.ascontiguousarray(cloud, dtype=float), 1)   # the returns, in raster order
        flat = cloud.reshape(-1, 3).copy()
        flat[idx[robot_mask(pts)]] = np.nan   # the robot's own points become holes
        try:
            # a held object rests on nothing the camera sees: every cluster, not only the supported ones
            res = self._run(flat.reshape(cloud.shape), None, replace(self.params, objects="all"))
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


class OraclePerceiver:
    """The ground-truth oracle in a perceiver's place (``--no-perception``, or a test's given scene):
    ``scene_of(env) -> PerceivedScene`` is read when the policy first looks, after the reset. It is
    labelled in the result (the scene's ``source``), and it cannot look at a held object."""

    can_look = False

    def __init__(self, env: Any, scene_of: Any) -> None:
        self._env, self._scene_of = env, scene_of

    def scene(self, cloud: np.ndarray | None) -> PerceivedScene:
        return self._scene_of(self._env)
