"""One episode (`rollout`, `run_episode`) or N trials (`run_trials`) of a task.

The episode loop (`rollout`), as robomimic's ``run_rollout``: the policy maps what the robot
senses to a command, the environment applies it for one control period and returns what the
robot senses next; the log samples both at its rate; the task judges the end state::

    obs = env.reset(*policy.initial_posture, settle_time)
    while (cmd := policy.act(obs)) is not None:
        obs = env.step(cmd)
        if log.due(obs.t):
            log.record(obs, policy.telemetry(), env.object_pose())
    outcome = task.success(env.truth(), env.scene, cfg)

A typed failure of the environment's monitors (a broken egg, a drop) or of the policy (an
unreachable pose, nothing perceived) ends the episode with that failure kind instead.

`run_episode` builds one (optionally randomised) episode: the environment of the scene with its
depth camera (`build_env`), the policy with its perception, and runs the loop; it returns an
`EpisodeResult` with the log's series, the metrics, the failure kind and the time split
(perception / controller / physics). `run_trials` maps `trial(index, seed, ...)` over the trial
indices (seeds ``seed + index``) in one place (`map_trials`: a `ks_cli.parallel.UnitPool`) and
summarises them (`summarise`): success rate with its Wilson interval, failures by kind, and one
row per quantity with its unit and the mean, 5th / 95th percentiles and extremes over trials.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.grasp import grip_weights
from ks_cli.control.synergy import SynergyReference, check_reference
from ks_cli.sim.env import FAILURE_KINDS, EnvParams, EpisodeFailure, SimEnv
from ks_cli.tasks.base import Outcome, Task
from ks_cli.tasks.log import EpisodeLog, TrialRecord
from ks_cli.tasks.perceived_scene import ground_truth_scene
from ks_cli.tasks.plan import HELD_PHASES
from ks_cli.tasks.policy import PolicyOptions, SynergyPolicy
from ks_cli.tasks.registry import get_task
from ks_cli.tasks.task_config import TaskConfig
from ks_cli.tasks.variation import Variation, sample_variation, with_change
from ks_cli.threads import single_threaded

#: Summary schema version of ``--json`` / the artifact's ``summary`` (2: rows per quantity).
SUMMARY_VERSION = 2


@dataclass
class EpisodeOptions:
    """Switches of one episode."""

    tactile: bool = True          # False: open loop (fixed grasp squeeze, no regulation)
    perception: bool = True       # False: the ground-truth oracle (labelled in the result)
    randomize: bool = False
    disturb: bool = False         # the labelled push on the held object (--disturb)
    seed: int = 0
    log_rate: float = 100.0       # Hz of the recorded time series
    noise_scale: float = 1.0      # multiplies the tactile and depth noise
    kernel: str = "cauchy"        # KMP kernel of the synergy reference (--kernel)
    open_loop_squeeze: float | None = None   # --no-tactile squeeze (m); None: the config's
    video_dir: str | None = None  # PNG frames here (needs an OpenGL context, e.g. MUJOCO_GL=egl)
    actuation: str = "current"   # current-driven finger motors (the paper); "position": joint position servos
    motor_network: Any = None     # ForceToCurrentMLP used in the loop (--motor-model); None: analytic
    robot: Any = None             # the `ks_cli.sim.robots.RobotChoice` (--robot); None: the generated robot
    world: Any = None             # a study condition's `ks_cli.tasks.variation.WorldChange`; None: none


@dataclass
class EpisodeResult:
    """Outcome of one episode."""

    success: bool
    reason: str
    failure: str
    metrics: dict[str, Any]
    series: dict[str, np.ndarray]
    perception: dict[str, Any]
    wall_time: float
    sim_time: float
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.sim_time / max(self.wall_time, 1e-9)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def rollout(env: SimEnv, policy: SynergyPolicy, task: Task, cfg: TaskConfig, log: EpisodeLog, *,
            settle_time: float, video: Any = None) -> Outcome:
    """Run one episode to its end (module docstring) and judge it."""
    try:
        obs = env.reset(*policy.initial_posture, settle_time)
        while (cmd := policy.act(obs)) is not None:
            obs = env.step(cmd)
            if video is not None:
                video.maybe_write(env.data)
            if log.due(obs.t):
                log.record(obs, policy.telemetry(), env.object_pose())
        return task.success(env.truth(), env.scene, cfg)
    except EpisodeFailure as exc:
        return Outcome(False, exc.kind, str(exc))


def episode_variation(cfg: TaskConfig, options: EpisodeOptions) -> tuple[Variation, int]:
    """The episode's `Variation` (randomised from the seed when asked; the push with ``disturb``)
    and the seed of the environment's sensor noise, drawn after it from the same generator."""
    rng = np.random.default_rng(options.seed)
    v = sample_variation(cfg, rng, disturb=options.disturb) if options.randomize else Variation()
    if options.disturb and not options.randomize:
        v = sample_variation(cfg, rng, disturb=True)
        v = Variation(disturbance=v.disturbance, disturbance_delay=v.disturbance_delay)
    return with_change(v, options.world), int(rng.integers(2 ** 31))


def build_env(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions, v: Variation, seed: int,
              camera: Any = None) -> SimEnv:
    """The environment of one episode's scene (``camera``: a `ks_cli.sim.env.CameraSpec`, or None)."""
    from ks_cli.control.mapping import FINGER_ORDER

    scene = get_task(cfg.task).scene(cfg, v)
    noise = options.noise_scale * v.noise_scale
    params = EnvParams(timestep=cfg.sim.timestep, control_rate=cfg.sim.control_rate, max_duration=cfg.sim.max_duration,
                       drop_height=cfg.success.drop_height, tactile_noise_scale=noise,
                       seed=seed, hand_actuation=options.actuation, held_phases=HELD_PHASES,
                       grasp_pads=tuple(FINGER_ORDER.index(f) for f in cfg.grasp.fingers), camera=camera,
                       robot=options.robot)
    return SimEnv(scene, hand, params)


@single_threaded
def run_episode(cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, classifier: Any = None,
                options: EpisodeOptions | None = None, perceiver: Any = None) -> EpisodeResult:
    """Build and run one episode.

    It runs with single-threaded BLAS: the episode's systems are small, and a result must not
    depend on the machine's thread count (a chaotic grasp amplifies a last-bit difference in a
    BLAS sum into different trials on a worker with another thread setting).

    ``perceiver(env) -> PerceivedScene`` replaces perception (tests give the controller a scene
    that differs from the truth); by default the camera + perception pipeline, or the
    ground-truth oracle with ``options.perception = False``.
    """
    from ks_cli.tasks.perceiver import OraclePerceiver, Perceiver, camera_spec, perception_params

    opt = options or EpisodeOptions()
    check_reference(ref, hand.joints)
    t_wall = time.perf_counter()
    task = get_task(cfg.task)
    v, env_seed = episode_variation(cfg, opt)
    if perceiver is None and opt.perception and cfg.perception.enabled:
        per: Any = Perceiver(cfg, classifier, perception_params(classifier, opt.seed))
        camera = camera_spec(cfg, opt.seed, opt.noise_scale * v.noise_scale, per.params.stride)
        env = build_env(cfg, hand, opt, v, env_seed, camera)
    else:
        env = build_env(cfg, hand, opt, v, env_seed)
        per = OraclePerceiver(env, perceiver or ground_truth_scene)
    popt = PolicyOptions(tactile=opt.tactile, open_loop_squeeze=opt.open_loop_squeeze, kernel=opt.kernel,
                         actuation=opt.actuation, motor_network=opt.motor_network,
                         size_bias=opt.world.size_bias if opt.world is not None else 0.0)
    policy = SynergyPolicy(task, cfg, hand, ref, palm_fk=env.arm_model.palm_fk, dt=env.dt, options=popt, perceiver=per,
                           hand_model=env.hand_model, arm=(env.arm_home, env.arm_lower, env.arm_upper))
    log = EpisodeLog(cfg.sim.max_duration, opt.log_rate, hand.n_joints, ref.k)
    video = None
    if opt.video_dir:
        from ks_cli.sim.video import FrameWriter

        video = FrameWriter(env.model, opt.video_dir)
    out = rollout(env, policy, task, cfg, log, settle_time=cfg.sim.settle_time, video=video)
    m: dict[str, Any] = dict(policy.metrics)
    m.update(out.metrics)
    m.update(env.monitors.summary(grip_weights(cfg.grasp.fingers)))
    m.update(policy.step_law.motor_metrics())
    m.update(slip_detection_metrics(env.monitors.slip_onsets, [t for t, _ in policy.step_law.slip_detections]))
    m.update(success=bool(out.success), reason=out.reason, failure=out.failure)
    per_info = _perception_info(policy.perceived, env) if policy.perceived is not None else {}
    for k in ("object_error", "target_error", "object_confidence"):
        if k in per_info:
            m[f"perception_{k}"] = per_info[k]
    wall = time.perf_counter() - t_wall
    sim_t = float(env.data.time)
    t_per = env.capture_time + policy.perception_time
    m.update(sim_time=sim_t, wall_time=wall, real_time_factor=sim_t / max(wall, 1e-9), control_steps=int(env.steps),
             perception_time=t_per, kernel=opt.kernel, true_mass=float(env.scene.object_spec.mass),
             true_force_limit=float(env.scene.object_spec.force_limit or 0.0))
    if opt.world is not None:
        m.update(opt.world.metrics())
    if env.scene.disturbance is not None:   # how long the push acted (0: the object was no longer held)
        m["push_applied_s"] = float(env.push_time)
    if video is not None:
        m["video_frames"] = video.frames
        if video.note:
            m["video_note"] = video.note
    # where the wall time went: perception (captures + pipeline), the control law (IK, hand law,
    # currents), the policy's other work (planning, the segments), physics (mj_step), the
    # environment's sensing and monitors, and the rest (build, log, loop)
    sensing = env.step_time - env.physics_time
    timing = {"perception": t_per, "controller": policy.step_law.time,
              "policy": policy.act_time - policy.step_law.time - policy.perception_time,
              "physics": env.physics_time + env.settle_physics,
              "sensing": sensing, "steps": float(env.steps)}
    timing["other"] = wall - sum(timing[k] for k in ("perception", "controller", "policy", "physics", "sensing"))
    return EpisodeResult(success=bool(out.success), reason=out.reason, failure=out.failure, metrics=m,
                         series=log.arrays(), perception=per_info, wall_time=wall, sim_time=sim_t, timing=timing)


#: s: a detection counts for a true slip whose onset lies within this window after it or before it
SLIP_MATCH = (0.1, 0.5)


def slip_detection_metrics(onsets: list[float], detections: list[float]) -> dict[str, Any]:
    """The controller's slip detections against the true slips (ground truth, after the episode):
    each true onset is matched with the first detection from ``SLIP_MATCH[0]`` s before it to
    ``SLIP_MATCH[1]`` s after it (a detection of incipient slip comes early: a negative latency);
    detections matched to no true slip are false alarms."""
    lo, hi = SLIP_MATCH
    used: set[int] = set()
    lat = []
    for t0 in onsets:
        k = next((i for i, t in enumerate(detections) if i not in used and t0 - lo <= t <= t0 + hi), None)
        if k is not None:
            used.add(k)
            lat.append(detections[k] - t0)
    out: dict[str, Any] = {"slip_detections": len(detections), "true_slips_detected": len(lat),
                           "true_slips_missed": len(onsets) - len(lat), "false_slip_detections": len(detections) - len(used)}
    if lat:
        out["slip_latency_mean"] = float(np.mean(lat))
        out["slip_latency_max"] = float(np.max(lat))
    return out


def _perception_info(per: Any, env: SimEnv) -> dict[str, Any]:
    """What was perceived and how far from the layout at the reset (ground truth, after the episode)."""
    truth_pos = env.truth_at_reset["object_pos"]
    return {"source": per.source, "object_pos": per.object_pos.tolist(), "target_pos": per.target_pos.tolist(),
            "target_yaw": per.target_yaw, "table_z": per.table_z, "object_width": per.object_width,
            "object_error": float(np.linalg.norm(per.object_pos - truth_pos)),
            "target_error": float(np.linalg.norm(per.target_pos[:2] - env.scene.target_pos[:2])), **per.info}


def trial(index: int, seed: int, cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, classifier: Any,
          options: EpisodeOptions) -> TrialRecord:
    """One randomised trial (seed ``seed``) as a `TrialRecord`."""
    opt = EpisodeOptions(**{**options.__dict__, "seed": int(seed), "log_rate": 20.0, "video_dir": None})
    res = run_episode(cfg, hand, ref, classifier, opt)
    scalars = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in res.metrics.items()
               if isinstance(v, (int, float, bool, str, np.floating, np.integer))}
    return TrialRecord(index=int(index), seed=int(seed), success=res.success, failure=res.failure, reason=res.reason,
                       peak_grip_force=float(res.metrics.get("grip_force_peak", 0.0)),
                       peak_object_force=float(res.metrics.get("peak_object_force", 0.0)), metrics=scalars)


def map_trials(fn: Any, indices: list[int], seeds: list[int], workers: int = 1, *, pool: Any = None,
               shared: dict[str, Any] | None = None, fingerprint: dict[str, Any] | None = None) -> list[TrialRecord]:
    """``[fn((i, s), **shared) for i, s in zip(indices, seeds)]`` through ``pool`` (a
    `ks_cli.parallel.UnitPool`: this process, local processes or a Dask cluster, with its checkpoint;
    default: ``workers`` local processes), in index order."""
    from ks_cli.parallel import Codec, UnitPool

    pool = pool if pool is not None else UnitPool(workers=workers)
    return pool.map(fn, list(zip(indices, seeds)), shared=shared, fingerprint=fingerprint,
                    codec=Codec(save=_save_trial, load=_load_trial), note=_successes)


def run_trials(cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, classifier: Any = None, *, n: int,
               seed: int, options: EpisodeOptions | None = None, workers: int = 1, pool: Any = None,
               fingerprint: dict[str, Any] | None = None) -> dict[str, Any]:
    """N episodes with seeds ``seed .. seed + n - 1``; returns ``{"trials": [TrialRecord], "summary": {...}}``.
    ``pool`` / ``fingerprint``: see `map_trials` (``fingerprint`` identifies the run in the checkpoint)."""
    opt = options or EpisodeOptions(randomize=True)
    shared = {"cfg": cfg, "hand": hand, "ref": ref, "classifier": classifier, "options": opt}
    rows = map_trials(_trial_fn, list(range(n)), [seed + i for i in range(n)], workers, pool=pool, shared=shared,
                      fingerprint=fingerprint)
    return {"trials": rows, "summary": summarise(rows, tactile=opt.tactile, randomize=opt.randomize,
                                                 seeds=(seed, seed + n - 1))}


def _trial_fn(item: tuple[int, int], *, cfg, hand, ref, classifier, options) -> TrialRecord:
    return trial(item[0], item[1], cfg, hand, ref, classifier, options)


def _successes(rows: list[TrialRecord]) -> str:
    return f"{sum(1 for r in rows if r.success)} succeeded"


def _save_trial(path: Any, rec: TrialRecord) -> None:
    """A finished trial in the checkpoint (`ks_cli.parallel.save_flat`; its metrics as a group)."""
    from ks_cli.parallel import save_flat

    save_flat(path, rec.to_dict())


def _load_trial(path: Any) -> TrialRecord:
    from ks_cli.parallel import load_flat

    d = load_flat(path)
    metrics = {k: v for k, v in d.pop("metrics", {}).items() if not k.startswith("@")}
    return TrialRecord(**d, metrics=metrics)


#: Quantities of the summary: metric -> (label, unit).
QUANTITIES = {
    "grip_force_mean": ("grip force, mean while held", "N"),
    "grip_force_peak": ("grip force, peak while held", "N"),
    "peak_object_force": ("contact force on the object, peak", "N"),
    "min_friction_margin": ("friction margin, minimum while held", ""),
    "place_error": ("placement error", "m"),
    "poured_g": ("ketchup poured", "g"),
    "on_plate_g": ("ketchup on the plate", "g"),
    "real_time_factor": ("real-time factor", "x"),
}


def summarise(rows: list[TrialRecord], *, tactile: bool, randomize: bool, seeds: tuple[int, int]) -> dict[str, Any]:
    """Success rate, Wilson interval, failures by kind and one row per quantity (module docstring)."""
    n = len(rows)
    succ = sum(1 for r in rows if r.success)
    lo, hi = wilson_interval(succ, n)
    failures = {k: 0 for k in FAILURE_KINDS}
    for r in rows:
        if not r.success:
            failures[r.failure or "misplaced"] = failures.get(r.failure or "misplaced", 0) + 1
    quantities = []
    for key, (label, unit) in QUANTITIES.items():
        vals = np.array([float(r.metrics[key]) for r in rows if key in r.metrics and np.isfinite(float(r.metrics[key]))])
        if vals.size:
            quantities.append({"quantity": key, "label": label, "unit": unit, "n": int(vals.size),
                               "mean": float(vals.mean()), "p05": float(np.percentile(vals, 5)),
                               "p95": float(np.percentile(vals, 95)), "min": float(vals.min()),
                               "max": float(vals.max())})
    return {"version": SUMMARY_VERSION, "n_trials": n, "successes": succ, "success_rate": succ / n if n else 0.0,
            "ci95_low": lo, "ci95_high": hi, "failures": {k: v for k, v in failures.items() if v},
            "quantities": quantities, "tactile": tactile, "randomize": randomize, "report_seeds": list(seeds)}
