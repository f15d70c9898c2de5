"""Control from sensed data only: the controller acts on the perceived scene and the class priors,
not on the simulator's true values."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.config import load_hand
from ks_cli.control.synergy import reference_from_model
from ks_cli.tasks.perceived_scene import PerceivedScene
from ks_cli.tasks.perceiver import OraclePerceiver
from ks_cli.tasks.policy import SynergyPolicy
from ks_cli.tasks.registry import get_task
from ks_cli.tasks.rollout import EpisodeOptions, build_env
from ks_cli.tasks.task_config import load_task_config
from ks_cli.tasks.variation import Variation


@pytest.fixture(scope="module")
def egg_reference(model_path):
    from ks_cli.io.synergy_model import load_synergy_model

    return reference_from_model(load_synergy_model(model_path), "egg")


def test_controller_acts_on_the_perceived_world(egg_reference):
    """The true egg is 60 % heavier, 30 % more slippery and 1 cm away from where it is
    perceived, and the table is perceived 4 mm high: the plan and the wrench need follow the
    perception and the class priors."""
    cfg = load_task_config("egg")
    hand = load_hand()
    env = build_env(cfg, hand, EpisodeOptions(perception=False), Variation(mass_scale=1.6, friction_scale=0.7), 0)
    assert env.scene.object_spec.mass == pytest.approx(1.6 * cfg.object.mass)
    seen: dict = {}

    def perceived(e):
        true_pos = e.data.xpos[e.obj_body].copy()
        seen["true"] = true_pos
        return PerceivedScene(object_pos=true_pos + np.array([0.01, -0.005, 0.0]), object_width=None,
                              long_axis=np.array([0.0, 1.0, 0.0]),
                              target_pos=np.asarray(e.scene.target_pos) + [0.004, 0.0, 0.0], target_yaw=0.0,
                              table_z=e.table_height + 0.004, source="test", info={})

    policy = SynergyPolicy(get_task("egg"), cfg, hand, egg_reference, palm_fk=env.arm_model.palm_fk, dt=env.dt,
                           perceiver=OraclePerceiver(env, perceived))
    obs = env.reset(*policy.initial_posture, cfg.sim.settle_time)
    cmd = policy.act(obs)   # perceives (the given scene) and plans; the approach's first command
    assert cmd is not None and cmd.phase == "approach"
    per, g, ctx = policy.perceived, policy.grasp, policy.context
    # the grasp centre is the perceived one, not the true one
    np.testing.assert_allclose(g.centre[:2], per.object_pos[:2], atol=1e-12)
    assert np.linalg.norm(g.centre[:2] - seen["true"][:2]) > 0.01
    assert g.table_z == pytest.approx(per.table_z)
    # the palm's planned pose puts the hand's grasp centre on the perceived object
    np.testing.assert_allclose(g.p_grasp + g.R @ policy.hand_plan.mapping.center_palm,
                               g.centre + [0.0, 0.0, g.raise_], atol=1e-9)
    # the chamber is chosen on the perceived tray (shifted 4 mm)
    from ks_cli.world.receptacles import chamber_centres_world

    perceived_chambers = chamber_centres_world(np.asarray(per.target_pos), 0.0, env.scene.target_spec)[:, :2]
    assert np.min(np.linalg.norm(perceived_chambers - ctx.placement.xy, axis=1)) < 1e-12
    # the controller's priors are the class's nominal values, not the episode's truth
    law = policy.step_law
    assert law.prior.mass == cfg.object.mass and law.ctrl.regulator.mu == cfg.object.friction
    assert law.ctrl.prior.mass != pytest.approx(env.scene.object_spec.mass)


def test_the_observation_is_the_encoders_and_forward_kinematics_of_this_step():
    """`SimEnv.step`'s observation holds, in one new buffer per step, exactly what MuJoCo's state
    holds at that step (encoders, encoder velocities, pad and palm site poses), and nothing of it
    is shared with the next step's observation."""
    cfg = load_task_config("egg")
    hand = load_hand()
    env = build_env(cfg, hand, EpisodeOptions(perception=False), Variation(), 0)
    from ks_cli.control.arm_kinematics import PANDA_HOME
    from ks_cli.sim.env import Command

    theta = np.clip(hand.nominal, hand.lower, hand.upper)
    env.reset(PANDA_HOME, theta, 0.05)
    h, d = env.h, env.data
    cmd = Command(PANDA_HOME + 0.05, theta, np.full(hand.n_joints, 0.2), phase="approach")
    a = env.step(cmd)
    want = {"arm_q": d.qpos[h.arm_qpos], "hand_q": d.qpos[h.hand_qpos], "hand_qdot": d.qvel[h.hand_dof],
            "pad_pos": d.site_xpos[h.pad_sites], "pad_rot": d.site_xmat[h.pad_sites].reshape(-1, 3, 3),
            "palm_pos": d.site_xpos[h.palm_site], "palm_rot": d.site_xmat[h.palm_site].reshape(3, 3)}
    for k, v in want.items():
        np.testing.assert_array_equal(getattr(a, k), v, err_msg=k)
    assert a.t == d.time and a.pad_rot.shape == (5, 3, 3)
    before = {k: getattr(a, k).copy() for k in want}
    tactile_before = a.tactile.copy()
    b = env.step(cmd)
    for k in want:   # the next step wrote its own buffers: the earlier observation is unchanged
        np.testing.assert_array_equal(getattr(a, k), before[k], err_msg=k)
        assert not np.shares_memory(getattr(a, k), getattr(b, k))
    np.testing.assert_array_equal(a.tactile, tactile_before)
    assert not np.shares_memory(a.tactile, b.tactile)
    assert not np.array_equal(a.arm_q, b.arm_q)   # the arm moved: a fresh reading, not a stale one
