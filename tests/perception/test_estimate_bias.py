"""The fault-injection bias of PerceptionEstimates: a constant error on the reported target
position in the vehicle's heading frame, checked against positions worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aquacap_mjx.perception.estimates import PerceptionEstimates


def _with_bias(bias) -> PerceptionEstimates:
  est = object.__new__(PerceptionEstimates)  # _biased reads bias_frd only
  est.bias_frd = np.asarray(bias, np.float64)
  return est


def _vehicle(yaw_deg: float) -> np.ndarray:
  # NED position, body-to-world quaternion (w, x, y, z) of a pure yaw about the down axis, then
  # the body velocity.
  h = math.radians(yaw_deg) / 2.0
  return np.array([0.0, 0.0, 2.0, math.cos(h), 0.0, 0.0, math.sin(h)] + [0.0] * 6)


def test_the_bias_is_added_in_the_heading_frame_and_range_and_bearing_follow():
  target = {"visible": True, "position": [0.0, 3.0, 2.5], "range_m": 3.041, "bearing_deg": 0.0,
            "axis": [0.0, 0.0, 1.0], "confidence": 0.5}  # fmt: skip
  # Facing east (yaw 90 deg): forward is +east, right is -north, down is +down.
  got = _with_bias([0.1, 0.05, 0.02])._biased(target, _vehicle(90.0))
  assert got["position"] == pytest.approx([-0.05, 3.1, 2.52], abs=1e-9)
  assert got["range_m"] == pytest.approx(math.sqrt(0.05**2 + 3.1**2 + 0.52**2), abs=5e-4)
  assert got["bearing_deg"] == pytest.approx(math.degrees(math.atan2(0.05, 3.1)), abs=5e-3)
  # Everything else is left as perception reported it; the input is not changed.
  assert got["axis"] == [0.0, 0.0, 1.0] and got["confidence"] == 0.5
  assert target["position"] == [0.0, 3.0, 2.5]
  # Facing north, 3 cm short and 3 cm high (the fault-injection runs' bias): toward the vehicle.
  ahead = {**target, "position": [1.0, 0.0, 2.9]}
  got = _with_bias([-0.03, 0.0, -0.03])._biased(ahead, _vehicle(0.0))
  assert got["position"] == pytest.approx([0.97, 0.0, 2.87], abs=1e-9)
