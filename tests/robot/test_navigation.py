"""Navigation primitives (navigate_to_target, search_for_target's exploration) on a kinematic
test backend: a vehicle that goes straight to each set-point, in a 20 m x 10 m pool whose walls set
the free water ahead, with a landmark seen only inside a camera cone. The references are the known
geometry: the goal point, the straight-line distance, the bearing the landmark must show at."""

from __future__ import annotations

import concurrent.futures
import itertools
import math

import numpy as np
import pytest

from aquacap_mjx.robot import api as api_lib
from aquacap_mjx.robot import stepper as st

POOL_N, POOL_E = (-10.0, 10.0), (-5.0, 5.0)


def _quat(yaw: float) -> list[float]:
  return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


class KinematicBackend:
  """One env: each vehicle set-point is reached in a straight line at the speed limit."""

  num_envs = 1

  def __init__(self, pos, yaw_deg: float = 0.0) -> None:
    self.pos = np.asarray(pos, np.float64)
    self.yaw = math.radians(yaw_deg)
    self.t = 0.0
    self.path = 0.0
    self.track: list[tuple[np.ndarray, float]] = []

  def post(self, env, setpoints, kind, *, timeout_s, pos_tol=0.05, yaw_tol=0.05, speed_tol=0.05):
    elapsed = 0.0
    if "vehicle_yaw" in setpoints:
      dy = (float(setpoints["vehicle_yaw"]) - self.yaw + math.pi) % (2 * math.pi) - math.pi
      elapsed += abs(dy) / math.radians(45.0)
      self.yaw = float(setpoints["vehicle_yaw"])
    if "vehicle_pos" in setpoints:
      goal = np.asarray(setpoints["vehicle_pos"], np.float64)
      d = float(np.linalg.norm(goal - self.pos))
      self.path += d
      elapsed += d / float(setpoints.get("speed_limit", 0.3))
      self.pos = goal
    if kind == st.WAIT:
      elapsed = timeout_s
    elapsed = min(max(elapsed, 0.1), timeout_s)
    self.t += elapsed
    self.track.append((self.pos.copy(), self.yaw))
    f = concurrent.futures.Future()
    f.set_result(st.CommandResult("done", self.t, elapsed, {}))
    return f

  def state(self, env):
    return {"vehicle": np.array([*self.pos, *_quat(self.yaw), 0, 0, 0, 0, 0, 0]), "time": self.t}

  def sim_time(self, env):
    return self.t

  def pause(self, env):
    pass

  def resume(self, env):
    pass


def _wall_distance(pos, yaw: float) -> float:
  """Distance from pos along heading yaw to the pool's walls (the reference clearance)."""
  c, s = math.cos(yaw), math.sin(yaw)
  ts = []
  for lo, hi, p, d in ((*POOL_N, pos[0], c), (*POOL_E, pos[1], s)):
    if abs(d) > 1e-9:
      ts.append(((hi if d > 0 else lo) - p) / d)
  return min(ts)


class ConeSource:
  """A landmark seen within +-40 deg of the heading and `see_m` metres; the observation carries
  the free water ahead."""

  name = "test"

  def __init__(self, backend: KinematicBackend, landmark, see_m: float = 6.0) -> None:
    self.b, self.p, self.see_m = backend, np.asarray(landmark, np.float64), see_m
    self.seen: list[float] = []  # bearings (deg) it showed at when seen from over 1 m

  def estimate(self, env, target):
    d = self.p - self.b.pos
    brg = math.degrees(math.atan2(d[1], d[0]) - self.b.yaw)
    brg = (brg + 180.0) % 360.0 - 180.0
    vis = abs(brg) <= 40.0 and float(np.linalg.norm(d[:2])) <= self.see_m
    if vis and float(np.linalg.norm(d[:2])) > 1.0:  # (right above it, a bearing means nothing)
      self.seen.append(brg)
    return api_lib.TargetEstimate(vis, self.p.copy() if vis else None, None, 1.0, self.name)

  def observation(self, env):
    return {"vehicle": {"clearance_m": round(_wall_distance(self.b.pos, self.b.yaw), 2)}}


def test_navigate_reaches_the_point_above_the_landmark_on_a_straight_path():
  start, lm = np.array([-7.0, -2.0, 2.0]), np.array([8.3, 0.0, 3.8])
  b = KinematicBackend(start, yaw_deg=10.0)
  src = ConeSource(b, lm, see_m=100.0)
  robot = api_lib.RobotAPI(b, 0, src)
  r = robot.navigate_to_target("dock", height=0.5, leg_m=3.0, view_offset_deg=20.0, timeout=150)
  assert r.ok, r
  goal = lm - np.array([0.0, 0.0, 0.5])  # hovering 0.5 m above it
  assert np.linalg.norm(b.pos - goal) <= 0.3
  assert r.data["goal"] == pytest.approx(list(goal), abs=1e-3)
  straight = float(np.linalg.norm(goal - start))
  assert b.path <= straight * 1.01  # legs along the straight line
  # Every leg faces the landmark turned 20 deg to port: it shows 20 deg right of the heading.
  assert src.seen and all(abs(s - 20.0) < 1.0 for s in src.seen[1:])


def test_navigate_stops_short_by_the_standoff():
  b = KinematicBackend([0.0, 0.0, 5.0])
  robot = api_lib.RobotAPI(b, 0, ConeSource(b, [10.0, 0.0, 5.0], see_m=100.0))
  r = robot.navigate_to_target("tower", standoff=1.0, view_offset_deg=0.0)
  assert r.ok
  assert b.pos == pytest.approx([9.0, 0.0, 5.0], abs=0.3)


def test_navigate_without_an_estimate_says_so():
  b = KinematicBackend([0.0, 0.0, 2.0])
  robot = api_lib.RobotAPI(b, 0, ConeSource(b, [10.0, 0.0, 2.0], see_m=1.0))
  r = robot.navigate_to_target("tower")
  assert not r.ok and r.reason == "target not visible" and b.path == 0.0


def test_search_explores_toward_open_water():
  # Start in the south half facing south (a wall 3 m behind... ahead); the landmark at the north
  # end is seen only from 6 m. The most open heading is north: the search goes there and finds it.
  b = KinematicBackend([-7.0, 1.0, 2.0], yaw_deg=180.0)
  lm = np.array([8.3, 0.0, 3.8])
  src = ConeSource(b, lm, see_m=6.0)
  robot = api_lib.RobotAPI(b, 0, src)
  r = robot.search_for_target("dock", timeout=150.0, explore_m=3.0, speed=0.5)
  assert r.ok and r.reason == "found", r
  assert np.linalg.norm(b.pos[:2] - lm[:2]) <= 6.0
  # No detours: the path is the straight run north (plus nothing sideways beyond 1 m).
  assert b.path <= (lm[0] - 6.0 - (-7.0)) + 3.0 + 1e-6
  assert max(abs(p[1] - 1.0) for p, _ in b.track) < 1e-6


def test_search_turns_back_at_a_wall():
  # Facing the east wall 1 m away in a 1 m-wide strip of the view: the turn finds more water.
  b = KinematicBackend([0.0, 4.0, 2.0], yaw_deg=90.0)
  src = ConeSource(b, [9.0, -4.0, 3.0], see_m=5.0)
  robot = api_lib.RobotAPI(b, 0, src)
  r = robot.search_for_target("dock", timeout=300.0, explore_m=2.0, speed=0.5)
  assert r.ok, r
  assert all(POOL_N[0] < p[0] < POOL_N[1] and POOL_E[0] < p[1] < POOL_E[1] for p, _ in b.track)


def test_search_turns_back_out_of_a_dead_end():
  # goto_charge_station trial 4 (session 13): a leg south ended with under 2 explore_m of water
  # ahead and to either side, and the only open water lay behind. The search turned in place there
  # for its whole timeout (it ruled out every heading that leads back). Here: legs of 4 m need 8 m
  # of water; from 1 m north of the centre facing south, the run south ends at -3 m, where only
  # north has 8 m. The landmark at the north end is seen from 6 m: it must be found going back.
  b = KinematicBackend([1.0, 0.0, 2.0], yaw_deg=180.0)
  lm = np.array([8.3, 0.0, 3.8])
  robot = api_lib.RobotAPI(b, 0, ConeSource(b, lm, see_m=6.0))
  r = robot.search_for_target("dock", timeout=150.0, explore_m=4.0, speed=0.5)
  assert r.ok and r.reason == "found", r
  assert np.linalg.norm(b.pos[:2] - lm[:2]) <= 6.0
  assert min(p[0] for p, _ in b.track) == pytest.approx(-3.0, abs=1e-6)  # the dead end


def test_search_with_room_for_a_leg_nowhere_flies_half_the_free_water():
  # Legs of 6 m need 12 m of water; at the pool's centre no heading has it (10 m north and south):
  # one leg of 5 m toward the most open heading (north, on a tie the nearer to its yaw), then the
  # 15 m behind it have room: back south 6 m, and with 9 m left there, half of it, not back north.
  b = KinematicBackend([0.0, 0.0, 2.0], yaw_deg=0.0)
  robot = api_lib.RobotAPI(b, 0, ConeSource(b, [-8.0, 0.0, 3.0], see_m=4.0))
  r = robot.search_for_target("dock", timeout=200.0, explore_m=6.0, speed=0.5, glance_deg=0.0)
  assert r.ok and r.reason == "found", r
  xs = [p[0] for p, _ in b.track]
  assert max(xs) == pytest.approx(5.0, abs=1e-6)  # half of the 10 m north
  assert all(POOL_N[0] < x < POOL_N[1] for x in xs)


class OpenWaterSource(ConeSource):
  """ConeSource in open water: 30 m of free water ahead at every heading (the Shallow scene)."""

  def observation(self, env):
    return {"vehicle": {"clearance_m": 30.0}}


def test_search_in_open_water_keeps_within_its_radius():
  # pick_pipe0_shallow trial 3 (session 14): in open water every heading has 30 m of free water,
  # so the exploration ran straight on, 50 m from the pipe by the trial's end. A landmark 3 m to
  # the south-west, seen only from 1.5 m: without a radius the search never comes back to it.
  lm = [-2.2, -2.0, 2.0]
  b = KinematicBackend([0.0, 0.0, 2.0], yaw_deg=0.0)
  r = api_lib.RobotAPI(b, 0, OpenWaterSource(b, lm, see_m=1.5)).search_for_target(
    "x", timeout=300.0, explore_m=1.5, speed=0.5
  )
  assert not r.ok and max(np.hypot(p[0], p[1]) for p, _ in b.track) > 20.0
  b = KinematicBackend([0.0, 0.0, 2.0], yaw_deg=0.0)
  r = api_lib.RobotAPI(b, 0, OpenWaterSource(b, lm, see_m=1.5)).search_for_target(
    "x", timeout=300.0, explore_m=1.5, speed=0.5, radius_m=4.0
  )
  assert r.ok and r.reason == "found", r
  assert r.data["position"] == pytest.approx(lm)
  assert all(np.hypot(p[0], p[1]) <= 4.0 + 1e-6 for p, _ in b.track)


def test_search_from_outside_its_circle_flies_to_the_centre_first():
  b = KinematicBackend([10.0, 0.0, 2.0], yaw_deg=90.0)
  robot = api_lib.RobotAPI(b, 0, OpenWaterSource(b, [50.0, 0.0, 2.0], see_m=1.0))
  r = robot.search_for_target("x", timeout=120.0, explore_m=1.0, radius_m=3.0, centre=[0.0, 2.0])
  assert not r.ok and r.reason == "timeout"
  assert robot.calls[-1]["args"]["centre"] == [0.0, 2.0]  # the trial log says where it searched
  inside = [k for k, (p, _) in enumerate(b.track) if math.hypot(p[0], p[1] - 2.0) <= 3.0 + 1e-6]
  assert inside and inside == list(range(inside[0], len(b.track)))  # once in, it stays in
  way = [p for p, _ in b.track[: inside[0] + 1]]
  # the way in runs straight from the start toward the centre (looking every 0.3 m on it)
  assert all(
    abs((p[1] - 0.0) * 10.0 - (p[0] - 10.0) * -2.0) / math.hypot(10, 2) < 1e-6 for p in way
  )
  assert all(np.linalg.norm(q[:2] - p[:2]) <= 0.3 + 1e-6 for p, q in itertools.pairwise(way))


@pytest.mark.parametrize(
  "kw",
  [{"standoff": -1.0}, {"leg_m": 0.0}, {"view_offset_deg": 90.0}, {"tolerance": 0.0},
   {"timeout": 0.0}, {"speed": 0.0}, {"height": float("nan")}],
)  # fmt: skip
def test_navigate_checks_its_arguments(kw):
  b = KinematicBackend([0.0, 0.0, 2.0])
  robot = api_lib.RobotAPI(b, 0, ConeSource(b, [5.0, 0.0, 2.0]))
  with pytest.raises(api_lib.RobotAPIError):
    robot.navigate_to_target("x", **kw)


def test_search_checks_its_new_arguments():
  b = KinematicBackend([0.0, 0.0, 2.0])
  robot = api_lib.RobotAPI(b, 0, ConeSource(b, [5.0, 0.0, 2.0]))
  with pytest.raises(api_lib.RobotAPIError):
    robot.search_for_target("x", explore_m=0.1)
  with pytest.raises(api_lib.RobotAPIError):
    robot.search_for_target("x", glance_deg=120.0)
  for kw in (
    {"radius_m": 0.5},
    {"radius_m": float("inf")},
    {"centre": [1.0, 2.0]},  # a centre without a radius
    {"radius_m": 3.0, "centre": [1.0]},
    {"radius_m": 3.0, "centre": [1.0, float("nan")]},
    {"radius_m": 3.0, "centre": [100.0, 0.0]},  # beyond the workspace
  ):
    with pytest.raises(api_lib.RobotAPIError):
      robot.search_for_target("x", **kw)
  assert b.track == []  # nothing moved


class HullSource:
  """A round hull (radius 3 m, top at 8 m depth) at the origin: seen within +-40 deg of the
  heading, its "seen" entry the bearing of its centre, the nearest surface range and its top."""

  name = "test"

  def __init__(self, backend: KinematicBackend, radius: float = 3.0, top: float = 8.0) -> None:
    self.b, self.r, self.top = backend, radius, top

  def estimate(self, env, target):
    return api_lib.TargetEstimate(False, None, None, 0.0, self.name)

  def observation(self, env):
    p = self.b.pos
    brg = math.degrees(math.atan2(-p[1], -p[0]) - self.b.yaw)
    brg = (brg + 180.0) % 360.0 - 180.0
    near = float(np.hypot(p[0], p[1])) - self.r
    vis = abs(brg) <= 40.0
    lm = {"visible": vis, "position": [0.0, 0.0, self.top]}
    if vis:
      lm["seen"] = {"bearing_deg": brg, "nearest_m": near, "top_depth_m": self.top}
    return {"vehicle": {"clearance_m": near}, "landmarks": {"wreck": lm}}


def test_orbit_circles_the_hull_at_the_standoff_and_height():
  b = KinematicBackend([-9.0, 0.0, 9.0], yaw_deg=0.0)  # 6 m off the hull, facing it
  robot = api_lib.RobotAPI(b, 0, HullSource(b))
  r = robot.orbit_target("wreck", standoff=2.0, height=1.0, laps=1.0, step_m=1.0, timeout=600)
  assert r.ok, r
  assert abs(r.data["swept_deg"]) >= 360.0 and abs(r.data["turned_deg"]) >= 300.0
  # Once closed in (4 steps of at most 1 m), every point is 2 m +- 0.5 m off the surface, 1 m above
  # the top, and the track went all the way round the hull.
  track = [p for p, _ in b.track[4:]]
  gaps = [float(np.hypot(p[0], p[1])) - 3.0 for p in track]
  assert all(abs(g - 2.0) < 0.5 for g in gaps), gaps
  assert all(abs(p[2] - 7.0) < 1e-6 for p in track)
  angles = sorted(math.degrees(math.atan2(p[1], p[0])) % 360.0 for p in track)
  assert max(np.diff(angles + [angles[0] + 360.0])) < 45.0


def test_orbit_turns_to_find_a_hull_out_of_view():
  b = KinematicBackend([-6.0, 0.0, 9.0], yaw_deg=90.0)  # the hull is 90 deg to port
  robot = api_lib.RobotAPI(b, 0, HullSource(b))
  r = robot.orbit_target("wreck", laps=0.25, timeout=300)
  assert r.ok, r


def test_orbit_needs_observations_and_checks_arguments():
  b = KinematicBackend([0.0, 0.0, 2.0])

  class EstimatesOnly:  # no observation(): nothing to see a hull's surface with
    name = "x"

    def estimate(self, env, target):
      return api_lib.TargetEstimate(False, None, None, 0.0, self.name)

  robot = api_lib.RobotAPI(b, 0, EstimatesOnly())
  with pytest.raises(api_lib.RobotAPIError):
    robot.orbit_target("wreck")
  robot = api_lib.RobotAPI(b, 0, HullSource(b))
  for kw in ({"standoff": 0.0}, {"laps": 0.0}, {"step_m": 9.0}, {"timeout": -1.0}):
    with pytest.raises(api_lib.RobotAPIError):
      robot.orbit_target("wreck", **kw)


def test_a_loop_round_a_small_feature_is_not_a_lap():
  # What the camera follows is a 0.3 m post 6 m from the structure's estimated middle (a mast
  # off the hull's centre): circling it turns the heading round, but sweeps little about the
  # structure, so it is no lap; the orbit runs on until its timeout.
  class PostSource(HullSource):
    def observation(self, env):
      p = self.b.pos - np.array([6.0, 0.0, 0.0])
      brg = math.degrees(math.atan2(-p[1], -p[0]) - self.b.yaw)
      brg = (brg + 180.0) % 360.0 - 180.0
      seen = {"bearing_deg": brg, "nearest_m": float(np.hypot(p[0], p[1])) - 0.3,
              "top_depth_m": self.top}  # fmt: skip
      lm = {"visible": abs(brg) <= 40.0, "position": [0.0, 0.0, self.top], "seen": seen}
      return {"vehicle": {"clearance_m": 10.0}, "landmarks": {"wreck": lm}}

  b = KinematicBackend([6.0, -2.5, 9.0], yaw_deg=90.0)  # 2.2 m off the post, facing it
  r = api_lib.RobotAPI(b, 0, PostSource(b)).orbit_target("wreck", standoff=2.0, timeout=200)
  assert not r.ok and r.reason == "timeout"
  assert abs(r.data["turned_deg"]) >= 360.0 and abs(r.data["swept_deg"]) < 360.0


class SmallTargetSource(ConeSource):
  """A target identified only within `see_m`; from there to `cue_m` its colour is seen too small
  to identify, and the observation carries that colour's bearing (quality.cue_bearing_deg)."""

  def __init__(self, backend, target, see_m=1.0, cue_m=3.0, with_range=False) -> None:
    super().__init__(backend, target, see_m)
    self.cue_m, self.with_range = cue_m, with_range

  def _bearing(self) -> tuple[float, float]:
    d = self.p - self.b.pos
    brg = math.degrees(math.atan2(d[1], d[0]) - self.b.yaw)
    return (brg + 180.0) % 360.0 - 180.0, float(np.linalg.norm(d[:2]))

  def observation(self, env):
    obs = super().observation(env)
    brg, dist = self._bearing()
    cue = round(brg, 2) if abs(brg) <= 40.0 and self.see_m < dist <= self.cue_m else None
    q = {"reason": "too_small", "cue_bearing_deg": cue}
    if cue is not None and self.with_range:
      q["cue_range_m"] = round(dist, 3)
    obs["target"] = {"visible": False, "quality": q}
    return obs


def test_search_closes_in_on_a_target_seen_too_small():
  # 2.4 m away, 30 deg right of the heading: too small to identify from there. The search faces
  # the colour's bearing and closes in CUE_STEP_M at a time until the target is identified (1 m).
  start = np.array([0.0, 0.0, 2.0])
  tgt = start + 2.4 * np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
  b = KinematicBackend(start, yaw_deg=0.0)
  robot = api_lib.RobotAPI(b, 0, SmallTargetSource(b, tgt))
  r = robot.search_for_target("target", timeout=120.0, speed=0.5)
  assert r.ok and r.reason == "found", r
  assert np.linalg.norm(b.pos[:2] - tgt[:2]) <= 1.0
  steps = math.ceil((2.4 - 1.0) / api_lib.CUE_STEP_M - 1e-9)  # the steps straight at it
  assert b.path == pytest.approx(steps * api_lib.CUE_STEP_M, abs=1e-6)
  assert math.degrees(b.yaw) == pytest.approx(30.0, abs=1e-6)


def test_search_stops_closing_in_after_its_cue_steps():
  # The colour stays in view but the target is never identified (see_m = 0): at most CUE_STEPS
  # approaches, then the ordinary search goes on until the timeout.
  b = KinematicBackend([0.0, 0.0, 2.0], yaw_deg=0.0)
  robot = api_lib.RobotAPI(b, 0, SmallTargetSource(b, [9.0, 0.0, 2.0], see_m=0.0, cue_m=100.0))
  r = robot.search_for_target("target", timeout=60.0, speed=0.5)
  assert not r.ok and r.reason == "timeout"
  xs = [p[0] for p, _ in b.track]
  reach = api_lib.CUE_STEPS * api_lib.CUE_STEP_M
  assert max(xs) == pytest.approx(reach, abs=1e-6)  # it closed in first, no further
  assert xs.index(max(xs)) < 2 * api_lib.CUE_STEPS  # a turn and a step per approach


def test_search_closes_in_no_nearer_than_the_standoff_from_the_cue_range():
  # A target 1.4 m ahead that is never identified, its colour's range known: steps of at most
  # CUE_STEP_M bring the vehicle to 1 m (CUE_STANDOFF_M), and the approach ends there, before the
  # search turns in place (no flying over it).
  b = KinematicBackend([0.0, 0.0, 2.0], yaw_deg=0.0)
  src = SmallTargetSource(b, [1.4, 0.0, 2.0], see_m=0.0, with_range=True)
  robot = api_lib.RobotAPI(b, 0, src)
  robot.search_for_target("target", timeout=20.0, speed=0.5)
  turned = next(i for i, (_, y) in enumerate(b.track) if abs(y) > 1e-6)
  xs = [p[0] for p, _ in b.track[:turned]]
  assert max(xs) == pytest.approx(1.4 - api_lib.CUE_STANDOFF_M, abs=1e-3)
  assert all(np.diff(xs) <= api_lib.CUE_STEP_M + 1e-9)


class BandSource(ConeSource):
  """A small target identified only from `near_m` to `see_m` away (nearer, it is under the view)
  and never cued: nothing of it shows from farther."""

  def __init__(self, backend, target, near_m=0.7, see_m=1.0) -> None:
    super().__init__(backend, target, see_m)
    self.near_m = near_m

  def estimate(self, env, target):
    e = super().estimate(env, target)
    if e.visible and float(np.linalg.norm((self.p - self.b.pos)[:2])) < self.near_m:
      return api_lib.TargetEstimate(False, None, None, 0.0, self.name)
    return e


def test_search_looks_on_the_way_at_a_target_identified_only_nearby():
  # 1.6 m ahead, identified only from 0.7-1.0 m: an explore step of 3 m would carry the vehicle
  # from one side of that band to the other unseen; looking every look_m on the way finds it.
  b = KinematicBackend([-8.0, 0.0, 2.0], yaw_deg=0.0)  # the most open heading is straight ahead
  robot = api_lib.RobotAPI(b, 0, BandSource(b, [-6.4, 0.0, 2.0]))
  r = robot.search_for_target("target", timeout=120.0, explore_m=3.0, look_m=0.3)
  assert r.ok and r.reason == "found", r
  assert 0.7 <= np.linalg.norm(b.pos[:2] - [-6.4, 0.0]) <= 1.0
  with pytest.raises(api_lib.RobotAPIError):
    robot.search_for_target("target", look_m=0.0)


class FloorTargetSource:
  """A small target on the floor (z = floor) seen by a front camera whose view reaches 28 deg
  below the horizontal: identified within `see_m`, its colour cued (bearing, elevation) out to
  `cue_m`; the observation carries the camera's altitude above the floor."""

  name = "test"

  def __init__(self, backend, target, floor, see_m=1.0, cue_m=3.0) -> None:
    self.b, self.p, self.floor = backend, np.asarray(target, np.float64), floor
    self.see_m, self.cue_m = see_m, cue_m
    self.alts: list[float] = []

  def _view(self) -> tuple[float, float, float]:
    d = self.p - self.b.pos
    brg = math.degrees(math.atan2(d[1], d[0]) - self.b.yaw)
    dist = float(np.linalg.norm(d[:2]))
    return (brg + 180.0) % 360.0 - 180.0, dist, -math.degrees(math.atan2(d[2], dist))

  def estimate(self, env, target):
    brg, dist, elev = self._view()
    vis = abs(brg) <= 40.0 and elev >= -28.0 and dist <= self.see_m
    return api_lib.TargetEstimate(vis, self.p.copy() if vis else None, None, 1.0, self.name)

  def observation(self, env):
    brg, dist, elev = self._view()
    alt = self.floor - float(self.b.pos[2])
    self.alts.append(alt)
    q = {"reason": "too_small"}
    if abs(brg) <= 40.0 and elev >= -28.0 and self.see_m < dist <= self.cue_m:
      q.update(cue_bearing_deg=round(brg, 2), cue_elevation_deg=round(elev, 2))
    return {
      "vehicle": {"clearance_m": 30.0, "altitude_m": round(alt, 3)},
      "target": {"visible": False, "quality": q},
    }


def test_search_descends_toward_a_cue_low_in_the_view():
  # A target on the floor 1.4 m ahead, the camera 0.6 m above the floor: its colour shows 23 deg
  # below the horizontal. Closing in at that depth would put it below the view (37 deg down at
  # 0.8 m); the cue steps descend CUE_DESCENT_M each, to no lower than CUE_MIN_ALTITUDE_M, and it
  # is identified.
  b = KinematicBackend([0.0, 0.0, 2.4], yaw_deg=0.0)
  src = FloorTargetSource(b, [1.4, 0.0, 3.0], floor=3.0, see_m=1.0)
  r = api_lib.RobotAPI(b, 0, src).search_for_target("target", timeout=60.0, speed=0.5)
  assert r.ok and r.reason == "found", r
  assert len(b.track) <= 4  # no turn in place: a turn and a step per cue
  assert 3.0 - b.pos[2] == pytest.approx(api_lib.CUE_MIN_ALTITUDE_M, abs=1e-6)
  assert min(src.alts) >= api_lib.CUE_MIN_ALTITUDE_M - 1e-6
  zs = [p[2] for p, _ in b.track]
  assert all(0.0 <= dz <= api_lib.CUE_DESCENT_M + 1e-9 for dz in np.diff([2.4, *zs]))

  # The same search without the descent (cue elevation withheld) loses it below the view.
  class NoElevation(FloorTargetSource):
    def observation(self, env):
      obs = super().observation(env)
      obs["target"]["quality"].pop("cue_elevation_deg", None)
      return obs

  b = KinematicBackend([0.0, 0.0, 2.4], yaw_deg=0.0)
  src = NoElevation(b, [1.4, 0.0, 3.0], floor=3.0, see_m=1.0)
  r = api_lib.RobotAPI(b, 0, src).search_for_target("target", timeout=20.0, speed=0.5)
  assert not r.ok


def test_search_looks_back_at_where_the_target_was_last_seen():
  # The target lies on the floor 1.0 m ahead, the camera 0.5 m above the floor: seen (27 deg
  # down). The vehicle then stops right above it, where it is out of view (as after a top grasp that
  # closed on nothing). A search through the same API first backs off along its heading to where
  # the last seen position shows LOOKBACK_VIEW_DEG down, and finds it at once.
  def scenario(remember: bool):
    b = KinematicBackend([0.0, 0.0, 2.5], yaw_deg=0.0)
    src = FloorTargetSource(b, [1.0, 0.0, 3.0], floor=3.0, see_m=1.3, cue_m=1.3)
    robot = api_lib.RobotAPI(b, 0, src)
    assert robot.target("target")["visible"]  # seen from the start
    robot.move_to(1.0, 0.0, 2.5, 0.0, 0.5)
    assert not robot.target("target")["visible"]
    if not remember:
      robot._seen.clear()
    n = len(b.track)
    return b, robot.search_for_target("target", timeout=20.0, speed=0.5), n

  b, r, n = scenario(remember=True)
  assert r.ok and r.reason == "found", r
  assert len(b.track) - n == 1  # one move back, facing the same way
  need = 0.5 / math.tan(math.radians(api_lib.LOOKBACK_VIEW_DEG))
  assert b.pos[0] == pytest.approx(1.0 - need, abs=1e-6) and b.pos[1] == pytest.approx(0.0)
  assert math.degrees(b.yaw) == pytest.approx(0.0, abs=1e-6)

  # Without the memory, the turn in place from above it and the exploration do not find it.
  _, r, _ = scenario(remember=False)
  assert not r.ok


def test_search_does_not_look_back_at_a_stale_or_far_sighting():
  # Seen, then out of view: more than LOOKBACK_MAX_AGE_S ago, or now more than LOOKBACK_NEAR_M
  # away, the last sighting is not faced (the search starts with its turn in place).
  for wait_s, far in ((api_lib.LOOKBACK_MAX_AGE_S + 1.0, 0.0), (0.0, api_lib.LOOKBACK_NEAR_M + 1)):
    b = KinematicBackend([0.0, 0.0, 2.5], yaw_deg=0.0)
    src = FloorTargetSource(b, [1.0, 0.0, 3.0], floor=3.0, see_m=1.3, cue_m=1.3)
    robot = api_lib.RobotAPI(b, 0, src)
    assert robot.target("target")["visible"]
    robot.move_to(1.0 + far, 0.0, 2.5, 0.0, 0.5)
    b.t += wait_s
    n = len(b.track)
    robot.search_for_target("target", timeout=3.0, speed=0.5)
    first = b.track[n]
    assert first[0] == pytest.approx(b.track[n - 1][0])  # a turn in place, not a move back
    assert first[1] != pytest.approx(b.track[n - 1][1])


class ArmOutBackend(KinematicBackend):
  """The kinematic vehicle with the arm at its grasp pose (scene.ARM_HOME), not stowed; an arm
  command moves it at once and is logged in arm_posts (with the track length at the time)."""

  def __init__(self, *a, **k):
    from aquacap_mjx.sim import scene

    super().__init__(*a, **k)
    self.arm_q = np.array([scene.ARM_HOME[j] for j in st.ARM_JOINTS])
    self.arm_posts: list[tuple[int, np.ndarray]] = []

  def post(self, env, setpoints, kind, **kw):
    if "arm_q" in setpoints:
      self.arm_q = np.asarray(setpoints["arm_q"], np.float64)
      self.arm_posts.append((len(self.track), self.arm_q.copy()))
    return super().post(env, setpoints, kind, **kw)

  def state(self, env):
    return {**super().state(env), "arm_q": self.arm_q.copy()}


def test_search_with_the_arm_out_backs_off_and_stows_it_before_turning():
  # After a grasp that closed on nothing the jaws are beside the target: the first motion is
  # straight back at the same depth (no turn), then the arm is stowed, then the search turns.
  b = ArmOutBackend([0.0, 0.0, 2.0], yaw_deg=90.0)
  robot = api_lib.RobotAPI(b, 0, ConeSource(b, [0.0, -6.0, 2.0], see_m=8.0))
  r = robot.search_for_target("target", timeout=120.0)
  assert r.ok, r
  (p0, y0), (_, y2) = b.track[0], b.track[2]  # track[1]: the arm's stow
  want = [0.0, -api_lib.CLEAR_BACK_M, 2.0]
  assert p0 == pytest.approx(want, abs=1e-9) and math.degrees(y0) == pytest.approx(90.0)
  assert math.degrees(y2) != pytest.approx(90.0)  # then it turned
  # Holding nothing, it stowed the arm after backing off (before the turn).
  from aquacap_mjx.sim import scene

  assert [k for k, _ in b.arm_posts] == [1]
  np.testing.assert_allclose(b.arm_posts[0][1], [scene.ARM_STOW[j] for j in st.ARM_JOINTS])
  # Stowed (the plain backend has no arm), the search starts turning at once.
  b2 = KinematicBackend([0.0, 0.0, 2.0], yaw_deg=90.0)
  api_lib.RobotAPI(b2, 0, ConeSource(b2, [0.0, -6.0, 2.0], see_m=8.0)).search_for_target("t")
  assert b2.track[0][0] == pytest.approx([0.0, 0.0, 2.0])


def test_approach_goes_lower_to_keep_a_floor_target_in_view():
  # The pipe on the floor (centre 2.98 m deep) identified from 1.2 m, the camera 0.6 m above the
  # floor: the 0.8 m standoff at that depth would show it 36 deg down, below the view. The approach
  # ends 0.8 m short of it with the target's foot (the floor under it) at APPROACH_VIEW_DEG below
  # the horizontal.
  tgt = [1.2, 0.0, 2.98]
  b = KinematicBackend([0.0, 0.0, 2.4], yaw_deg=0.0)
  src = FloorTargetSource(b, tgt, floor=3.0, see_m=5.0)
  r = api_lib.RobotAPI(b, 0, src).approach_target("target", standoff=0.8)
  assert r.ok, r
  assert b.pos[:2] == pytest.approx([0.4, 0.0], abs=1e-6)
  down = math.degrees(math.atan2(3.0 - b.pos[2], 0.8))
  assert down == pytest.approx(api_lib.APPROACH_VIEW_DEG, abs=1e-3)
  assert src.estimate(0, "target").visible
  # A standing 15 cm cylinder (centre 7.5 cm above the floor), the camera 0.46 m above the floor
  # (transfer_red_shallow trial 11): its centre would be 26.2 deg down at the standoff, its foot
  # 29.9 deg. The approach goes down until the foot is at APPROACH_VIEW_DEG (0.39 m up).
  b = KinematicBackend([0.0, 0.0, 2.54], yaw_deg=0.0)
  src = FloorTargetSource(b, [1.3, 0.0, 2.925], floor=3.0, see_m=5.0)
  assert api_lib.RobotAPI(b, 0, src).approach_target("target", standoff=0.8).ok
  want = 3.0 - 0.8 * math.tan(math.radians(api_lib.APPROACH_VIEW_DEG))
  assert b.pos[2] == pytest.approx(want, abs=1e-6)
  # Its centre more than APPROACH_FOOT_M above the floor, a target does not stand on it: the angle
  # is measured to its centre (0.4 m above the floor, 0.6 m below the camera: at the 1.2 m standoff
  # it would be 26.6 deg down, so the approach goes down 1.5 cm, not the foot rule's 41 cm).
  b = KinematicBackend([0.0, 0.0, 2.0], yaw_deg=0.0)
  src = FloorTargetSource(b, [2.4, 0.0, 2.6], floor=3.0, see_m=5.0)
  assert api_lib.RobotAPI(b, 0, src).approach_target("target", standoff=1.2).ok
  down = math.degrees(math.atan2(2.6 - b.pos[2], 1.2))
  assert down == pytest.approx(api_lib.APPROACH_VIEW_DEG, abs=1e-3)
  # No lower than CUE_MIN_ALTITUDE_M above the floor: from 0.45 m up, 0.1 m of descent is left.
  b = KinematicBackend([0.0, 0.0, 2.55], yaw_deg=0.0)
  src = FloorTargetSource(b, [1.0, 0.0, 2.98], floor=3.0, see_m=5.0)
  api_lib.RobotAPI(b, 0, src).approach_target("target", standoff=0.2)
  assert 3.0 - b.pos[2] == pytest.approx(api_lib.CUE_MIN_ALTITUDE_M, abs=1e-6)
  # A target level with the camera, or no altitude in the observation: at the vehicle's depth.
  b = KinematicBackend([0.0, 0.0, 2.4], yaw_deg=0.0)
  api_lib.RobotAPI(b, 0, ConeSource(b, [1.2, 0.0, 2.98], see_m=5.0)).approach_target("target")
  assert b.pos[2] == pytest.approx(2.4)
