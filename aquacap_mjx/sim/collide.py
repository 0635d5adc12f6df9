"""An exact capsule-cylinder contact for MJX, for the finger pads on the cylindrical objects.

Owns `capsule_cylinder` (a drop-in MJX collision function) and `install()`, which registers it in
MJX's collision table for (capsule, cylinder) pairs. Does not own which pairs a scene has
(scene.py) or any other collision function.

Why: MJX 3.x finds capsule-cylinder contacts by 10 steps of gradient descent on the two SDFs
(mujoco/mjx/_src/collision_sdf.py, "TODO: improve robustness"). On a finger pad (then a 4 mm
radius capsule, 2 mm since 2026-12-25, along the approach axis) pressed on the 40 mm target it
returned the two contact points 2.5-3.4 mm
off the true contact line, normals tilted 3-4.5 deg along the approach axis and depths 0.04-0.27 mm
where MuJoCo C gives one contact at 0.30 mm with the normal square to the approach (measured, see
tests/sim/test_collide.py). Under a 65 N squeeze that tilt is a 3-5 N push along the approach axis,
zero only with the object exactly on the pads' middle and growing away from it (an unstable
balance): held objects crept along the approach at ~1 mm/s and left the fingers. The pad capsule
crosses the cylinder's side, where the exact contact is the capsule-capsule one: the closest points
of the capsule's segment and the cylinder's axis.

The function returns two contacts (the SDF version's count, so contact buffers keep their size):
(1) the closest points of the capsule segment and the cylinder axis; (2) the capsule segment's far
end against the cylinder's side (active only when the two lie side by side: a capsule parallel to
the cylinder touches along a line). Where the closest point lies on the cylinder's end face or rim
(the axis parameter is clamped) or the segment passes through the axis, both contacts fall back to
MJX's SDF result.
"""

from __future__ import annotations

import jax
import jax.numpy as jp
from mujoco.mjx._src import collision_driver, collision_sdf
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src.types import GeomType

_EPS = 1e-9
_INACTIVE = 1.0  # m: the distance reported for a contact that does not exist (positive = apart)


def _segment_segment(p0, p1, q0, q1):
  """Closest points of segments p0-p1 and q0-q1: (s, t) in [0, 1] (Ericson 2005, Real-Time
  Collision Detection, 5.1.9), with t unclamped-by-s flags: returns s, t, t_interior."""
  d1, d2, r = p1 - p0, q1 - q0, p0 - q0
  a, e, f = d1 @ d1, d2 @ d2, d2 @ r
  c, b = d1 @ r, d1 @ d2
  den = a * e - b * b
  s = jp.where(den > _EPS * a * e, jp.clip((b * f - c * e) / jp.maximum(den, _EPS), 0.0, 1.0), 0.0)
  t_raw = (b * s + f) / jp.maximum(e, _EPS)
  t = jp.clip(t_raw, 0.0, 1.0)
  # t clamped: recompute s for the clamped t.
  s = jp.where(t_raw == t, s, jp.clip((b * t - c) / jp.maximum(a, _EPS), 0.0, 1.0))
  interior = (t_raw > 0.0) & (t_raw < 1.0)
  return s, t, interior


def _side_contact(pc, q, r1, r2):
  """Capsule point pc (on its segment) against the cylinder axis point q: dist, pos, frame."""
  v = q - pc
  n = v / jp.maximum(jp.linalg.norm(v), _EPS)
  dist = jp.linalg.norm(v) - r1 - r2
  pos = pc + n * (r1 + 0.5 * dist)
  return dist, pos, mjx_math.make_frame(n)


def _exact(ca, cy):
  r1, h1 = ca.size[0], ca.size[1]
  r2, h2 = cy.size[0], cy.size[1]
  a1, a2 = ca.mat[:, 2], cy.mat[:, 2]
  p0, p1 = ca.pos - h1 * a1, ca.pos + h1 * a1
  q0, q1 = cy.pos - h2 * a2, cy.pos + h2 * a2
  s, t, interior = _segment_segment(p0, p1, q0, q1)
  pc, q = p0 + s * (p1 - p0), q0 + t * (q1 - q0)
  d_a, pos_a, fr_a = _side_contact(pc, q, r1, r2)
  # The far end of the capsule segment against the side (line contact of parallel axes).
  far = jp.where(s < 0.5, p1, p0)
  t_far_raw = (far - q0) @ (q1 - q0) / jp.maximum((q1 - q0) @ (q1 - q0), _EPS)
  far_ok = (t_far_raw > 0.0) & (t_far_raw < 1.0)
  q_far = q0 + jp.clip(t_far_raw, 0.0, 1.0) * (q1 - q0)
  d_b, pos_b, fr_b = _side_contact(far, q_far, r1, r2)
  d_b = jp.where(far_ok, d_b, _INACTIVE)
  # Valid when the axis point is on the side (not clamped to an end) and the segment stays off the
  # axis (a normal needs a direction).
  valid = interior & (jp.linalg.norm(q - pc) > 0.25 * r2)
  return valid, jp.stack([d_a, d_b]), jp.stack([pos_a, pos_b]), jp.stack([fr_a, fr_b])


@collision_sdf.collider(ncon=2)
def capsule_cylinder(ca, cy):
  """MJX collision function for a capsule (geom 1) and a cylinder (geom 2): dist (2,), pos (2, 3),
  frame (2, 3, 3), the normal frame[:, 0] pointing from the capsule to the cylinder."""
  valid, dist, pos, frame = _exact(ca, cy)
  # The SDF result where the exact side contact does not apply (end faces, rims).
  mid = 0.5 * (ca.pos + cy.pos)
  vec = ca.mat[:, 2] * ca.size[1]
  x0 = jp.array([mid - vec, mid + vec])
  sdf = jax.vmap(
    lambda x: collision_sdf._optim(collision_sdf._capsule, collision_sdf._cylinder, ca, cy, x)
  )(x0)
  return jax.tree_util.tree_map(lambda a, b: jp.where(valid, a, b), (dist, pos, frame), sdf)


_KEY = (GeomType.CAPSULE, GeomType.CYLINDER)


def install() -> None:
  """Registers the exact capsule-cylinder contact in MJX's collision table (idempotent). Models
  traced after this use it; the contact count per pair (2) is unchanged."""
  table = getattr(collision_driver, "_COLLISION_FUNC", None)
  if not isinstance(table, dict) or _KEY not in table:
    raise RuntimeError(
      "mujoco.mjx._src.collision_driver._COLLISION_FUNC has no capsule-cylinder entry: this MJX "
      "version differs from the one aquacap_mjx/sim/collide.py was written for (3.x)"
    )
  if getattr(table[_KEY], "ncon", None) != 2:
    raise RuntimeError("MJX's capsule-cylinder collider no longer returns 2 contacts")
  table[_KEY] = capsule_cylinder
