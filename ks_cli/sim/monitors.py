"""The environment's ground-truth monitors: breakage, drops, slip, friction margins, a sane state.

`Monitors` reads the simulator's ground truth (the object's pose, the true contact forces and
normals) that the controller never sees, and ends an episode with a typed
`ks_cli.sim.env.EpisodeFailure`: ``broken`` (a fragile object's filtered contact force above its
break limit, `ks_cli.sim.mechanics.BreakageMonitor`), ``dropped`` (the object moved more than
``drop_height`` in the hand while it should be held) and ``unstable`` (a non-finite or diverging
state). Along the way it records the episode's ground-truth metrics: the peak contact force up to
the release and from it on, slip events, the friction margins and the grasping pads' true normal
forces while held.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from ks_cli.control.grasp import friction_margin, to_contact_frames
from ks_cli.sim.env import RELEASE_PHASES, EpisodeFailure
from ks_cli.sim.surface_normals import normals_at

#: Every this many contact checks while held (every 10 control steps, 50 Hz) the least grip that holds
#: the true load is evaluated (`Monitors._least_grip`).
LEAST_GRIP_EVERY = 5


class Monitors:
    """Ground-truth checks and metrics of an episode (breakage, drops, slip, friction margin)."""

    def __init__(self, env: Any) -> None:
        import mujoco

        from ks_cli.sim.mechanics import BreakageMonitor

        self.env = env
        W = mujoco.mjtWarning   # a non-finite or diverging state: these warnings' indices in ``data.warning``
        self._bad_warnings = (int(W.mjWARN_BADQPOS), int(W.mjWARN_BADQVEL), int(W.mjWARN_BADQACC))
        spec = env.scene.object_spec
        self.breakage = BreakageMonitor(env.model, env.obj_body, spec.force_limit)
        self.fragile = spec.force_limit is not None
        self.holding = False
        self.hold_started: float | None = None
        self.obj_in_palm: np.ndarray | None = None
        self.slip_events = 0
        self._slipping = False
        self.margins: list[float] = []
        self.held_forces: list[np.ndarray] = []
        self.grasp_pads: np.ndarray = np.arange(5)
        self.broken = False
        self.dropped = False
        self.broken_force = float("nan")
        self.slip_onsets: list[float] = []   # s: the true slips' onsets (a grasping pad leaves its cone)
        self.least_grip: list[float] = []    # N: the least grip that holds the true load, while held
        self._checks = 0
        self._v_prev: tuple[float, np.ndarray] | None = None
        self._held_out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # held_contact_state's outputs
        self._views: tuple | None = None   # its inputs, views of MuJoCo's buffers (`_held_views`)
        self.peak_force_hold = 0.0      # N, filtered pair force up to the release (grasp, hold, place)
        self.peak_force_release = 0.0   # N, from the release on (the object meets its receptacle)

    def expect_held(self, held: bool, grasp_pads: np.ndarray | None = None) -> None:
        """The task declares from when to when the object must stay in the hand."""
        env = self.env
        if grasp_pads is not None and grasp_pads is not self.grasp_pads:
            self.grasp_pads = np.asarray(grasp_pads, dtype=int)
        if held and not self.holding:
            d = env.data
            Rp = d.site_xmat[env.h.palm_site].reshape(3, 3)
            self.obj_in_palm = Rp.T @ (d.xpos[env.obj_body] - d.site_xpos[env.h.palm_site])
            self.hold_started = float(d.time)
        self.holding = bool(held)

    def check_state(self) -> None:
        d = self.env.data
        n = d.warning.number   # the warnings' counters, one array (not three struct reads)
        i, j, k = self._bad_warnings
        bad = int(n[i]) + int(n[j]) + int(n[k])
        if bad or not _sane_state(d.qpos, d.qvel, 1e4):
            raise EpisodeFailure("unstable", f"unstable simulation (non-finite or diverging state at t = {d.time:.3f} s)")

    def check_contacts(self, phase: str, pads: tuple, pair_force: float) -> None:
        """Breakage, drop and slip checks at the current state: ``pads`` = (force (5, 3), point (5, 3),
        contacts (5,)) of the five pads and ``pair_force`` the object's largest total contact force
        with one other geom (`ks_cli.sim.contact_sensors.ContactSensors`), both at this state."""
        env = self.env
        d = env.data
        force = self.breakage.update(pair_force, float(d.time))
        if phase in RELEASE_PHASES:
            self.peak_force_release = max(self.peak_force_release, force)
        else:
            self.peak_force_hold = max(self.peak_force_hold, force)
        spec = env.scene.object_spec
        if self.fragile and self.breakage.broken and not self.broken:
            self.broken = True
            self.broken_force = force
            raise EpisodeFailure("broken", f"{env.scene.object_name} {'crushed' if spec.soft else 'broken'}: contact "
                                 f"force {force:.2f} N > limit {spec.force_limit:g} N at t = {d.time:.2f} s")
        if not self.holding:
            return
        gi = self.grasp_pads
        n = gi.shape[0]
        if self._held_out is None or self._held_out[0].shape[0] != n:
            self._held_out = (np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)))
        true, normals, points = self._held_out
        if self._views is None:
            self._views = self._held_views()
        geom_xpos, pad_geoms, R_obj, c_obj, gtype, size, obj_pos, mu, R_palm, p_palm = self._views
        # the true contact frames at the pads (the object's surface normal at each contact point), the
        # friction margins with the object's true friction, and how far the object moved in the palm
        least_margin, slipping, moved = held_contact_state(
            pads[0], pads[1], gi, geom_xpos[pad_geoms], R_obj, c_obj, gtype, size, obj_pos, mu, R_palm, p_palm,
            self.obj_in_palm, true, normals, points)
        if math.isfinite(least_margin):
            self.margins.append(least_margin)
        if slipping and not self._slipping:
            self.slip_events += 1
            self.slip_onsets.append(float(d.time))
        self._slipping = slipping
        self.held_forces.append(true[:, 0].copy())
        self._checks += 1
        if self._checks % LEAST_GRIP_EVERY == 0:
            self.least_grip.append(self._least_grip(normals, points))
        if moved > env.params.drop_height:
            self.dropped = True
            raise EpisodeFailure("dropped", f"{env.scene.object_name} dropped during '{phase}' at t = {d.time:.2f} s "
                                 f"(moved {moved * 100:.1f} cm in the hand)")

    def _held_views(self) -> tuple:
        """The simulator's quantities `held_contact_state` reads, as views of MuJoCo's buffers (made once:
        they follow the state as MuJoCo writes it): the geoms' positions and the pads' rows, the object
        geom's rotation, centre, type and size, the body's position, the true friction, the palm's pose."""
        env = self.env
        m, d, og, palm = env.model, env.data, env.obj_geom, env.h.palm_site
        return (d.geom_xpos, env.h.rows.pad_geoms, d.geom_xmat[og].reshape(3, 3), d.geom_xpos[og],
                int(m.geom_type[og]), m.geom_size[og], d.xpos[env.obj_body], float(env.scene.object_spec.friction),
                d.site_xmat[palm].reshape(3, 3), d.site_xpos[palm])

    def _least_grip(self, normals: np.ndarray, points: np.ndarray) -> float:
        """The least grip (N) that holds the object's true load now: the balancing contact forces
        ``pinv(G) w`` of the true wrench (weight, inertia from the object's measured acceleration,
        the push) at the true contact points, each contact's normal force at least its tangential
        share over the true friction, the thumb opposing the sum of the other fingers:
        ``max(r_thumb, sum_f r_f)`` (docs/simulation.md, "Force efficiency")."""
        import mujoco

        from ks_cli.control.grasp import GRAVITY, balancing_forces, grasp_matrix

        env = self.env
        m, d = env.model, env.data
        v6 = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, env.obj_body, v6, 0)
        t, v = float(d.time), v6[3:].copy()
        a = np.zeros(3) if self._v_prev is None or t <= self._v_prev[0] else (v - self._v_prev[1]) / (t - self._v_prev[0])
        self._v_prev = (t, v)
        spec = env.scene.object_spec
        w = np.zeros(6)
        w[:3] = spec.mass * (a - GRAVITY) - d.xfrc_applied[env.obj_body, :3]
        fb = balancing_forces(grasp_matrix(points, d.xipos[env.obj_body]), w)
        share = to_contact_frames(fb, normals)
        r = np.maximum(share[:, 1] / spec.friction, share[:, 0])   # the normal force each contact needs
        return float(max(r[0], r[1:].sum())) if len(r) > 1 else float(r[0])

    def summary(self, grip_weights: np.ndarray) -> dict[str, Any]:
        """The episode's ground-truth metrics: breakage, drops, slip events, the peak contact force
        (in all, up to the release, from it on), the grip force held (``grip_weights`` over the
        grasping pads' true normal forces: peak, mean, 5th / 95th percentiles), the fingertips'
        peak, the thumb's mean and the smallest friction margin while held."""
        out: dict[str, Any] = {"broken": self.broken, "dropped": self.dropped, "slip_events": self.slip_events,
                               "peak_object_force": float(self.breakage.peak_force),
                               "peak_object_force_hold": float(self.peak_force_hold),
                               "peak_object_force_release": float(self.peak_force_release)}
        if self.held_forces:
            F = np.array(self.held_forces)
            grip = F @ grip_weights
            grip = grip[grip > 0.05]
            out["grip_force_peak"] = float(grip.max()) if grip.size else 0.0
            out["grip_force_mean"] = float(grip.mean()) if grip.size else 0.0
            out["grip_force_p05"] = float(np.percentile(grip, 5)) if grip.size else 0.0
            out["grip_force_p95"] = float(np.percentile(grip, 95)) if grip.size else 0.0
            out["fingertip_force_peak"] = float(F.max())
            out["thumb_force_mean"] = float(F[:, 0][F[:, 0] > 0.05].mean()) if np.any(F[:, 0] > 0.05) else 0.0
        if self.margins:
            out["min_friction_margin"] = float(np.min(self.margins))
        if self.least_grip:   # force efficiency: the grip held over the least constant grip that would have held
            least = float(np.max(self.least_grip))
            out["least_grip_force"] = least
            if "grip_force_mean" in out and least > 1e-9:
                out["force_efficiency"] = out["grip_force_mean"] / least
        return out


@njit(cache=True)
def held_contact_state(force: np.ndarray, point: np.ndarray, gi: np.ndarray, pad_centres: np.ndarray,
                       R_obj: np.ndarray, c_obj: np.ndarray, gtype: int, size: np.ndarray, obj_pos: np.ndarray,
                       mu: float, R_palm: np.ndarray, p_palm: np.ndarray, obj_in_palm: np.ndarray, true: np.ndarray,
                       normals: np.ndarray, points: np.ndarray) -> tuple[float, bool, float]:
    """The grasping pads' true contact state, into ``true`` (n, 3): their forces in contact frames
    ``[F_n, |F_t|, 0]`` (the object's surface normal at each contact point; a pad pressing on nothing
    at its centre), ``normals`` and ``points`` (n, 3): the contact normals and points used. Returns
    the least friction margin with the true friction among the pads in contact (NaN: none), whether
    one slips (a margin below 0) and the distance (m) the object moved in the palm frame from
    ``obj_in_palm``."""
    n = gi.shape[0]
    f = np.empty((n, 3))
    for k in range(n):
        i = gi[k]
        f[k] = force[i]
        pressed = force[i, 0] != 0.0 or force[i, 1] != 0.0 or force[i, 2] != 0.0
        points[k] = point[i] if pressed else pad_centres[i]
    normals[:] = normals_at(R_obj, c_obj, gtype, size, points, obj_pos)
    true[:] = to_contact_frames(f, normals)
    margins = friction_margin(true, mu)
    least, slipping = np.nan, False
    for k in range(n):
        mg = margins[k]
        if math.isfinite(mg):
            least = mg if math.isnan(least) else min(least, mg)
        slipping = slipping or mg < 0.0   # NaN (no contact) compares False
    rel = R_palm.T @ (obj_pos - p_palm) - obj_in_palm
    return least, slipping, np.sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2])


@njit(cache=True)
def _sane_state(qpos: np.ndarray, qvel: np.ndarray, max_speed: float) -> bool:
    """Whether every position and velocity is finite and no velocity exceeds ``max_speed``."""
    for x in qpos:
        if not math.isfinite(x):
            return False
    for v in qvel:
        if not (abs(v) <= max_speed):   # NaN fails too
            return False
    return True
