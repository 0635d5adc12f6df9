"""inspect_pipe, orbit_target's structure map and search_for_target's altitude on the kinematic
test backend (tests/robot/test_navigation.py). References: the grader's own view test
(tasks/grading.py points_in_view) replayed along the flown track for the pipe's coverage, and the
known geometry of the synthetic structures."""

from __future__ import annotations

import math

import jax.numpy as jp
import numpy as np

from aquacap_mjx.robot import api as api_lib
from aquacap_mjx.tasks import grading
from tests.robot.test_navigation import KinematicBackend

FLOOR = 4.0
CROWN = FLOOR - 0.16  # a 160 mm pipe on the floor
PIPE = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 5.0]])  # an L: 6 m north, then 5 m east


def _polyline(pts, step):
  out, dirs = [], []
  for a, b in zip(pts[:-1], pts[1:], strict=True):
    n = int(round(np.linalg.norm(b - a) / step))
    u = (b - a) / np.linalg.norm(b - a)
    for i in range(n + 1):
      out.append(a + (b - a) * i / n)
      dirs.append(u)
  return np.asarray(out), np.asarray(dirs)


def _cells(points, cell=0.5):
  """[north, east, top] per 0.5 m cell of the points (the perception trace's format)."""
  keys = {}
  for p in points:
    keys.setdefault((math.floor(p[0] / cell), math.floor(p[1] / cell)), []).append(p)
  return [[*np.mean(v, axis=0)[:2], min(q[2] for q in v)] for v in keys.values()]


def _in_view(b, pts, max_range=8.0):
  """Points inside the front camera's 80 x 64 deg view within max_range of the vehicle."""
  d = pts - b.pos
  h = np.hypot(d[:, 0], d[:, 1])
  brg = (np.degrees(np.arctan2(d[:, 1], d[:, 0]) - b.yaw) + 180.0) % 360.0 - 180.0
  el = np.degrees(np.arctan2(d[:, 2], h))
  return (np.abs(brg) <= 40.0) & (np.abs(el) <= 32.0) & (np.linalg.norm(d, axis=1) <= max_range)


class PipeSource:
  """The L pipe on a flat floor; its trace is the cells of the pipe's crown points in view, plus
  (when `stray` is set) a cell of the same colour 2 m up a wall beside it."""

  name = "test"

  def __init__(self, backend, stray=False, see_m=8.0):
    self.b, self.see_m = backend, see_m
    xy, _ = _polyline(PIPE, 0.05)
    self.pts = np.c_[xy, np.full(len(xy), CROWN)]
    self.stray = np.array([[3.0, -1.6, 1.8], [3.2, -1.6, 1.9]]) if stray else None

  def estimate(self, env, target):
    return api_lib.TargetEstimate(False, None, None, 0.0, self.name)

  def observation(self, env):
    pts = self.pts[_in_view(self.b, self.pts, self.see_m)]
    if self.stray is not None:
      pts = np.r_[pts, self.stray[_in_view(self.b, self.stray)]]
    lm = {"visible": len(pts) > 0, "position": None}
    if len(pts):
      lm["seen"] = {"bearing_deg": 0.0, "nearest_m": 1.0, "top_depth_m": CROWN,
                    "trace": _cells(pts)}  # fmt: skip
    return {"vehicle": {"clearance_m": 10.0}, "landmarks": {"pipe": lm}}


def _coverage(track, start):
  """The grader's coverage (crown and 60 deg either side, every 0.25 m) over the flown track."""
  xy, dirs = _polyline(PIPE, 0.25)
  up = np.array([0.0, 0.0, -1.0])
  pts, nrm = [], []
  for p, u in zip(xy, dirs, strict=True):
    side = np.array([-u[1], u[0], 0.0])
    for a in (-60.0, 0.0, 60.0):
      r = math.radians(a)
      nrm.append(math.cos(r) * up + math.sin(r) * side)
      pts.append([p[0], p[1], CROWN - 0.08 + 0.08 * math.cos(r) * -up[2]])
  pts, nrm = jp.asarray(pts), jp.asarray(nrm)
  cfg = grading.CoverageConfig(camera_offset_body=(0.18, 0.0, -0.01))
  covered = np.zeros(len(pts), bool)
  prev = np.asarray(start, np.float64)
  for pos, yaw in track:
    c, s = math.cos(yaw), math.sin(yaw)
    rot = jp.asarray([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    for f in np.linspace(0.0, 1.0, 6):
      q = prev + f * (pos - prev)
      covered |= np.asarray(grading.points_in_view(cfg, pts, nrm, jp.asarray(q), rot))
    prev = pos
  return covered.mean()


def test_inspect_pipe_covers_an_l_shaped_pipe_from_above():
  start = [-2.5, 1.0, 3.0]
  b = KinematicBackend(start, yaw_deg=0.0)  # behind the pipe's start, off to one side
  r = api_lib.RobotAPI(b, 0, PipeSource(b)).inspect_pipe("pipe", timeout=900.0)
  assert r.ok, r
  assert r.data["inspected"] >= 0.8 * r.data["cells"], r.data
  assert _coverage(b.track, start) >= 0.8  # the grader's threshold
  # It flew down to 0.6 m above the crown (from 3.0 m deep), never lower.
  assert max(p[2] for p, _ in b.track) <= CROWN - 0.6 + 1e-6
  assert all(abs(p[2] - (CROWN - 0.6)) < 1e-6 for p, _ in b.track[3:])


def test_inspect_pipe_ignores_a_stray_patch_far_above_the_pipe():
  b = KinematicBackend([-2.5, 1.0, 3.0], yaw_deg=0.0)
  r = api_lib.RobotAPI(b, 0, PipeSource(b, stray=True)).inspect_pipe("pipe", timeout=900.0)
  assert r.ok, r
  assert min(p[2] for p, _ in b.track) >= 3.0 - 1e-6  # never climbed toward the patch


def test_inspect_pipe_looks_past_the_end_of_what_it_mapped():
  # Its colour carries only 2.5 m: the map ends short of the bend, beyond which only a look past
  # the end (and to the side) finds the rest.
  start = [-1.8, 0.2, 3.0]
  b = KinematicBackend(start, yaw_deg=0.0)
  r = api_lib.RobotAPI(b, 0, PipeSource(b, see_m=2.5)).inspect_pipe("pipe", timeout=900.0)
  assert r.ok, r
  assert _coverage(b.track, start) >= 0.8


def test_inspect_pipe_without_a_pipe_in_view_says_so():
  b = KinematicBackend([-2.5, 1.0, 3.0], yaw_deg=180.0)  # looking away
  r = api_lib.RobotAPI(b, 0, PipeSource(b)).inspect_pipe("pipe", timeout=60.0)
  assert not r.ok and r.reason == "target not visible"


class MastHullSource:
  """A round hull (radius 3 m, top 8 m deep) at the origin with a mast rising to 5 m at (1, 0):
  its trace is the 1 m cells of the disk in view (within +-40 deg and 12 m)."""

  name = "test"

  def __init__(self, backend):
    self.b = backend
    g = np.arange(-2.75, 3.0, 0.25)
    disk = np.array([[x, y, 8.0] for x in g for y in g if math.hypot(x, y) <= 3.0])
    self.pts = np.r_[disk, [[1.0, 0.0, z] for z in np.arange(5.0, 8.0, 0.25)]]

  def estimate(self, env, target):
    return api_lib.TargetEstimate(False, None, None, 0.0, self.name)

  def observation(self, env):
    d = self.pts - self.b.pos
    brg = (np.degrees(np.arctan2(d[:, 1], d[:, 0]) - self.b.yaw) + 180.0) % 360.0 - 180.0
    pts = self.pts[(np.abs(brg) <= 40.0) & (np.hypot(d[:, 0], d[:, 1]) <= 12.0)]
    lm = {"visible": len(pts) > 0, "position": [0.0, 0.0, 8.0]}
    if len(pts):
      lm["seen"] = {"bearing_deg": 0.0, "nearest_m": 1.0, "top_depth_m": float(pts[:, 2].min()),
                    "trace": _cells(pts, 1.0)}  # fmt: skip
    return {"vehicle": {"clearance_m": 10.0, "altitude_m": 12.0 - self.b.pos[2]},
            "landmarks": {"wreck": lm}}  # fmt: skip


def test_orbit_keeps_to_the_hull_top_not_the_mast_and_stays_off_the_floor():
  b = KinematicBackend([-9.0, 0.0, 9.0], yaw_deg=0.0)
  robot = api_lib.RobotAPI(b, 0, MastHullSource(b))
  r = robot.orbit_target("wreck", standoff=2.0, height=0.5, laps=1.0, timeout=600)
  assert r.ok, r
  track = [p for p, _ in b.track]
  assert all(abs(p[2] - 7.5) < 1e-6 for p in track)  # 0.5 m above the hull's top, not the mast's
  # Once closed in: horizontally 2 m (+- one cell) from the disk's edge all the way round.
  gaps = [float(np.hypot(p[0], p[1])) - 3.0 for p in track[6:]]
  assert all(1.0 <= g <= 3.0 for g in gaps), gaps
  # A ring 4 m below the top would be under the floor (12 m): it stops 0.7 m above it.
  b = KinematicBackend([-6.0, 0.0, 10.0], yaw_deg=0.0)
  api_lib.RobotAPI(b, 0, MastHullSource(b)).orbit_target("wreck", height=-4.0, laps=0.2)
  assert all(abs(p[2] - 11.3) < 1e-6 for p, _ in b.track)


class FloorSource:
  """Nothing to find; the observation reports the altitude over a floor at 10 m."""

  name = "test"

  def __init__(self, backend):
    self.b = backend

  def estimate(self, env, target):
    return api_lib.TargetEstimate(False, None, None, 0.0, self.name)

  def observation(self, env):
    return {"vehicle": {"clearance_m": 10.0, "altitude_m": 10.0 - float(self.b.pos[2])}}


def test_search_goes_down_to_the_altitude_first():
  b = KinematicBackend([0.0, 0.0, 6.2], yaw_deg=30.0)
  r = api_lib.RobotAPI(b, 0, FloorSource(b)).search_for_target("x", timeout=30.0, altitude=1.5)
  assert not r.ok
  assert abs(b.track[0][0][2] - 8.5) < 1e-9 and abs(math.degrees(b.track[0][1]) - 30.0) < 1e-9
  assert all(abs(p[2] - 8.5) < 1e-9 for p, _ in b.track)
