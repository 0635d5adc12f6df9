"""frames.wrap_rad and wrap_deg against the argument of a unit complex number (NumPy's np.angle)."""

import math

import jax.numpy as jp
import numpy as np
import pytest

from aquacap_mjx.sim import frames

# The points avoid the +-pi seam, where NumPy's (-pi, pi] and the wraps' [-pi, pi) differ by 2 pi.
ANGLES = np.array([0.0, 0.5, -0.5, 3.0, -3.0, 3.3, -3.3, 7.0, -7.0, 20.0, -20.0, 100.0])


def _reference(a):
  return np.angle(np.exp(1j * np.asarray(a, np.float64)))


def test_wrap_rad_of_a_jax_float32_array_matches_the_complex_argument():
  got = frames.wrap_rad(jp.asarray(ANGLES, jp.float32))
  assert got.dtype == jp.float32
  got = np.asarray(got, np.float64)
  np.testing.assert_allclose(got, _reference(ANGLES), atol=1e-4)  # float32 at 100 rad
  assert np.all((got >= -np.pi) & (got < np.pi))


@pytest.mark.parametrize("a", ANGLES.tolist())
def test_wrap_rad_of_a_python_float_matches_the_complex_argument(a):
  got = frames.wrap_rad(a)
  assert isinstance(got, float)
  assert -math.pi <= got < math.pi
  assert got == pytest.approx(float(_reference(a)), abs=1e-12)


def test_wrap_rad_maps_the_seam_to_minus_pi():
  assert frames.wrap_rad(math.pi) == pytest.approx(-math.pi)
  assert frames.wrap_rad(-math.pi) == pytest.approx(-math.pi)


@pytest.mark.parametrize("a", ANGLES.tolist())
def test_wrap_deg_matches_the_complex_argument(a):
  got = frames.wrap_deg(math.degrees(a))
  assert -180.0 <= got < 180.0
  assert got == pytest.approx(math.degrees(_reference(a)), abs=1e-9)
