"""Frame conventions: Fossen's NED/FRD outside, MuJoCo's z-up frames inside.

MuJoCo world here is NWU (x north, y west, z up) and body frames are FLU (x forward, y left, z up), so
gravity is MuJoCo's usual -z. Fossen's world NED and body FRD differ from these by a rotation of pi about
x: F = diag(1, -1, -1). Every conversion between the two goes through this module.
"""

from __future__ import annotations

import math

import jax.numpy as jp
import numpy as np

F = np.diag([1.0, -1.0, -1.0])
F6 = np.diag([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])


def wrap_deg(a: float) -> float:
  """An angle in degrees (a heading or a bearing difference) wrapped to [-180, 180)."""
  return (a + 180.0) % 360.0 - 180.0


def wrap_rad(a):
  """An angle in radians wrapped to [-pi, pi): a Python float, a NumPy or a JAX array (the float
  constants are weakly typed, so a float32 array stays float32)."""
  return (a + math.pi) % (2 * math.pi) - math.pi


def vec_frd_to_flu(v):
  """(..., 3) vector FRD -> FLU (also NED -> NWU); the map is its own inverse."""
  return v * jp.array([1.0, -1.0, -1.0]) if not isinstance(v, np.ndarray) else v * F.diagonal()


vec_flu_to_frd = vec_frd_to_flu


def twist_frd_to_flu(nu):
  """(..., 6) [linear, angular] FRD <-> FLU."""
  s = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
  return nu * (s if isinstance(nu, np.ndarray) else jp.asarray(s))


def mat3_frd_to_flu(m: np.ndarray) -> np.ndarray:
  return F @ m @ F


def mat6_frd_to_flu(m: np.ndarray) -> np.ndarray:
  return F6 @ m @ F6


def quat_nwu_to_ned(q):
  """Body-to-world quaternion (w, x, y, z): MuJoCo (NWU/FLU) <-> Fossen (NED/FRD).

  R_ned = F R_mj F, which conjugates by a rotation of pi about x: the vector part's y and z flip.
  """
  return q * (
    np.array([1.0, 1.0, -1.0, -1.0])
    if isinstance(q, np.ndarray)
    else jp.array([1.0, 1.0, -1.0, -1.0])
  )


quat_ned_to_nwu = quat_nwu_to_ned
