"""Which geoms touch, read from an MJX state's contact list.

Owns `touching`, the one test of "geom A is in contact with one of geoms B", and `held`, the
graders' "every finger pad touches the object", which the trial runner (eval/trial.py), the learned
baseline's environments (learn/envs.py) and the manipulation tests share. Does not own the
contacts themselves (MJX's collision driver and sim/collide.py).

MJX keeps a fixed-size contact list per step: a pair's slots are present whether or not the two
geoms meet, with their signed distance `dist` (negative in penetration, positive up to the pair's
margin, large when apart). A contact counts as touching when dist <= 0, as MuJoCo C's own list
holds only contacts within the margin, and no geom in the scenes sets one (MuJoCo's default, 0).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jp
from mujoco import mjx


def touching(data: mjx.Data, geom: int | jax.Array, others: int | jax.Array) -> jax.Array:
  """() bool: `geom` has a contact at dist <= 0 with any geom id in `others` (an id or an array of
  ids), in either slot of the pair. Traceable; ids may be traced values."""
  c = data._impl.contact
  others = jp.atleast_1d(jp.asarray(others))
  g0, g1 = c.geom[:, 0], c.geom[:, 1]
  pair = ((g0 == geom) & jp.isin(g1, others)) | ((g1 == geom) & jp.isin(g0, others))
  return jp.any(pair & (c.dist <= 0.0))


def held(data: mjx.Data, pads: Sequence[int], target: int | jax.Array) -> jax.Array:
  """() bool: every geom in `pads` (the finger pads) touches `target` (`touching`); the graders'
  `held`. True for no pads: callers without a gripper do not ask."""
  out = jp.array(True)
  for pad in pads:
    out = out & touching(data, pad, target)
  return out
