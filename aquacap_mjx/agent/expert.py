"""The privileged scripted expert: solves every task of the suite through the RobotAPI from ground
truth, to prove each task is solvable within its time limit and to calibrate the suite.

Owns the scripted solution of each criterion kind: navigation (straight to the goal), inspection and
scan coverage (a view plan over the task's coverage samples, flown as pass-through waypoints facing
the structure), grasping (approach, align the open gripper on the target, close, lift, hold),
transport (grasp, carry to the basket, lower, release, hold), tracking (follow the boat). It reads
privileged state — PrivilegedEstimates (i_know_this_is_ground_truth=True), the trial's init and the
scene's geometry — and every record says so (privileged: true, backend "privileged-expert"). It
never decides success: the trial's grader does.

Does not own the primitives (robot/api.py, robot/manipulation.py), the trial runner
(eval/trial.py) or the criteria (tasks/grading.py).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from aquacap_mjx.eval import trial as trial_lib
from aquacap_mjx.sim import frames
from aquacap_mjx.tasks import grading, suite

BACKEND = "privileged-expert"


class Expert:
  """method(api, ctx) -> log dict. speed: cruise speed (m/s, capped by the API's limit)."""

  name = "expert"
  backend = BACKEND
  privileged = True

  def __init__(self, speed: float = 0.5):
    self.speed = float(speed)

  def __call__(self, api, ctx) -> dict[str, Any]:
    if not ctx.privileged:
      raise PermissionError("the scripted expert needs the privileged estimate source")
    kind = ctx.task.criterion_kind
    fn = {
      "navigation": self.navigate,
      "coverage": self.cover,
      "grasp": self.grasp,
      "transport": self.transport,
      "tracking": self.track,
    }[kind]
    log: dict[str, Any] = {"kind": kind, "estimate_source": "privileged"}
    ctx.log["expert"] = log
    fn(api, ctx, log)
    return {"backend": BACKEND, "expert": log}

  # -- navigation ----------------------------------------------------------------------------------
  def navigate(self, api, ctx, log) -> None:
    """Straight to the goal point at cruise speed, facing it (the grader ends the trial inside)."""
    goal = np.asarray(ctx.init.goal_ned, dtype=np.float64)
    pos = np.asarray(api.observe()["vehicle"]["position"])
    d = goal - pos
    yaw = math.degrees(math.atan2(d[1], d[0]))
    log["goal"] = [round(float(x), 3) for x in goal]
    r = api.move_to(*map(float, goal), yaw_deg=yaw, speed=self.speed, timeout=ctx.time_left())
    log["move"] = r.reason

  # -- coverage ------------------------------------------------------------------------------------
  def cover(self, api, ctx, log) -> None:
    """Flies a view plan over the coverage samples (see plan_coverage)."""
    pos = np.asarray(api.observe()["vehicle"]["position"])
    plan = plan_coverage(ctx.task, pos, COVER_TARGET, VIEW_MARGIN)
    log["viewpoints"] = len(plan)
    for k, (p, yaw) in enumerate(plan):
      left = ctx.time_left()
      if left <= 0:
        break
      r = api.move_to(
        *map(float, p),
        yaw_deg=yaw,
        speed=self.speed,
        timeout=min(left, 60.0),
        tolerance=0.3,
        settle=False,
      )
      log["reached"] = k + 1 if r.ok else log.get("reached", 0)

  # -- grasping ------------------------------------------------------------------------------------
  def _downstream(self, api, ctx, log) -> None:
    """Moves to the target's downstream side, facing it, 1.2 m off (over the top, not past it).

    Holding station against the current, the thrusters blow water downstream; a light object
    upstream of the vehicle is pushed away by that wash (a few cm/s in 0.2 m/s currents), one
    downstream of the vehicle is not. The current is the trial's mean (privileged)."""
    c = np.asarray(ctx.init.current_mean_ned[:2], dtype=np.float64)
    speed = float(np.hypot(*c))
    t = api.target("target")
    if speed < 0.03 or not t["visible"]:
      return
    u = c / speed
    p = np.asarray(t["position"], dtype=np.float64)
    v = np.asarray(api.observe()["vehicle"]["position"], dtype=np.float64)
    goal = p[:2] + 1.2 * u
    yaw = math.degrees(math.atan2(-u[1], -u[0]))
    log["downstream"] = [round(float(x), 3) for x in goal]
    if float(np.dot(v[:2] - p[:2], u)) > 0.8:  # already downstream
      api.move_to(
        float(goal[0]), float(goal[1]), float(v[2]), yaw, 0.3, timeout=40.0, tolerance=0.1
      )
      return
    high = float(v[2]) - 0.6
    api.move_to(
      float(v[0]), float(v[1]), high, None, 0.3, timeout=30.0, tolerance=0.15, settle=False
    )
    api.move_to(
      float(goal[0]), float(goal[1]), high, yaw, 0.3, timeout=60.0, tolerance=0.15, settle=False
    )
    api.move_to(float(goal[0]), float(goal[1]), float(v[2]), yaw, 0.3, timeout=30.0, tolerance=0.1)

  def _pick(self, api, ctx, log, lift_m: float) -> bool:
    """Align the open gripper on the target, close, lift; retried while time is left."""
    attempts = log.setdefault("attempts", [])
    while ctx.time_left() > 30.0 and len(attempts) < 4:
      a: dict[str, Any] = {}
      attempts.append(a)
      self._downstream(api, ctx, a)
      r = api.align_with_target("target", timeout=min(120.0, ctx.time_left()))
      a["align"] = r.reason
      if not r.ok:
        api.open_gripper()
        api.move_relative(down=-0.3, timeout=20.0)
        continue
      r = api.close_gripper()
      a["close"] = r.reason
      if not r.ok:
        api.open_gripper()
        api.move_relative(forward=-0.3, down=-0.2, timeout=20.0)
        continue
      r = api.lift(lift_m, timeout=40.0)
      a["lift"] = r.reason
      if r.ok:
        return True
      api.open_gripper()
      api.move_relative(down=-0.2, timeout=20.0)
    return False

  def grasp(self, api, ctx, log) -> None:
    """align_with_target, close_gripper, lift 0.15 m, hold (the grader needs 5 s held)."""
    if self._pick(api, ctx, log, 0.15):
      api.hold_station(min(10.0, max(0.1, ctx.time_left())))

  def transport(self, api, ctx, log) -> None:
    """The grasp (held 6 s: the stage), then carry to the destination and place it there."""
    if not self._pick(api, ctx, log, 0.3):
      return
    api.hold_station(6.0)
    dest = np.asarray(ctx.init.destination_ned, dtype=np.float64)
    t = ctx.task.target
    floor = float(suite._family_config(ctx.task.scene).floor_depth)
    rest = (t.length if t.pose == "standing" else t.diameter) / 2.0
    z = floor - rest - 0.01  # the object's centre 1 cm above its resting height
    r = api.place(
      float(dest[0]), float(dest[1]), z, release=True, timeout=min(200.0, ctx.time_left())
    )
    log["place"] = r.reason
    api.hold_station(min(10.0, max(0.1, ctx.time_left())))

  # -- tracking ------------------------------------------------------------------------------------
  def track(self, api, ctx, log) -> None:
    """Follows the boat at 1.5 m horizontal standoff for the whole trial, at its start depth."""
    depth = float(api.observe()["vehicle"]["position"][2])
    r = api.follow_target("boat", distance=1.5, duration=ctx.time_left(), depth=depth, update_s=0.5)
    log["follow"] = {"ok": r.ok, "reason": r.reason, **r.data}


def make_expert(**config: Any) -> Expert:
  return Expert(**config)


trial_lib.register_method("expert", make_expert)


# -- coverage planning -----------------------------------------------------------------------------


def _camera(cfg: grading.CoverageConfig) -> tuple[np.ndarray, np.ndarray]:
  off = np.asarray(cfg.camera_offset_body, dtype=np.float64)
  fwd = np.asarray(cfg.camera_forward_body, dtype=np.float64)
  return off, fwd / np.linalg.norm(fwd)


def _yaw_rot(yaw: np.ndarray) -> np.ndarray:
  c, s = np.cos(yaw), np.sin(yaw)
  z, o = np.zeros_like(yaw), np.ones_like(yaw)
  return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def visible(
  cfg: grading.CoverageConfig,
  points: np.ndarray,
  normals: np.ndarray,
  pos: np.ndarray,
  yaw,
  margin: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
  """(C, K) bool: grading.points_in_view for C level vehicle poses (pos (C, 3) NED, yaw (C,) rad),
  in numpy (the planner's model of the grader). margin: (range m, cone angle rad, facing cosine)
  taken off the grader's max range and half angle and added to its min facing cosine (0: the
  grader's test exactly)."""
  dr, da, df = margin
  cfg = dataclasses.replace(
    cfg,
    max_range_m=cfg.max_range_m - dr,
    half_angle_rad=cfg.half_angle_rad - da,
    min_facing_cos=cfg.min_facing_cos + df,
  )
  off, fwd = _camera(cfg)
  rot = _yaw_rot(np.asarray(yaw, dtype=np.float64))  # (C, 3, 3)
  cam = pos + rot @ off
  f = rot @ fwd  # (C, 3)
  v = points[None] - cam[:, None]  # (C, K, 3)
  dist = np.linalg.norm(v, axis=-1)
  vhat = v / np.maximum(dist, 1e-9)[..., None]
  in_range = (dist >= cfg.min_range_m) & (dist <= cfg.max_range_m) & (dist > 0)
  in_cone = np.einsum("ckj,cj->ck", vhat, f) >= math.cos(cfg.half_angle_rad)
  facing = np.einsum("kj,ckj->ck", normals, vhat) < -cfg.min_facing_cos
  return in_range & in_cone & facing


def _candidates(points, normals, cfg, floor: float, clearance: float):
  """Viewpoints looking at samples from 8 horizontal directions, at 0.45 and 0.7 of the range and
  15 or 24 deg above them; those below the floor clearance, above 0.5 m depth or within 1 m of a
  sample dropped."""
  dirs = np.array([[math.cos(a), math.sin(a)] for a in np.linspace(0, 2 * math.pi, 9)[:-1]])
  pos, yaw = [], []
  for p in points[:: max(1, len(points) // 150)]:
    for f in (0.45, 0.7):
      d = f * cfg.max_range_m
      for el in (math.radians(15.0), math.radians(24.0)):
        for u in dirs:
          c = np.array(
            [
              p[0] - d * math.cos(el) * u[0],
              p[1] - d * math.cos(el) * u[1],
              p[2] - d * math.sin(el),
            ]
          )
          pos.append(c)
          yaw.append(math.atan2(u[1], u[0]))
  pos, yaw = np.asarray(pos), np.asarray(yaw)
  ok = (pos[:, 2] <= floor - clearance) & (pos[:, 2] >= 0.5)
  near = np.min(np.linalg.norm(pos[:, None] - points[None], axis=-1), axis=1)
  ok &= near >= 1.0
  return pos[ok], yaw[ok]


def obstacle_distance(statics, p_ned: np.ndarray) -> np.ndarray:
  """(N,) m from NED points (N, 3) to the nearest static the vehicle collides with (scene geoms
  whose `hits` include "vehicle"): exact signed distances for planes, boxes, spheres, capsules and
  cylinders, a scaled-sphere bound for ellipsoids; inf without obstacles."""
  p = np.atleast_2d(np.asarray(p_ned, dtype=np.float64)) * frames.F.diagonal()  # NED -> NWU
  out = np.full(len(p), np.inf)
  for g in statics:
    if "vehicle" not in g.hits:
      continue
    rot = np.zeros(9)
    import mujoco

    mujoco.mju_quat2Mat(rot, np.asarray(g.quat, dtype=np.float64))
    loc = (p - np.asarray(g.pos)) @ rot.reshape(3, 3)  # rows: R^T (p - pos)
    sz = np.asarray(g.size, dtype=np.float64)
    if g.type == "plane":
      d = loc[:, 2]
    elif g.type == "box":
      q = np.abs(loc) - sz
      d = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    elif g.type == "sphere":
      d = np.linalg.norm(loc, axis=1) - sz[0]
    elif g.type == "capsule":
      c = loc.copy()
      c[:, 2] = loc[:, 2] - np.clip(loc[:, 2], -sz[1], sz[1])
      d = np.linalg.norm(c, axis=1) - sz[0]
    elif g.type == "cylinder":
      q = np.stack([np.hypot(loc[:, 0], loc[:, 1]) - sz[0], np.abs(loc[:, 2]) - sz[1]], axis=1)
      d = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    elif g.type == "ellipsoid":
      d = (np.linalg.norm(loc / sz, axis=1) - 1.0) * sz.min()
    else:
      continue
    out = np.minimum(out, d)
  return out


def _solid_top(statics) -> float:
  """NED depth of the highest point of the non-plane vehicle obstacles."""
  import mujoco

  tops = []
  for g in statics:
    if "vehicle" not in g.hits or g.type == "plane":
      continue
    sz = np.asarray(g.size, dtype=np.float64)
    ext = {
      "box": sz,
      "ellipsoid": sz,
      "sphere": np.full(3, sz[0]),
      "capsule": np.array([sz[0], sz[0], sz[1] + sz[0]]),
      "cylinder": np.array([sz[0], sz[0], sz[1]]),
    }.get(g.type)
    if ext is None:
      continue
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(g.quat, dtype=np.float64))
    half_up = float(np.abs(rot.reshape(3, 3)[2]) @ ext)  # world z extent of the oriented box
    tops.append(-float(g.pos[2]) - half_up)
  return min(tops) if tops else math.inf


def _segment_clear(statics, a: np.ndarray, b: np.ndarray, clearance: float) -> bool:
  n = max(2, int(np.linalg.norm(b - a) / 0.2) + 1)
  pts = a[None] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None]
  return bool(np.all(obstacle_distance(statics, pts) >= clearance))


VIEW_CLEARANCE = 0.9  # m from obstacles at a viewpoint: the hull proxy's 0.3 m plus 0.6 m margin
# The planner's view test, made stricter than the grader's by (range m, cone angle rad, facing
# cosine): the viewpoints are flown as pass-through waypoints (move_to settle=False: within 0.3 m,
# heading within 10 deg), so a sample at the edge of the grader's range, cone or facing test from
# the exact viewpoint is often missed from where the vehicle really passes. Plans to the grader's
# exact edges (0.92 of the samples) kept 0.63-0.79 under such errors (30 random draws per plan,
# scan_ship_modern trials 0-4) and flew 0.75-0.83 (GPU calibration: trial 4 failed at 0.75); with
# this margin and COVER_TARGET the same draws keep 0.89-0.93 (scan_ship_modern) and 0.86-0.97
# (the other coverage tasks).
VIEW_MARGIN = (0.3, math.radians(10.0), 0.1)
COVER_TARGET = 0.85  # of the samples under the strict test (the grader's threshold is 0.8)
TRANSIT_CLEARANCE = 0.6  # m along transit lines


def plan_coverage(
  task: suite.TaskSpec,
  start: np.ndarray,
  target: float = 0.92,
  margin: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> list[tuple[np.ndarray, float]]:
  """[(position NED (3,), yaw deg)] viewpoints covering `target` of the task's coverage samples
  (the grader needs cfg.threshold), chosen greedily by new points per metre travelled, ordered
  from the start, VIEW_CLEARANCE away from every obstacle, with climbs over the structure where a
  transit line would pass near it. margin: the view test's margin (visible; the expert flies
  VIEW_MARGIN with COVER_TARGET). Pure numpy over the task's samples and the scene's statics
  (privileged map knowledge)."""
  cfg = suite.grading_config(task)
  pts, nrm = suite.coverage_samples(task)
  fam = suite._family_config(task.scene)
  floor = float(fam.floor_depth)
  cand_p, cand_y = _candidates(pts, nrm, cfg, floor, clearance=0.5)
  keep = obstacle_distance(fam.statics, cand_p) >= VIEW_CLEARANCE
  cand_p, cand_y = cand_p[keep], cand_y[keep]
  vis = visible(cfg, pts, nrm, cand_p, cand_y, margin)
  need = math.ceil(target * len(pts))
  covered = np.zeros(len(pts), bool)
  order: list[int] = []
  here = np.asarray(start, dtype=np.float64)
  solid_top = _solid_top(fam.statics)
  climb_z = max(0.6, min(float(pts[:, 2].min()) - 1.2, solid_top - 1.2))
  while covered.sum() < need:
    gain = (vis & ~covered).sum(1)
    if gain.size == 0 or gain.max() == 0:
      break
    travel = np.linalg.norm(cand_p - here, axis=1)
    # A blocked straight line costs the climb over the structure and back.
    blocked = _blocked(fam.statics, pts, here, cand_p)
    travel = travel + blocked * (
      np.maximum(here[2] - climb_z, 0) + np.maximum(cand_p[:, 2] - climb_z, 0)
    )
    score = gain / (3.0 + travel)
    k = int(np.argmax(score))
    order.append(k)
    covered |= vis[k]
    here = cand_p[k]
  out = []
  prev = np.asarray(start, dtype=np.float64)
  for k in order:
    p = cand_p[k]
    yaw = math.degrees(cand_y[k])
    # Transit over the structure, not through it: climb above it when the line passes close.
    if _passes_near(prev, p, pts, 1.2) or not _segment_clear(
      fam.statics, prev, p, TRANSIT_CLEARANCE
    ):
      for z in (float(pts[:, 2].min()) - 1.2, solid_top - 1.2):
        z = max(0.6, min(prev[2], p[2], z))
        a, b = np.array([prev[0], prev[1], z]), np.array([p[0], p[1], z])
        if _segment_clear(fam.statics, a, b, TRANSIT_CLEARANCE) and not _passes_near(
          a, b, pts, 1.0
        ):
          break
      out.append((a, yaw))
      out.append((b, yaw))
    out.append((p, yaw))
    prev = p
  return out


def _blocked(statics, pts: np.ndarray, a: np.ndarray, bs: np.ndarray, n: int = 16) -> np.ndarray:
  """(C,) bool: the straight lines from a to each of bs pass within TRANSIT_CLEARANCE of an
  obstacle or within 1.2 m of a sample (the test plan_coverage climbs on)."""
  s = np.linspace(0.0, 1.0, n)
  line = a[None, None] + s[None, :, None] * (bs - a)[:, None]  # (C, n, 3)
  flat = line.reshape(-1, 3)
  near_obs = obstacle_distance(statics, flat).reshape(len(bs), n) < TRANSIT_CLEARANCE
  d2 = ((flat[:, None, :] - pts[None, :, :]) ** 2).sum(-1).min(axis=1).reshape(len(bs), n)
  return near_obs.any(axis=1) | (d2 < 1.2**2).any(axis=1)


def _passes_near(a: np.ndarray, b: np.ndarray, pts: np.ndarray, r: float) -> bool:
  ab = b - a
  n = float(ab @ ab)
  if n < 1e-9:
    return False
  s = np.clip(((pts - a) @ ab) / n, 0.0, 1.0)
  closest = a + s[:, None] * ab
  return bool(np.min(np.linalg.norm(pts - closest, axis=1)) < r)
