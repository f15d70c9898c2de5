"""The vectorised contact pass equals the per-contact ``mj_contactForce`` loop, bit for bit."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ks_cli.config import load_hand
from ks_cli.control.kinematics import fingertip_positions
from ks_cli.sim.contacts import active_contacts, contact_forces
from ks_cli.sim.mechanics import object_contact_forces, subtree_geoms
from ks_cli.sim.mjcf import MjcfFragment
from ks_cli.sim.robot_handles import build_robot
from ks_cli.sim.tactile import pad_contact_forces


def _reference_pad_forces(model, data, pad_geoms):
    """The per-contact loop `pad_contact_forces` replaced (the reference implementation)."""
    P = len(pad_geoms)
    force, wpoint, wsum, count = np.zeros((P, 3)), np.zeros((P, 3)), np.zeros(P), np.zeros(P, dtype=int)
    con, ncon = data.contact, data.ncon
    lut = np.full(model.ngeom, -1, dtype=int)
    lut[pad_geoms] = np.arange(P)
    f6 = np.zeros(6)
    for i in range(ncon):
        k1, k2 = lut[con.geom[i, 0]], lut[con.geom[i, 1]]
        if (k1 < 0 and k2 < 0) or con.efc_address[i] < 0:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        f2 = con.frame[i].reshape(3, 3).T @ f6[:3]
        for k, sign in ((k1, 1.0), (k2, -1.0)):
            if k >= 0:
                force[k] += sign * f2
                wpoint[k] += abs(f6[0]) * con.pos[i]
                wsum[k] += abs(f6[0])
                count[k] += 1
    point = data.geom_xpos[pad_geoms].copy()
    ok = wsum > 0
    point[ok] = wpoint[ok] / wsum[ok, None]
    return force, point, count


def _reference_object_forces(model, data, geoms):
    out = {}
    member = np.zeros(model.ngeom, dtype=bool)
    member[geoms] = True
    f6 = np.zeros(6)
    for i in range(data.ncon):
        g1, g2 = data.contact.geom[i]
        if member[g1] == member[g2] or data.contact.efc_address[i] < 0:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        f2 = data.contact.frame[i].reshape(3, 3).T @ f6[:3]
        other, f = (int(g1), f2) if member[g2] else (int(g2), -f2)
        out[other] = out[other] + f if other in out else f
    return out


@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
def test_vectorised_contact_forces_equal_the_per_contact_loop(cone):
    """A ball and a block dropped into the palm-up hand (pads touched as geom1 and as geom2, the
    ball touching pads, palm and block): every step's pad and object forces equal the loop's."""
    hand = load_hand()
    theta = hand.nominal.copy()
    theta[2] = 0.0
    tips = fingertip_positions(hand, theta) + np.array([0.0, 0.0, 0.5])
    a, b = tips[1], tips[2]
    balls = MjcfFragment(worldbody=(
        f'<body name="ball" pos="{a[0]} {a[1]} {a[2] + 0.015}"><freejoint/><geom type="sphere" size="0.012" '
        'mass="0.05" condim="4"/></body>'
        f'<body name="block" pos="{b[0]} {b[1]} {b[2] + 0.02}"><freejoint/><geom type="box" size="0.006 0.006 0.006" '
        'mass="0.02" condim="1"/></body>'))
    model, data, H = build_robot(hand, [balls], arm=False, base_pos=(0.0, 0.0, 0.5), cone=cone)
    H.set_hand_theta(data, theta)
    ball = subtree_geoms(model, "ball")
    touched = 0
    for _ in range(600):
        mujoco.mj_step(model, data)
        new = pad_contact_forces(model, data, H.pad_geoms)
        ref = _reference_pad_forces(model, data, H.pad_geoms)
        for a, b in zip(new, ref):
            np.testing.assert_array_equal(a, b)
        o_new, o_ref = object_contact_forces(model, data, ball), _reference_object_forces(model, data, ball)
        assert o_new.keys() == o_ref.keys()
        for g in o_ref:
            np.testing.assert_array_equal(o_new[g], o_ref[g])
        # the one pass of a control step (`active_contacts`) shared by both consumers: the same numbers
        cs = active_contacts(model, data)
        for a, b in zip(pad_contact_forces(model, data, H.pad_geoms, cs), ref):
            np.testing.assert_array_equal(a, b)
        import ks_cli.sim.contacts as contacts_mod  # the few-contact path against the vectorised one
        few, contacts_mod._FEW = contacts_mod._FEW, -1
        vec = active_contacts(model, data)
        contacts_mod._FEW = few
        assert (cs.index, cs.pairs, cs.row) == (vec.index, vec.pairs, vec.row)
        for a, b in ((cs.force, vec.force), (cs.normal, vec.normal), (cs.pos, vec.pos)):
            np.testing.assert_array_equal(a, b)
        o_cs = object_contact_forces(model, data, ball, cs)
        assert o_cs.keys() == o_ref.keys()
        for g in o_ref:
            np.testing.assert_array_equal(o_cs[g], o_ref[g])
        touched += int(new[2].sum() > 0)
    assert touched > 100   # the check ran on states with pad contacts
    idx, f, fn = contact_forces(model, data)
    assert idx.size == f.shape[0] == fn.size == int(np.sum(data.contact.efc_address[:data.ncon] >= 0)) > 0
