"""sim/contacts.touching against MuJoCo C's own contact list (the peer reference) on a small scene:
a box resting in the floor, a sphere sunk into that box, a capsule hovering 5 mm above the floor,
and a far box, so each pair is either in contact or clearly apart."""

from __future__ import annotations

import itertools

import jax
import mujoco
import numpy as np
from mujoco import mjx

from aquacap_mjx.sim import contacts

XML = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body pos="0 0 0.098"><freejoint/><geom name="box" type="box" size="0.1 0.1 0.1"/></body>
    <body pos="0 0 0.245"><freejoint/><geom name="ball" type="sphere" size="0.05"/></body>
    <body pos="1 0 0.055" euler="0 90 0"><freejoint/>
      <geom name="rod" type="capsule" size="0.05 0.2"/></body>
    <body pos="3 3 0.5"><freejoint/><geom name="far" type="box" size="0.1 0.1 0.1"/></body>
  </worldbody>
</mujoco>
"""


def _reference(m: mujoco.MjModel, d: mujoco.MjData) -> set[frozenset[int]]:
  """Pairs in MuJoCo C's contact list at dist <= 0."""
  return {frozenset(map(int, d.contact[i].geom)) for i in range(d.ncon) if d.contact[i].dist <= 0}


def test_touching_matches_mujoco_c_contact_list():
  m = mujoco.MjModel.from_xml_string(XML)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  ref = _reference(m, d)
  ids = {n: m.geom(n).id for n in ("floor", "box", "ball", "rod", "far")}
  # the scene is built so the reference has exactly these pairs
  assert ref == {frozenset((ids["floor"], ids["box"])), frozenset((ids["box"], ids["ball"]))}

  mx = mjx.put_model(m)
  dx = jax.jit(mjx.forward)(mx, mjx.put_data(m, d))
  fn = jax.jit(contacts.touching)
  for a, b in itertools.permutations(ids.values(), 2):
    assert bool(fn(dx, a, b)) == (frozenset((a, b)) in ref), (m.geom(a).name, m.geom(b).name)
  # several others at once: any of them
  others = np.array([ids["rod"], ids["box"], ids["far"]])
  assert bool(fn(dx, ids["floor"], others))
  assert bool(fn(dx, ids["ball"], others))
  assert not bool(fn(dx, ids["far"], np.array([ids["floor"], ids["rod"]])))
  # held: every one of the "pads" touches the object (the box touches both the floor and the ball;
  # the floor touches the box but not the ball)
  assert bool(contacts.held(dx, [ids["floor"], ids["ball"]], ids["box"]))
  assert not bool(contacts.held(dx, [ids["box"], ids["ball"]], ids["floor"]))
