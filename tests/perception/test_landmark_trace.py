"""Landmark perception for surveys: a structure's trace in cells (hand-computed cells), the camera's
altitude over a synthetic floor (known geometry), and a landmark's per-scene saturation floor."""

from __future__ import annotations

import cv2
import numpy as np

from aquacap_mjx.perception import landmarks, segment, vocab


def test_trace_is_cells_with_their_mean_position_and_top_nearest_first():
  pts = [[0.1, 0.2, 3.0], [0.2, 0.2, 3.0], [0.3, 0.2, 3.0], [0.4, 0.3, 3.0], [0.25, 0.1, 3.0]]
  pts += [[0.6 + 0.01 * i, 0.3, 3.0 + 0.1 * i] for i in range(10)]  # cell (1, 0): z 3.0 .. 3.9
  pts += [[2.2, 0.2, 1.0], [2.3, 0.2, 1.0]]  # two stray points: under TRACE_MIN_POINTS (5)
  cam = np.array([-1.0, 0.0, 2.0])
  t = landmarks.trace(np.asarray(pts), cam, 0.5)
  assert len(t) == 2
  # Nearest the camera first: cell (0, 0), mean north 0.25, east 0.2, top 3.0.
  assert t[0] == [0.25, 0.2, 3.0]
  # Cell (1, 0): mean north 0.645, east 0.3; top the 10th percentile of 3.0..3.9 = 3.09.
  assert t[1] == [0.65, 0.3, 3.09] or t[1] == [0.64, 0.3, 3.09]
  assert landmarks.trace(np.asarray(pts), cam, 0.5, max_cells=1) == t[:1]
  assert landmarks.trace(np.zeros((0, 3)), cam, 0.5) == []


def _level_camera(depth_of_camera: float, floor: float, w=160, h=120, f=95.0):
  """(depth image, K, T_world_front) of a level camera facing north over a flat floor."""
  k = np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
  t = np.eye(4)
  t[:3, :3] = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # optical z north, y down
  t[:3, 3] = [0.0, 0.0, depth_of_camera]
  v = np.arange(h)[:, None].repeat(w, 1)
  y = (v - h / 2) / f  # ray's downward slope per unit forward
  with np.errstate(divide="ignore"):
    z = np.where(y > 0.01, (floor - depth_of_camera) / y, 0.0)
  return np.where(z < 30.0, z, 0.0), k, t


def test_altitude_is_the_camera_height_over_the_floor_it_sees():
  depth, k, t = _level_camera(8.5, 10.0)
  assert abs(landmarks.altitude(depth, k, t) - 1.5) < 0.01
  assert abs(landmarks.floor_depth(landmarks.world_depth(depth, k, t)) - 10.0) < 0.01
  assert landmarks.altitude(np.zeros_like(depth), k, t) is None  # open water: nothing to tell


def _balanced(h, s, v):
  hsv = np.full((4, 4, 3), (h, s, v), np.uint8)
  return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def test_a_landmark_has_a_lower_saturation_floor_only_in_its_scene():
  sea, pool = vocab.landmark_for_scene("pipe", "sea"), vocab.landmark_for_scene("pipe", "pool")
  assert (sea.colour, sea.sat_min) == ("yellow", 45)
  assert (pool.colour, pool.sat_min) == ("orange", None)
  faded = _balanced(30, 60, 120)  # yellow hue, S 60: under yellow's own floor (90)
  assert not segment.colour_mask(faded, "yellow", None).any()
  assert segment.colour_mask(faded, "yellow", sea.sat_min).all()
  assert not segment.colour_mask(_balanced(30, 35, 120), "yellow", sea.sat_min).any()
  assert not segment.colour_mask(_balanced(60, 60, 120), "yellow", sea.sat_min).any()  # green
