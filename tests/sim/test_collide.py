"""The exact capsule-cylinder contact (sim/collide.py) against MuJoCo C's collider, field by field,
for a finger-pad-sized capsule crossing a target-sized cylinder's side at random poses, and MJX's
own SDF collider's error on the same poses (the reason the exact one exists)."""

from __future__ import annotations

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver, collision_sdf

from aquacap_mjx.sim import collide

KEY = (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER)

# float32 MJX against float64 C: positions and depths to 5 um, normals to 1e-3.
POS_TOL = 5e-6
NORMAL_TOL = 1e-3

XML = """
<mujoco>
  <worldbody>
    <body name="pad"><freejoint/><geom name="pad" type="capsule" size="0.004 0.0065"/></body>
    <body name="obj"><freejoint/><geom name="obj" type="cylinder" size="0.02 0.075"/></body>
  </worldbody>
  <contact><pair geom1="pad" geom2="obj"/></contact>
</mujoco>
"""


def _poses(n, seed=0):
  """Pad capsule crossing the cylinder's side near its middle: the cylinder at the origin with its
  axis tilted up to 20 deg, the capsule axis across it (random angle to the cylinder axis, 45-90
  deg), its centre 0.02 + 0.004 m minus a 0-1 mm penetration from the axis, up to 5 mm along it."""
  rng = np.random.default_rng(seed)
  out = []
  for _ in range(n):
    tilt = np.radians(rng.uniform(0, 20))
    axis = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    side = np.cross(axis, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, axis)
    ang = rng.uniform(0, 2 * np.pi)
    radial = np.cos(ang) * side + np.sin(ang) * up
    tangent = np.cross(axis, radial)
    cross = np.radians(rng.uniform(60, 90))
    cap_axis = np.cos(cross) * axis + np.sin(cross) * tangent
    centre = (0.024 - rng.uniform(0, 0.0004)) * radial + rng.uniform(-0.005, 0.005) * axis
    out.append((centre, _quat_z(cap_axis), _quat_z(axis)))
  return out


def _quat_z(a):
  q = np.zeros(4)
  mujoco.mju_quatZ2Vec(q, np.asarray(a, np.float64))
  return q


def _qpos(centre, qc, qo):
  return np.concatenate([centre, qc, np.zeros(3), qo])


def _contacts_c(m, d):
  mujoco.mj_forward(m, d)
  return [(c.dist, np.array(c.pos), np.array(c.frame[:3])) for c in d.contact[: d.ncon]]


def _run(m, poses, fn):
  """MJX contacts of the poses with `fn` as the capsule-cylinder collider (restored after)."""
  table = collision_driver._COLLISION_FUNC
  saved = table[KEY]
  table[KEY] = fn
  try:
    return _collide(m, poses)
  finally:
    table[KEY] = saved


def _collide(m, poses):
  mx = mjx.put_model(m)

  @jax.jit
  def coll(qpos):
    dx = mjx.make_data(mx).replace(qpos=qpos)
    c = collision_driver.collision(mx, mjx.kinematics(mx, dx))._impl.contact
    return c.dist, c.pos, c.frame[:, 0]

  out = []
  for centre, qc, qo in poses:
    out.append([np.asarray(x) for x in coll(jp.asarray(_qpos(centre, qc, qo), jp.float32))])
  return out


@pytest.fixture(scope="module")
def model():
  return mujoco.MjModel.from_xml_string(XML)


def test_exact_capsule_cylinder_matches_mujoco_c(model):
  poses = _poses(12)
  got = _run(model, poses, collide.capsule_cylinder)
  sdf = _run(model, poses, collision_sdf.capsule_cylinder)
  d = mujoco.MjData(model)
  sdf_tilt = []
  for (centre, qc, qo), (dist, pos, normal), (sd, _, sn) in zip(poses, got, sdf, strict=True):
    d.qpos[:] = _qpos(centre, qc, qo)
    ref = _contacts_c(model, d)
    assert len(ref) == 1  # C: one contact point where a capsule crosses a cylinder's side
    rd, rp, rn = ref[0]
    active = dist < 0
    assert active[0] and not active[1]  # the far end of a crossing capsule is clear of the side
    assert dist[0] == pytest.approx(rd, abs=POS_TOL)
    np.testing.assert_allclose(pos[0], rp, atol=POS_TOL)
    np.testing.assert_allclose(normal[0], rn, atol=NORMAL_TOL)
    a = sd < 0
    sdf_tilt.append(np.degrees(np.arccos(np.clip(np.abs(sn[a] @ rn), 0, 1))).max(initial=0.0))
  # MJX's SDF collider on the same poses: normals degrees off (what the exact one replaces).
  print(f"\nSDF collider normal error: max {max(sdf_tilt):.2f} deg, mean {np.mean(sdf_tilt):.2f}")
  assert max(sdf_tilt) > 1.0


def test_a_parallel_capsule_touches_along_a_line(model):
  """A capsule lying along the cylinder's side 0.3 mm deep: contacts at both ends of its segment
  (hand-computed: 6.5 mm either side of its centre, depth 0.3 mm, normal radial, from the capsule to the cylinder)."""
  centre = np.array([0.0237, 0.0, 0.01])
  up = _quat_z([0, 0, 1.0])
  ((dist, pos, normal),) = _run(model, [(centre, up, up)], collide.capsule_cylinder)
  np.testing.assert_allclose(dist, [-0.0003, -0.0003], atol=POS_TOL)
  np.testing.assert_allclose(sorted(pos[:, 2]), [0.01 - 0.0065, 0.01 + 0.0065], atol=POS_TOL)
  np.testing.assert_allclose(
    normal, [[-1.0, 0, 0], [-1.0, 0, 0]], atol=NORMAL_TOL
  )  # capsule -> cylinder


def test_install_is_idempotent_and_keeps_the_contact_count():
  saved = dict(collision_driver._COLLISION_FUNC)
  try:
    collide.install()
    collide.install()
    f = collision_driver._COLLISION_FUNC[
      (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER)
    ]
    assert f is collide.capsule_cylinder and f.ncon == 2
  finally:
    collision_driver._COLLISION_FUNC.clear()
    collision_driver._COLLISION_FUNC.update(saved)
