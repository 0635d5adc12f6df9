"""The robot API that generated programs call, one instance per env.

Owns the primitives, their argument checks, the motion limits and permissions, and the action's time
budget in sim time. Every primitive returns a `Result`; invalid arguments raise `RobotAPIError` inside
the calling program (the sandbox turns it into the action's result). Closed-loop primitives that need
the target read an `EstimateSource`; the privileged one (ground truth) exists only for the scripted
expert and for development, and can be selected only with an explicit flag that every result records.

Frames: world NED (x north, y east, z down, metres), body FRD, yaw in degrees from north (clockwise
seen from above) at this API's surface. The docstrings below are what the agent's API reference is
generated from, so they say what each primitive does, its units and its limits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, Protocol

import mujoco
import numpy as np

from aquacap_mjx.robot import stepper as st
from aquacap_mjx.robot.manipulation import ManipulationAPI
from aquacap_mjx.robot.stepper import TrialOver
from aquacap_mjx.sim import frames
from aquacap_mjx.sim import scene as scene_lib

__all__ = [
  "BudgetExceeded",
  "EstimateSource",
  "MotionLimits",
  "PrivilegedEstimates",
  "Result",
  "RobotAPI",
  "RobotAPIError",
  "TargetEstimate",
  "TrialOver",
]


class RobotAPIError(ValueError):
  """A primitive was called with arguments it refuses (the message says which and why)."""


class BudgetExceeded(RuntimeError):
  """The action's sim-time budget is spent."""


@dataclasses.dataclass(frozen=True)
class Result:
  """What every primitive returns.

  ok: the primitive achieved what it was asked. reason: why not (or "ok"). errors: final tracking
  errors (metres, degrees). elapsed_s: sim time the primitive took. data: primitive-specific values.
  """

  ok: bool
  reason: str
  errors: dict[str, float]
  elapsed_s: float
  data: dict[str, Any] = dataclasses.field(default_factory=dict)

  def to_json(self) -> dict[str, Any]:
    return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class MotionLimits:
  """Limits enforced inside the API (a program cannot exceed them)."""

  max_speed: float = 0.5  # m/s, vehicle translation
  min_depth: float = 0.2  # m, NED z: stay below the surface
  max_depth: float = 50.0  # m
  workspace_radius: float = 60.0  # m, horizontal distance from the trial's start
  max_grip_force: float = 65.0  # N per finger (Hand-E: 130 N total)
  max_wait: float = 120.0  # s, one wait/hold call


@dataclasses.dataclass(frozen=True)
class TargetEstimate:
  """A target estimate as the API sees it (from perception, or privileged for the expert)."""

  visible: bool
  position: np.ndarray | None  # (3,) NED m
  axis: np.ndarray | None  # (3,) unit, NED
  confidence: float
  source: str  # "perception" | "privileged"


class EstimateSource(Protocol):
  """Where closed-loop primitives get targets from. Perception implements it; the privileged one
  below reads ground truth. Optional: `observation(env) -> dict` (CONTRACTS.md's structured
  observation), which RobotAPI.observe returns when present."""

  name: str

  def estimate(self, env: int, target: str) -> TargetEstimate: ...


def _bearing_range(vehicle: np.ndarray, point: np.ndarray) -> tuple[float, float]:
  """(bearing deg relative to the heading, + = right; 3-D range m) of a NED point."""
  w, x, y, z = vehicle[3:7]
  yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
  d = np.asarray(point, dtype=np.float64) - vehicle[:3]
  b = math.degrees(math.atan2(d[1], d[0]) - yaw)
  return frames.wrap_deg(b), float(np.linalg.norm(d))


def robot_observation(backend: Any, env: int) -> dict[str, Any]:
  """The robot-state part of the structured observation (proprioception only): time, vehicle pose
  and velocity, gripper opening and whether the fingers stopped on something."""
  s = backend.state(env)
  v = np.asarray(s["vehicle"], dtype=np.float64)
  w, x, y, z = v[3:7]
  yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
  opening = float(s.get("gripper_opening", 0.0))
  sp = s.get("gripper_setpoint")
  # Proprioceptive hold: commanded narrower than the fingers are, and stopped on something.
  holding = sp is not None and opening > 0.002 and float(sp) + 0.002 < opening
  return {
    "time_s": round(float(s["time"]), 3),
    "vehicle": {
      "position": _r3(v[:3]),
      "yaw_deg": round(yaw, 2),
      "depth_m": round(float(v[2]), 3),
      "velocity": _r3(v[7:10]),
    },
    "gripper": {"opening_m": round(opening, 4), "holding": bool(holding)},
    "arm_q": _r3(np.asarray(s.get("arm_q", []))),
  }


class PrivilegedEstimates:
  """Ground-truth target poses from the simulator. For the scripted expert and development only.

  Names it knows: the scene's object slots ("target", "distractor0", ...), "boat" (the surface boat
  where the scene has one) and the scene's landmarks (world.scene.config.landmarks). targets: per
  env, the description of the task's target for the observation ({"name", "class", "colour"});
  default: the "target" slot with unknown class and colour.
  """

  name = "privileged"

  def __init__(
    self,
    backend: Any,
    *,
    i_know_this_is_ground_truth: bool = False,
    targets: Mapping[int, Mapping[str, Any]] | None = None,
    landmarks: Mapping[str, Any] | None = None,
  ):
    if not i_know_this_is_ground_truth:
      raise PermissionError(
        "privileged estimates read ground truth; pass i_know_this_is_ground_truth=True "
        "(results then record estimate_source='privileged')"
      )
    self._backend = backend
    self._targets: dict[int, Mapping[str, Any]] = dict(targets or {})
    if landmarks is None:
      world = getattr(backend, "world", None)
      cfg = getattr(getattr(world, "scene", None), "config", None)
      landmarks = {lm.name: lm.pos_ned for lm in getattr(cfg, "landmarks", ())}
    self.landmarks = {k: np.asarray(v, dtype=np.float64) for k, v in landmarks.items()}

  def set_target(self, env: int, description: Mapping[str, Any]) -> None:
    """What env's task is about ({"name", "class", "colour"}), for observation(env)."""
    self._targets[env] = dict(description)

  def estimate(self, env: int, target: str) -> TargetEstimate:
    if target in self.landmarks:
      return TargetEstimate(True, self.landmarks[target].copy(), None, 1.0, self.name)
    pose = self._backend.object_pose(env, target)
    if pose is None:
      return TargetEstimate(False, None, None, 0.0, self.name)
    pos, quat = pose[:3], pose[3:7]
    axis = np.zeros(3)
    mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, 1.0]), np.asarray(quat, np.float64))
    return TargetEstimate(True, np.asarray(pos, np.float64), axis, 1.0, self.name)

  def observation(self, env: int) -> dict[str, Any]:
    """The structured observation (CONTRACTS.md) from ground truth: target and landmarks always
    visible with their exact positions, source "privileged", cameras "ok"."""
    obs = robot_observation(self._backend, env)
    v = np.asarray(self._backend.state(env)["vehicle"], dtype=np.float64)
    obs["camera"] = {"front": "ok", "wrist": "ok"}
    desc = dict(self._targets.get(env, {"name": "target"}))
    name = str(desc.get("name", "target"))
    e = self.estimate(env, name)
    tgt: dict[str, Any] = {
      "name": name,
      "class": desc.get("class"),
      "colour": desc.get("colour"),
      "visible": e.visible,
      "confidence": e.confidence,
      "range_m": None,
      "bearing_deg": None,
      "position": None,
      "axis": None,
      "quality": {
        "accepted": e.visible,
        "reason": "ground truth",
        "fitness": 1.0,
        "rmse_m": 0.0,
        "points": 0,
      },
      "source": self.name,
    }
    if e.visible and e.position is not None:
      b, r = _bearing_range(v, e.position)
      tgt.update(
        range_m=round(r, 3),
        bearing_deg=round(b, 2),
        position=_r3(e.position),
        axis=None if e.axis is None else [round(float(a), 4) for a in e.axis],
      )
    obs["target"] = tgt
    lms = {}
    for k, p in self.landmarks.items():
      b, r = _bearing_range(v, p)
      lms[k] = {
        "visible": True,
        "range_m": round(r, 3),
        "bearing_deg": round(b, 2),
        "position": _r3(p),
      }
    obs["landmarks"] = lms
    return obs


def _r3(p: Any) -> list[float]:
  return [round(float(a), 3) for a in p]


def _finite(name: str, *vals: float) -> None:
  for v in vals:
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
      raise RobotAPIError(f"{name} must be finite numbers, got {vals!r}")


# search_for_target: a target whose colour is seen but too small to identify (perception's
# quality.cue_bearing_deg) is approached in steps of CUE_STEP_M toward that bearing, at most
# CUE_STEPS times per search (from the smoke transfer's start the red cylinder, 1.6 m away in the
# Shallow scene's 3C water, read too small and the search never identified it). The steps are short
# because the range a small target is identified from is a narrow band there: rendered at the
# start depth of pick_pipe0_shallow (front camera 0.6 m above the floor), the lying pipe reads
# too_small at 1.4 m, is identified from 1.3 m to 1.1 m and is below the view at 1.0 m; the
# standing pipe1 is identified only at about 1.0 m. One 0.8 m step (the first value) flew from the
# one side of that band to the other.
CUE_STEPS = 8
CUE_STEP_M = 0.3
# ... and stops closing in CUE_STANDOFF_M short of the colour's range (quality.cue_range_m, from
# the front depth) when known, so that the steps cannot carry the vehicle over the target.
CUE_STANDOFF_M = 1.0
# ... and, when the colour lies more than CUE_LOW_DEG below the horizontal
# (quality.cue_elevation_deg), also descends by CUE_DESCENT_M per step, down to CUE_MIN_ALTITUDE_M
# above the floor (vehicle.altitude_m): the front camera sees down to about 28 deg below the
# horizontal above the arm (half its 64 deg vertical field, less the jaws at the bottom of the
# image), so closing in at the same depth puts a target on the floor below the view (rendered: the
# lying pipe is seen from 0.8 m once 0.3 m lower, and pipe1 from 0.8 m once 0.15 m lower).
CUE_LOW_DEG = 18.0
CUE_DESCENT_M = 0.15
CUE_MIN_ALTITUDE_M = 0.35
# approach_target goes lower where its goal would show the target more than APPROACH_VIEW_DEG
# below the horizontal (rendered: pick_pipe0_shallow's lying pipe, identified from 1.2 m, was lost
# at the 0.8 m standoff 0.47 m above the floor, 29 deg down, where the next observation read
# too_few_points and the search that followed never saw it again).
APPROACH_VIEW_DEG = 26.0
# ... measured to the target's foot: a target whose estimated centre is within APPROACH_FOOT_M of
# the floor (vehicle.altitude_m) stands on it, and the wrist camera fits its geometry only with
# half its length or more in view (perception.toml min_extent_frac). Measured to the centre, a
# standing 15 cm cylinder (transfer_red_shallow trials 11, 13 and 18, CPU) ended the 0.8 m
# standoff 0.46-0.47 m above the floor, its foot 29 deg down: the fit was rejected
# (extent_too_small) and the coarse estimate left was its top, 7.5 cm high, so the gripper closed
# above it.
APPROACH_FOOT_M = 0.3
# search_for_target with the arm out of its stowed pose (scene.ARM_STOW; e.g. after a grasp that
# closed on nothing, the jaws beside the target): back off first, since a turn in place sweeps the
# arm 0.5-0.6 m ahead of the hull through whatever is there (a standing target, 15-25 cm tall, was
# knocked over so). Backing off at the same depth also brings a target just lost under the arm
# back into the front camera's view (1.1 m ahead); rising as well (0.3 m, tried) put it below the
# view after a lift. Then, holding nothing, it stows the arm: at the grasp pose the jaws sit on
# the front camera's line of sight to a target on the floor ahead (sim/scene.py ARM_STOW says
# why), and a target lost at lift-off was not seen again from there. ARM_OUT_RAD: a joint this far
# from its stowed angle is out.
CLEAR_BACK_M = 0.5
# search_for_target with radius_m: its expanding squares' legs end SQUARE_WALL_M short of the free
# water ahead (vehicle.clearance_m, from the front depth), clear of a wall with the arm in front.
SQUARE_WALL_M = 1.0
ARM_OUT_RAD = 0.15
# search_for_target with the target out of view but seen in the last LOOKBACK_MAX_AGE_S, within
# LOOKBACK_NEAR_M: it first faces where the target was, from where that point shows
# LOOKBACK_VIEW_DEG below the horizontal (and at least LOOKBACK_MIN_M away), before turning in
# place. pick_pipe0_shallow trial 0 (session 6): after a top grasp closed on nothing, the rolled pipe
# lay 0.77 m ahead and 0.5 m below the front camera once the search had backed off (33 deg down,
# under the view's 28 deg), the turn in place never saw it and the search explored away for 500 s.
# The lying pipe is identified from 1.1-1.3 m at 0.6 m above the floor (CUE_* above): 24 deg keeps
# a target on the floor inside that band.
LOOKBACK_MAX_AGE_S = 120.0
LOOKBACK_NEAR_M = 3.0
LOOKBACK_VIEW_DEG = 24.0
LOOKBACK_MIN_M = 1.1
ARM_STOW_Q = np.array([scene_lib.ARM_STOW[j] for j in st.ARM_JOINTS])
# inspect_pipe (ours): the map's cell (the perception trace's 0.5 m), tries per cell, the cone a
# cell must be in (inside the 30-degree grading cone of tasks/grading.py) and the margin on the
# flank-facing limit (a flank 60 deg round from the crown faces a camera off the axis by less than
# asin(tan(depression) / tan(60 deg))).
PIPE_CELL_M = 0.5
PIPE_TRIES = 3
PIPE_CONE_DEG = 27.0
PIPE_FLANK_MARGIN = 0.8
PIPE_LEVEL_M = 0.5  # a trace cell this far above or below the mapped pipe's median top is not it
# Past each end of the mapped pipe: this far beyond it, looking along and this far to either side.
PIPE_PROBE_M = 1.0
PIPE_GLANCE_DEG = 35.0
# orbit_target's map of a structure from its trace (ours): 1 m cells (the hull trace's cell), and
# the percentile of the cells' tops taken as the structure's top (a mast's few cells lie above it).
ORBIT_CELL_M = 1.0
ORBIT_TOP_PERCENTILE = 30.0


class _CellMap:
  """A structure mapped from its perception trace: the (north, east, top depth) points seen,
  averaged per square horizontal cell of `size` m (orbit_target's hull, inspect_pipe's pipe).
  Iterates over the cell keys in the order they were first seen."""

  def __init__(self, size: float):
    self.size = size
    self._sum: dict[tuple[int, int], np.ndarray] = {}
    self._count: dict[tuple[int, int], int] = {}

  def key(self, p) -> tuple[int, int]:
    return (int(math.floor(p[0] / self.size)), int(math.floor(p[1] / self.size)))

  def add(self, p) -> tuple[int, int]:
    """Adds one point; returns its cell."""
    p = np.asarray(p, dtype=np.float64)
    k = self.key(p)
    self._sum[k] = self._sum[k] + p if k in self._sum else p.copy()
    self._count[k] = self._count.get(k, 0) + 1
    return k

  def centre(self, k: tuple[int, int]) -> np.ndarray:
    return self._sum[k] / self._count[k]

  def centres(self) -> np.ndarray:
    """(n_cells, 3) the cells' mean points."""
    return np.array([self.centre(k) for k in self._sum])

  def __len__(self) -> int:
    return len(self._sum)

  def __iter__(self):
    return iter(self._sum)

  def __contains__(self, k) -> bool:
    return k in self._sum


def _inside_depth(lim: Any, z: float) -> float:
  """z (NED depth, m) brought 5 cm inside the depth limits `lim` (min_depth, max_depth)."""
  return min(max(z, lim.min_depth + 0.05), lim.max_depth - 0.05)


class RobotAPI(ManipulationAPI):
  """The primitives of one env. Generated programs receive this object's methods by name."""

  def __init__(
    self,
    backend: st.Backend,
    env: int,
    estimates: EstimateSource | None = None,
    limits: MotionLimits | None = None,
  ):
    self._b, self._env = backend, env
    self._est = estimates
    self.limits = limits or MotionLimits()
    s = backend.state(env)
    self._start = np.asarray(s["vehicle"][:3], dtype=np.float64)
    self._budget_end: float | None = None
    self.calls: list[dict[str, Any]] = []
    # name -> (position, sim time) of the last estimate read with the target visible (_estimate).
    self._seen: dict[str, tuple[np.ndarray, float]] = {}

  # -- budget -----------------------------------------------------------------------------------------
  def set_budget(self, seconds: float | None) -> None:
    """Sets the current action's sim-time budget (None: unlimited). Called by the agent loop."""
    self._budget_end = None if seconds is None else self._b.sim_time(self._env) + float(seconds)

  def _timeout(self, requested: float) -> float:
    if self._budget_end is None:
      return requested
    left = self._budget_end - self._b.sim_time(self._env)
    if left <= 1e-6:
      raise BudgetExceeded("the action's time budget is spent")
    return min(requested, left)

  # -- helpers ----------------------------------------------------------------------------------------
  def _vehicle(self) -> np.ndarray:
    return np.asarray(self._b.state(self._env)["vehicle"], dtype=np.float64)

  def _yaw(self) -> float:
    w, x, y, z = self._vehicle()[3:7]
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

  def _check_position(self, x: float, y: float, z: float) -> None:
    lim = self.limits
    if not lim.min_depth <= z <= lim.max_depth:
      raise RobotAPIError(
        f"depth z={z:.2f} m is outside the allowed {lim.min_depth}..{lim.max_depth} m"
      )
    if math.hypot(x - self._start[0], y - self._start[1]) > lim.workspace_radius:
      raise RobotAPIError(f"({x:.1f}, {y:.1f}) is beyond the {lim.workspace_radius} m workspace")

  def _run(
    self, name: str, args: dict, setpoints: dict, kind: int, timeout: float, **tol
  ) -> Result:
    t = self._timeout(timeout)
    fut = self._b.post(self._env, setpoints, kind, timeout_s=t, **tol)
    r = fut.result()
    if r.status == st.CLOSED:
      self.calls.append({"primitive": name, "args": args, "result": {"reason": "trial over"}})
      raise TrialOver(f"trial over during {name}")
    result = Result(
      ok=r.ok,
      reason="ok" if r.ok else r.status,
      errors={k: round(v, 4) for k, v in r.errors.items()},
      elapsed_s=round(r.elapsed, 3),
      data={"estimate_source": self._est.name if self._est else None},
    )
    self.calls.append({"primitive": name, "args": args, "result": result.to_json()})
    return result

  # -- primitives -------------------------------------------------------------------------------------
  def observe(self) -> dict[str, Any]:
    """Returns the structured observation: time_s; vehicle position (NED m), yaw_deg, depth_m,
    velocity (body m/s); gripper opening_m and holding; arm_q (rad); and, with an estimate source
    that provides them, camera status, the task's target (visible, confidence, range_m,
    bearing_deg (+ = right of the heading), position, axis, quality, source; quality.reason
    says why it is not visible, and quality.cue_bearing_deg, when present, is the bearing of its
    colour seen too small to identify, cue_range_m its range from the front depth and
    cue_elevation_deg its angle above (+) or below the horizontal) and landmarks
    (visible, range_m, bearing_deg, position).
    Takes no sim time."""
    obs_fn = getattr(self._est, "observation", None)
    if obs_fn is not None:
      obs = dict(obs_fn(self._env))
      if "arm_q" not in obs:
        obs["arm_q"] = robot_observation(self._b, self._env)["arm_q"]
      return obs
    obs = robot_observation(self._b, self._env)
    obs.update(camera={"front": "ok", "wrist": "ok"}, target=None, landmarks={})
    return obs

  def move_to(
    self,
    x: float,
    y: float,
    z: float,
    yaw_deg: float | None = None,
    speed: float = 0.3,
    timeout: float = 60.0,
    tolerance: float = 0.05,
    settle: bool = True,
  ) -> Result:
    """Moves the vehicle to world position (x, y, z) NED metres, optionally to a heading yaw_deg
    (degrees from north), at up to `speed` m/s (capped at the speed limit); done when within
    `tolerance` m (and the heading within 3 deg) and settled, else times out after `timeout` s of
    sim time. settle=False: a pass-through waypoint, done when within tolerance (heading within
    10 deg) while still moving."""
    _finite("move_to", x, y, z, speed, timeout, tolerance)
    if yaw_deg is not None:
      _finite("yaw_deg", yaw_deg)
    if not 0 < speed:
      raise RobotAPIError("speed must be positive")
    if not 0.01 <= tolerance <= 2.0:
      raise RobotAPIError("tolerance must be within 0.01..2 m")
    self._check_position(x, y, z)
    sp = {"vehicle_pos": [x, y, z], "speed_limit": min(speed, self.limits.max_speed)}
    if yaw_deg is not None:
      sp["vehicle_yaw"] = math.radians(yaw_deg)
    args = {"x": x, "y": y, "z": z, "yaw_deg": yaw_deg, "speed": speed, "settle": bool(settle)}
    return self._run(
      "move_to",
      args,
      sp,
      st.VEHICLE,
      timeout,
      pos_tol=tolerance,
      yaw_tol=math.radians(3.0 if settle else 10.0) if yaw_deg is not None else math.pi,
      speed_tol=0.05 if settle else 10.0,
    )

  def move_relative(
    self,
    forward: float = 0.0,
    right: float = 0.0,
    down: float = 0.0,
    turn_deg: float = 0.0,
    speed: float = 0.3,
    timeout: float = 60.0,
  ) -> Result:
    """Moves by (forward, right, down) metres in the vehicle's heading frame and turns by turn_deg."""
    _finite("move_relative", forward, right, down, turn_deg)
    v, yaw = self._vehicle(), self._yaw()
    x = v[0] + forward * math.cos(yaw) - right * math.sin(yaw)
    y = v[1] + forward * math.sin(yaw) + right * math.cos(yaw)
    return self.move_to(x, y, v[2] + down, math.degrees(yaw) + turn_deg, speed, timeout)

  def set_depth(self, z: float, timeout: float = 60.0) -> Result:
    """Holds the horizontal position and goes to depth z (NED metres)."""
    v = self._vehicle()
    return self.move_to(float(v[0]), float(v[1]), z, None, 0.3, timeout)

  def turn_to(self, yaw_deg: float, timeout: float = 30.0) -> Result:
    """Turns in place to heading yaw_deg (degrees from north)."""
    v = self._vehicle()
    return self.move_to(float(v[0]), float(v[1]), float(v[2]), yaw_deg, 0.3, timeout)

  def hold_station(self, seconds: float) -> Result:
    """Keeps the current pose for `seconds` of sim time."""
    _finite("hold_station", seconds)
    if not 0 < seconds <= self.limits.max_wait:
      raise RobotAPIError(f"seconds must be within 0..{self.limits.max_wait}")
    return self._run("hold_station", {"seconds": seconds}, {}, st.WAIT, seconds)

  def wait(self, seconds: float) -> Result:
    """Waits `seconds` of sim time while holding the current set-points."""
    return self.hold_station(seconds)

  def target(self, name: str = "target") -> dict[str, Any]:
    """The current estimate of a target (an object such as "target", "boat", or a landmark name):
    visible, position (NED m), axis (unit, NED; a cylinder's axis), confidence (0..1), range_m and
    bearing_deg (+ = right of the heading; None when not visible), source. Takes no sim time."""
    e = self._estimate(name)  # (checks the name and that a source is configured)
    out = {
      "visible": bool(e.visible),
      "position": None if e.position is None else _r3(e.position),
      "axis": None if e.axis is None else _r3(e.axis),
      "confidence": float(e.confidence),
      "range_m": None,
      "bearing_deg": None,
      "source": e.source,
    }
    if e.visible and e.position is not None:
      b, r = _bearing_range(self._vehicle(), e.position)
      out.update(range_m=round(r, 3), bearing_deg=round(b, 2))
    return out

  def approach_target(
    self, name: str = "target", standoff: float = 0.6, timeout: float = 90.0
  ) -> Result:
    """Moves to `standoff` metres from the target (horizontally) at the vehicle's depth, facing
    it; lower where that depth would show the target more than 26 deg below the horizontal (the
    front camera sees down to about 28 deg), measured to its foot when it stands on the floor
    (its centre within 0.3 m of it), but not below 0.35 m above the floor (vehicle.altitude_m;
    without it, at the vehicle's depth and measured to its centre). Fails if not visible."""
    _finite("approach_target", standoff, timeout)
    if not 0.2 <= standoff <= 5.0:
      raise RobotAPIError("standoff must be within 0.2..5 m")
    t = self.target(name)
    if not t["visible"]:
      return Result(False, "target not visible", {}, 0.0)
    p, v = np.asarray(t["position"]), self._vehicle()
    d = p[:2] - v[:2]
    dist = float(np.hypot(*d))
    heading = math.atan2(d[1], d[0]) if dist > 1e-6 else self._yaw()
    goal = p[:2] - standoff * np.array([math.cos(heading), math.sin(heading)])
    z = float(v[2])
    low = float(p[2])  # the target's lowest point: its foot on the floor, if it stands on it
    alt = self._obs_field("vehicle", "altitude_m")
    if alt is not None and 0.0 <= z + float(alt) - low <= APPROACH_FOOT_M:
      low = z + float(alt)
    drop = low - z - standoff * math.tan(math.radians(APPROACH_VIEW_DEG))
    room = self._room_to_descend()
    if drop > 0 and room is not None:
      z = _inside_depth(self.limits, z + min(drop, room))
    return self.move_to(float(goal[0]), float(goal[1]), z, math.degrees(heading), 0.3, timeout)

  def search_for_target(
    self,
    name: str = "target",
    timeout: float = 120.0,
    turn_step_deg: float = 45.0,
    leg_m: float = 1.0,
    speed: float = 0.3,
    explore_m: float = 3.0,
    glance_deg: float = 30.0,
    altitude: float | None = None,
    look_m: float = 0.3,
    radius_m: float | None = None,
    centre: list[float] | None = None,
  ) -> Result:
    """Searches until the estimate source reports `name` visible. First turns in place in
    `turn_step_deg` steps (one full turn), noting the free water ahead at each heading (the
    observation's vehicle.clearance_m, from the front depth). Then, where clearance is known, it
    explores: flies steps of explore_m toward the heading with the most free water, at the current
    depth and facing along it, looking ahead every look_m on the way and after each step glance_deg
    to either side; when the water ahead is under 2 explore_m (a wall) it turns in place again and
    takes the most open heading with that much water that does not lead back, or one that does
    when no other has it (a dead end); with that much water nowhere, one leg of half the free
    water toward the most open heading (not back, where one is open). Without clearance it flies
    an expanding square instead (legs of leg_m, leg_m, 2 leg_m, 2 leg_m, ... metres, facing along
    each leg), checking after every step of at most leg_m.
    altitude: first change depth to fly `altitude` m above the floor (the observation's
    vehicle.altitude_m, from the front depth; skipped while the floor is not in view) and search at
    that depth: a target lying on the floor is seen only within a few metres in turbid water.
    radius_m: search only within radius_m m (horizontally) of `centre` ([north, east] in m; by
    default where the search begins), in open water too, where the exploration runs straight on:
    from outside the circle it first flies to the centre, then, after the turn in place, it flies
    expanding squares about the centre (legs of leg_m, leg_m, 2 leg_m, 2 leg_m, ... facing along
    each, looking every look_m), each leg cut short at the circle and 1 m short of the free water
    ahead; once a leg would be longer than the circle is wide, back to the centre and again,
    turned 45 deg.
    Wherever it looks, the task's target ("target"), when its colour is seen but too small to
    identify (the observation's target.quality.cue_bearing_deg), is faced and approached in steps
    of 0.3 m, at most 8 times, stopping 1 m short of its range (quality.cue_range_m) when that is
    known; a colour more than 18 deg below the horizontal (quality.cue_elevation_deg) is approached
    0.15 m lower at each step, down to 0.35 m above the floor (vehicle.altitude_m), to keep it in
    view.
    With the arm out of its stowed pose and the target not in view, it first backs off 0.5 m (a
    turn in place sweeps the arm through what is in front of the hull) and, holding nothing, stows
    the arm (at the grasp pose the jaws hide the floor ahead from the front camera). Then, with
    `name` out of view but seen in the last 120 s within 3 m, it faces where it was last seen,
    first backing off to where that point shows 24 deg below the horizontal (at least 1.1 m away).
    ok with data["position"] when found; reason "timeout" after `timeout` s of sim time, "workspace
    limit" when the next step would leave the workspace."""
    _finite("search_for_target", timeout, turn_step_deg, leg_m, speed, explore_m, glance_deg)
    _finite("search_for_target", look_m)
    if self._est is None:
      raise RobotAPIError("no estimate source is configured")
    if not 0 < timeout <= 900.0:
      raise RobotAPIError("timeout must be within 0..900 s")
    if not 10.0 <= turn_step_deg <= 180.0:
      raise RobotAPIError("turn_step_deg must be within 10..180")
    if not 0.2 <= leg_m <= 10.0:
      raise RobotAPIError("leg_m must be within 0.2..10 m")
    if not 0.5 <= explore_m <= 10.0:
      raise RobotAPIError("explore_m must be within 0.5..10 m")
    if not 0.0 <= glance_deg <= 90.0:
      raise RobotAPIError("glance_deg must be within 0..90")
    if not 0.1 <= look_m <= 10.0:
      raise RobotAPIError("look_m must be within 0.1..10 m")
    if altitude is not None:
      _finite("altitude", altitude)
      if not 0.5 <= altitude <= 20.0:
        raise RobotAPIError("altitude must be within 0.5..20 m")
    if centre is not None and radius_m is None:
      raise RobotAPIError("centre needs radius_m")
    if radius_m is not None:
      _finite("search_for_target", radius_m)
      if not 1.0 <= radius_m <= 50.0:
        raise RobotAPIError("radius_m must be within 1..50 m")
      v = self._vehicle()
      if centre is None:
        centre = [float(v[0]), float(v[1])]
      if not isinstance(centre, list | tuple) or len(centre) != 2:
        raise RobotAPIError("centre must be [north, east] in m")
      _finite("centre", *centre)
      centre = [float(centre[0]), float(centre[1])]
      self._check_position(*centre, float(v[2]))
    t0 = self._b.sim_time(self._env)
    args = {"name": name, "timeout": timeout, "altitude": altitude, "radius_m": radius_m}
    if centre is not None:
      args["centre"] = [round(c, 3) for c in centre]

    cue_steps = [0]

    def ahead(heading: float, dist: float) -> tuple[float, float, float] | None:
      """The point dist m from the vehicle along heading (deg) at its depth; None outside the
      workspace."""
      v = self._vehicle()
      h = math.radians(heading)
      p = (float(v[0] + dist * math.cos(h)), float(v[1] + dist * math.sin(h)), float(v[2]))
      try:
        self._check_position(*p)
      except RobotAPIError:
        return None
      return p

    def seen() -> Result | None:
      e = self._estimate(name)
      if not e.visible:
        return None
      pos = None if e.position is None else _r3(e.position)
      return self._summary("search_for_target", args, True, "found", t0, {"position": pos})

    def found() -> Result | None:
      """Visible now; else, while the target reads too small and its colour gives a bearing
      (quality.cue_bearing_deg), face it and close in by CUE_STEP_M, up to CUE_STEPS times in one
      search: a small target in turbid water is identified only from nearer."""
      hit = seen()
      # (The cue is the task target's: a landmark searched for has none.)
      while hit is None and name == "target" and cue_steps[0] < CUE_STEPS and left() > 0:
        cue, cue_range, cue_elev = self._cue()
        if cue is None:
          return None
        step = CUE_STEP_M if cue_range is None else min(CUE_STEP_M, cue_range - CUE_STANDOFF_M)
        down = 0.0
        if cue_elev is not None and cue_elev < -CUE_LOW_DEG:
          room = self._room_to_descend()
          if room is not None:
            down = min(CUE_DESCENT_M, room)
        if step < 0.1:
          if down < 0.05:  # as close as the cue allows: the search looks on
            return None
          step = 0.0
        cue_steps[0] += 1
        heading = math.degrees(self._yaw()) + cue
        self.turn_to(heading, timeout=min(max(left(), 0.1), 20.0))
        hit = seen()
        if hit is not None or left() <= 0:
          return hit
        if step and self._clearance_or(30.0) < step + 1.0:  # something solid just ahead
          if down < 0.05:
            return hit
          step = 0.0
        p = ahead(heading, step)
        if p is None:
          return None
        z = _inside_depth(self.limits, p[2] + down)
        self.move_to(p[0], p[1], z, heading, speed, timeout=min(left(), 30.0), tolerance=0.1)
        hit = seen()
      return hit

    def left() -> float:
      return timeout - (self._b.sim_time(self._env) - t0)

    def look_back() -> Result | None:
      """Faces where `name` was last seen (within LOOKBACK_MAX_AGE_S, LOOKBACK_NEAR_M of the
      vehicle), first backing off to where it shows LOOKBACK_VIEW_DEG below the horizontal (at
      least LOOKBACK_MIN_M away) when it is nearer than that; then looks."""
      last = self._seen.get(name)
      if last is None or left() <= 0 or seen() is not None:
        return None
      p, t_seen = last
      v = self._vehicle()
      d = p[:2] - v[:2]
      dist = float(np.hypot(*d))
      if self._b.sim_time(self._env) - t_seen > LOOKBACK_MAX_AGE_S or dist > LOOKBACK_NEAR_M:
        return None
      heading = math.degrees(math.atan2(d[1], d[0])) if dist > 0.05 else math.degrees(self._yaw())
      drop = max(float(p[2] - v[2]), 0.0)
      need = max(LOOKBACK_MIN_M, drop / math.tan(math.radians(LOOKBACK_VIEW_DEG)))
      if dist >= need:
        self.turn_to(heading, timeout=min(max(left(), 0.1), 20.0))
      else:
        h = math.radians(heading)
        x, y = float(p[0] - need * math.cos(h)), float(p[1] - need * math.sin(h))
        try:
          self._check_position(x, y, float(v[2]))
        except RobotAPIError:  # no room behind: the search goes on from here
          return None
        self.move_to(x, y, float(v[2]), heading, speed, timeout=min(left(), 30.0), tolerance=0.1)
      return found()

    def over(reason: str = "timeout") -> Result:
      return self._summary("search_for_target", args, False, reason, t0)

    def to_edge(heading: float) -> float:
      """Distance from the vehicle along heading (deg) to the search's circle (0 outside it)."""
      v, h = self._vehicle(), math.radians(heading)
      dn, de = float(v[0]) - centre[0], float(v[1]) - centre[1]
      b = dn * math.cos(h) + de * math.sin(h)
      disc = b * b - (dn * dn + de * de - radius_m * radius_m)
      return max(-b + math.sqrt(disc), 0.0) if disc > 0 else 0.0

    def squares() -> Result:
      """Expanding squares inside the circle: from its centre, legs of leg_m, leg_m, 2 leg_m,
      2 leg_m, ... each cut short at the circle and SQUARE_WALL_M short of the free water ahead;
      once a leg is longer than the circle is wide, back to the centre and again, turned 45 deg."""
      turn = 0.0
      while True:
        if off_centre() > 0.3:
          hit, _ = to_centre()
          if hit is not None:
            return hit
        heading, length = yaw0 + turn, leg_m
        while length <= 2.0 * radius_m:
          for _ in range(2):
            if left() <= 0:
              return over()
            self.turn_to(heading, timeout=min(max(left(), 0.1), 20.0))
            hit = found()
            if hit is not None:
              return hit
            leg = min(length, to_edge(heading), self._clearance_or(30.0) - SQUARE_WALL_M)
            if leg >= look_m:
              hit, _ = go(heading, leg)
              if hit is not None:
                return hit
            heading += 90.0
          length += leg_m
        turn += 45.0

    def off_centre() -> float:
      """Horizontal distance from the vehicle to the search's centre."""
      v = self._vehicle()
      return math.hypot(centre[0] - v[0], centre[1] - v[1])

    def to_centre() -> tuple[Result | None, float]:
      """Faces the search's centre and flies there at the current depth, looking on the way;
      (found, the heading flown)."""
      v = self._vehicle()
      h = math.degrees(math.atan2(centre[1] - v[1], centre[0] - v[0]))
      self.turn_to(h, timeout=min(max(left(), 0.1), 20.0))
      hit, _ = fly((centre[0], centre[1], float(v[2])), h)
      return hit, h

    def fly(p: tuple[float, float, float], heading: float) -> tuple[Result | None, bool]:
      """Flies to p facing heading, looking every look_m on the way (a small target is identified
      only within about 1 m in turbid water: a 3 m step flew over the Shallow pipes unseen);
      (found, arrived). Not arrived: out of time, or it closed in on a cue (go on from here)."""
      v0 = self._vehicle()
      n_looks = max(1, int(math.ceil(math.hypot(p[0] - v0[0], p[1] - v0[1]) / look_m - 1e-9)))
      moved = cue_steps[0]
      for k in range(1, n_looks + 1):
        q = [float(v0[i] + k / n_looks * (p[i] - v0[i])) for i in range(2)]
        last = k == n_looks
        self.move_to(
          q[0], q[1], p[2], heading, speed, timeout=min(max(left(), 0.1), 60.0),
          tolerance=0.3 if last else 0.15,
        )  # fmt: skip
        if last:
          return None, True
        if left() <= 0:
          return None, False
        hit = found()
        if hit is not None or cue_steps[0] != moved:
          return hit, False
      return None, True

    def go(heading: float, dist: float) -> tuple[Result | None, bool]:
      """fly() dist m along heading; the workspace-limit result when that would leave it."""
      p = ahead(heading, dist)
      if p is None:
        return over("workspace limit"), False
      return fly(p, heading)

    def scan(yaw0: float) -> tuple[Result | None, dict[float, float]]:
      """One full turn in place; (found or None, heading -> clearance)."""
      clear: dict[float, float] = {}
      for k in range(int(math.ceil(360.0 / turn_step_deg))):
        if left() <= 0:
          return over(), clear
        if k:
          self.turn_to(yaw0 + k * turn_step_deg, timeout=min(left(), 20.0))
        hit = found()
        if hit is not None:
          return hit, clear
        c = self._clearance()
        if c is not None:
          clear[yaw0 + k * turn_step_deg] = c
      return None, clear

    if self._arm_out() and seen() is None:
      try:
        self.move_relative(forward=-CLEAR_BACK_M, speed=speed, timeout=min(left(), 20.0))
      except RobotAPIError:  # the workspace's edge behind: search from here
        pass
      if not self._holding() and left() > 0:
        q = [float(v) for v in ARM_STOW_Q]
        self._run("search_for_target/stow", {}, {"arm_q": q}, st.ARM, min(left(), 15.0))
    hit = look_back()
    if hit is not None:
      return hit
    yaw0 = math.degrees(self._yaw())
    if altitude is not None:
      hit = found()
      if hit is not None:
        return hit
      a = self._obs_field("vehicle", "altitude_m")
      if a is not None and abs(float(a) - altitude) > 0.3:
        v = self._vehicle()
        lim = self.limits
        z = _inside_depth(lim, float(v[2]) + float(a) - altitude)
        self.move_to(
          float(v[0]), float(v[1]), z, yaw0, speed, timeout=min(max(left(), 0.1), 60.0),
          tolerance=0.2,
        )  # fmt: skip
    for _ in range(3 if radius_m is not None else 0):  # outside the circle: to its centre first
      if off_centre() <= radius_m or left() <= 0:
        break
      hit, yaw0 = to_centre()
      if hit is not None:
        return hit
    if left() <= 0:
      return over()
    hit, clear = scan(yaw0)
    if hit is not None:
      return hit
    if radius_m is not None:
      return squares()

    def onward(hs: dict[float, float], back: float | None) -> dict[float, float]:
      """The headings of hs that do not lead back (more than 90 deg from `back`)."""
      return {
        h: c for h, c in hs.items() if back is None or abs(frames.wrap_deg(h - back)) > 90.0 + 1e-6
      }

    if clear:
      came_from: float | None = None
      while True:
        # A heading with room for a leg (2 explore_m of water) that does not lead back; else one
        # that does (a dead end: before, the search turned in place there until its timeout, as
        # the only open water lay behind it); else, with room nowhere, the most open heading (not
        # back, where there is one), for one leg of half its free water.
        roomy = {h: c for h, c in clear.items() if c >= 2.0 * explore_m}
        options = onward(roomy, came_from) or roomy or onward(clear, came_from) or clear
        heading = max(options, key=lambda h: (options[h], -abs(frames.wrap_deg(h - yaw0))))
        self.turn_to(heading, timeout=min(max(left(), 0.1), 20.0))
        short = None if roomy else options[heading] / 2.0
        while short is not None or self._clearance_or(30.0) >= 2.0 * explore_m:
          if left() <= 0:
            return over()
          leg, short = (explore_m if short is None else short), None
          if leg < look_m:
            break
          hit, arrived = go(heading, leg)
          if hit is not None:
            return hit
          if not arrived:  # out of time, or closed in on a cue: the leg starts again from here
            continue
          for g in (0.0, glance_deg, -glance_deg) if glance_deg > 0 else (0.0,):
            if g and left() > 0:
              self.turn_to(heading + g, timeout=min(left(), 20.0))
            hit = found()
            if hit is not None:
              return hit
          if glance_deg > 0 and left() > 0:
            self.turn_to(heading, timeout=min(left(), 20.0))
        if left() <= 0:
          return over()
        came_from = heading + 180.0
        yaw0 = heading
        hit, clear = scan(heading + turn_step_deg)
        if hit is not None:
          return hit
        if not clear:
          return over()
    v = self._vehicle()
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    heading, length = yaw0, leg_m
    while True:
      for _ in range(2):
        n_steps = max(1, int(math.ceil(length / leg_m - 1e-9)))
        step = length / n_steps
        for _ in range(n_steps):
          if left() <= 0:
            return over()
          h = math.radians(heading)
          nx, ny = x + step * math.cos(h), y + step * math.sin(h)
          try:
            self._check_position(nx, ny, z)
          except RobotAPIError:
            return over("workspace limit")
          self.move_to(nx, ny, z, heading, speed, timeout=min(left(), 60.0), tolerance=0.2)
          x, y = nx, ny
          hit = found()
          if hit is not None:
            return hit
        heading += 90.0
      length += leg_m

  def navigate_to_target(
    self,
    name: str = "target",
    standoff: float = 0.0,
    height: float = 0.0,
    depth: float | None = None,
    leg_m: float = 3.0,
    speed: float = 0.5,
    view_offset_deg: float = 20.0,
    tolerance: float = 0.3,
    timeout: float = 150.0,
  ) -> Result:
    """Flies to the target's estimated position (a landmark such as "charge_station", or the task's
    target), re-reading the estimate after every leg of at most leg_m metres: the goal is
    `standoff` m short of the estimate (horizontally, on the vehicle's side of it) and `height` m
    above it (or at NED depth `depth` when given); each leg runs straight toward the goal (depth
    changing along the way) without stopping, the last one settles. The vehicle faces the target
    turned view_offset_deg to port, so the target shows right of the image centre, clear of the arm
    hanging in front of the camera. ok when within `tolerance` m of the goal from the latest
    estimate (data: goal, target_position); reason "target not visible" when there is no estimate
    (never seen), "timeout" after `timeout` s of sim time."""
    _finite("navigate_to_target", standoff, height, leg_m, speed, view_offset_deg, tolerance)
    _finite("navigate_to_target", timeout)
    if self._est is None:
      raise RobotAPIError("no estimate source is configured")
    if not 0.0 <= standoff <= 10.0:
      raise RobotAPIError("standoff must be within 0..10 m")
    if not -5.0 <= height <= 10.0:
      raise RobotAPIError("height must be within -5..10 m")
    if not 0.5 <= leg_m <= 20.0:
      raise RobotAPIError("leg_m must be within 0.5..20 m")
    if not 0 < speed:
      raise RobotAPIError("speed must be positive")
    if not -60.0 <= view_offset_deg <= 60.0:
      raise RobotAPIError("view_offset_deg must be within -60..60")
    if not 0.05 <= tolerance <= 2.0:
      raise RobotAPIError("tolerance must be within 0.05..2 m")
    if not 0 < timeout <= 900.0:
      raise RobotAPIError("timeout must be within 0..900 s")
    if depth is not None:
      _finite("depth", depth)
    t0 = self._b.sim_time(self._env)
    args = {"name": name, "standoff": standoff, "height": height, "depth": depth, "leg_m": leg_m}
    lim = self.limits
    goal = p = None
    while True:
      left = timeout - (self._b.sim_time(self._env) - t0)
      e = self._estimate(name)
      if e.position is None:
        if p is None:
          return self._summary("navigate_to_target", args, False, "target not visible", t0)
      else:
        p = np.asarray(e.position, dtype=np.float64)
      v = self._vehicle()
      d = p[:2] - v[:2]
      dist_h = float(np.hypot(*d))
      u = d / dist_h if dist_h > 1e-6 else np.array([math.cos(self._yaw()), math.sin(self._yaw())])
      gz = float(depth) if depth is not None else float(p[2]) - height
      gz = _inside_depth(lim, gz)
      goal = np.array([*(p[:2] - standoff * u), gz])
      data = {"goal": _r3(goal), "target_position": _r3(p)}
      to_goal = goal - v[:3]
      dist = float(np.linalg.norm(to_goal))
      if dist <= tolerance:
        return self._summary("navigate_to_target", args, True, "ok", t0, data)
      if left <= 0:
        return self._summary("navigate_to_target", args, False, "timeout", t0, data)
      last = dist <= leg_m
      wp = goal if last else v[:3] + to_goal * (leg_m / dist)
      face = p[:2] - wp[:2]
      yaw = math.degrees(math.atan2(face[1], face[0])) if float(np.hypot(*face)) > 0.3 else None
      if yaw is not None:
        yaw -= view_offset_deg
      r = self.move_to(
        float(wp[0]),
        float(wp[1]),
        float(wp[2]),
        yaw,
        speed,
        timeout=min(left, 120.0),
        tolerance=tolerance if last else max(0.5, tolerance),
        settle=last,
      )
      if last and r.ok:
        continue  # re-check the goal against the latest estimate

  def orbit_target(
    self,
    name: str,
    standoff: float = 2.0,
    height: float = 1.0,
    laps: float = 1.0,
    step_m: float = 1.0,
    speed: float = 0.4,
    timeout: float = 240.0,
    min_altitude: float = 0.7,
  ) -> Result:
    """Circles a large structure seen by the front camera (a landmark of the observation with a
    "seen" entry: a wreck's hull, a pipe), hull-following: each step of step_m metres sideways to
    starboard while facing it, moving in or out so the structure stays `standoff` m away, at
    `height` m above its top (negative: below the top), never under min_altitude m above the floor
    (the observation's vehicle.altitude_m, when known). Where the seen entry carries a "trace" (the
    seen surface in cells), the cells seen so far are a map of the structure: the standoff is kept
    horizontally from the nearest mapped cell, which the vehicle faces, the top is the 30th
    percentile of the cells' tops (a thin mast is a few cells: it does not lift the orbit), and the
    orbit goes on from the map while nothing is in view. Without a trace it uses this frame's
    nearest seen surface and top, and when it drops out of view the vehicle turns to port (the way
    the structure went) until it is seen again. ok after the vehicle has gone laps times round the
    structure (the swept angle about the map's centre, else the landmark's estimated position, so a
    small loop round a mast does not count as a lap; data: swept_deg, turned_deg, steps, cells);
    reason "target lost" when a full turn finds nothing, "timeout" after `timeout` s of sim
    time."""
    _finite("orbit_target", standoff, height, laps, step_m, speed, timeout, min_altitude)
    obs_fn = getattr(self._est, "observation", None)
    if obs_fn is None:
      raise RobotAPIError("orbit_target needs an estimate source with observations")
    if not 0.5 <= standoff <= 10.0:
      raise RobotAPIError("standoff must be within 0.5..10 m")
    if not -5.0 <= height <= 10.0:
      raise RobotAPIError("height must be within -5..10 m")
    if not 0 < laps <= 5.0:
      raise RobotAPIError("laps must be within 0..5")
    if not 0.2 <= step_m <= 5.0:
      raise RobotAPIError("step_m must be within 0.2..5 m")
    if not 0 < speed:
      raise RobotAPIError("speed must be positive")
    if not 0 < timeout <= 900.0:
      raise RobotAPIError("timeout must be within 0..900 s")
    if not 0.0 <= min_altitude <= 10.0:
      raise RobotAPIError("min_altitude must be within 0..10 m")
    t0 = self._b.sim_time(self._env)
    args = {"name": name, "standoff": standoff, "height": height, "laps": laps}
    lim = self.limits
    turned, swept, steps, lost_turns = 0.0, 0.0, 0, 0
    prev_yaw = math.degrees(self._yaw())
    prev_az: float | None = None
    cells = _CellMap(ORBIT_CELL_M)
    while True:
      left = timeout - (self._b.sim_time(self._env) - t0)
      data = {
        "swept_deg": round(swept, 1), "turned_deg": round(turned, 1), "steps": steps,
        "cells": len(cells),
      }  # fmt: skip
      if abs(swept) >= 360.0 * laps:
        return self._summary("orbit_target", args, True, "ok", t0, data)
      if left <= 0:
        return self._summary("orbit_target", args, False, "timeout", t0, data)
      obs = obs_fn(self._env)
      lm = (obs.get("landmarks") or {}).get(name) or {}
      seen = lm.get("seen") if lm.get("visible") else None
      for p in (seen or {}).get("trace") or []:
        cells.add(p)
      v, yaw = self._vehicle(), math.degrees(self._yaw())
      mapped = cells.centres() if cells else None
      centre = mapped[:, :2].mean(axis=0) if mapped is not None else lm.get("position")
      if centre is not None:  # the angle swept about the structure
        az = math.degrees(math.atan2(v[1] - centre[1], v[0] - centre[0]))
        if prev_az is not None:
          swept += frames.wrap_deg(az - prev_az)
        prev_az = az
      if mapped is not None:
        d = mapped[:, :2] - v[:2]
        dist = np.hypot(d[:, 0], d[:, 1])
        j = int(np.argmin(dist))
        face = math.degrees(math.atan2(d[j, 1], d[j, 0]))
        nearest = float(dist[j])
        top = float(np.percentile(mapped[:, 2], ORBIT_TOP_PERCENTILE))
      elif seen:
        face = yaw + float(seen["bearing_deg"])
        nearest = float(seen["nearest_m"])
        top = float(seen["top_depth_m"])
      else:
        face = None
      if face is None:
        if lost_turns >= 12:
          return self._summary("orbit_target", args, False, "target lost", t0, data)
        lost_turns += 1
        self.turn_to(yaw - 30.0, timeout=min(left, 20.0))
      else:
        lost_turns = 0
        radial = max(-step_m, min(step_m, nearest - standoff))
        h = math.radians(face)
        fwd = np.array([math.cos(h), math.sin(h)])
        right = np.array([-math.sin(h), math.cos(h)])
        xy = v[:2] + radial * fwd + step_m * right
        z = top - height
        alt = (obs.get("vehicle") or {}).get("altitude_m")
        if alt is not None:  # not into the floor
          z = min(z, float(v[2]) + float(alt) - min_altitude)
        z = _inside_depth(lim, z)
        try:
          self._check_position(float(xy[0]), float(xy[1]), z)
        except RobotAPIError as err:
          return self._summary("orbit_target", args, False, f"workspace limit: {err}", t0, data)
        self.move_to(
          float(xy[0]), float(xy[1]), z, face, speed, timeout=min(left, 30.0), tolerance=0.3,
          settle=False,
        )  # fmt: skip
        steps += 1
      now_yaw = math.degrees(self._yaw())
      turned += frames.wrap_deg(now_yaw - prev_yaw)
      prev_yaw = now_yaw

  def inspect_pipe(
    self,
    name: str,
    height: float = 0.6,
    view_m: float = 1.6,
    range_m: float = 2.8,
    step_m: float = 0.8,
    speed: float = 0.3,
    timeout: float = 300.0,
  ) -> Result:
    """Inspects a pipe lying on the floor along its whole length, looking along it from above (a
    camera looking across a pipe sees only its near flank; one looking along it from above sees
    the crown and both flanks). `name`: a landmark of the observation whose "seen" entry carries a
    "trace" (the seen pipe in 0.5 m cells, each with its top). The cells seen so far form a map of
    the pipe (a cell more than 0.5 m above or below the median top of the mapped and the newly
    seen cells is something else); a cell counts as inspected once it is seen within range_m of the camera, from above (at
    least 8 deg down) and nearly along the pipe's local direction (the angle off the axis small
    enough that both flanks face the camera). The vehicle flies to the viewpoint of the nearest
    uninspected cell, view_m m behind it along the pipe (either way along it, the nearer; the
    other way when that one cannot be reached, e.g. against a wall) and `height` m above the
    pipe's top, facing along the pipe, in steps of at most step_m m, re-reading the observation
    after each; cells it sees further ahead join the map, so it follows the pipe round bends to its
    ends. A cell still uninspected after 3 tries is given up. When every mapped cell is inspected
    or given up, it flies 1 m past each end of the map in turn, looking along the pipe and 35 deg
    to either side (the pipe may go on where its colour faded, or round a bend). ok when that finds
    nothing new (data: cells, inspected, given_up, steps); reason "target not visible"
    when nothing of the pipe has been seen, "timeout" after `timeout` s of sim time."""
    _finite("inspect_pipe", height, view_m, range_m, step_m, speed, timeout)
    obs_fn = getattr(self._est, "observation", None)
    if obs_fn is None:
      raise RobotAPIError("inspect_pipe needs an estimate source with observations")
    if not 0.2 <= height <= 3.0:
      raise RobotAPIError("height must be within 0.2..3 m")
    if not 0.5 <= view_m <= 3.0:
      raise RobotAPIError("view_m must be within 0.5..3 m")
    if not 1.0 <= range_m <= 5.0:
      raise RobotAPIError("range_m must be within 1..5 m")
    if not 0.2 <= step_m <= 3.0:
      raise RobotAPIError("step_m must be within 0.2..3 m")
    if not 0 < speed:
      raise RobotAPIError("speed must be positive")
    if not 0 < timeout <= 900.0:
      raise RobotAPIError("timeout must be within 0..900 s")
    t0 = self._b.sim_time(self._env)
    args = {"name": name, "height": height, "view_m": view_m, "range_m": range_m}
    lim = self.limits
    cells = _CellMap(PIPE_CELL_M)
    centre = cells.centre
    inspected: set[tuple[int, int]] = set()
    tries: dict[tuple[int, int], int] = {}
    blocked: set[tuple[tuple[int, int], int]] = set()
    probed: set[tuple[tuple[int, int], bool]] = set()  # (cell, which way out) looked past
    probes: list[tuple[np.ndarray, float]] = []
    steps = 0

    def axis(k) -> np.ndarray | None:
      """Unit horizontal direction of the pipe at cell k (PCA of the mapped cells near it)."""
      c = centre(k)
      near = [centre(j)[:2] for j in cells if float(np.hypot(*(centre(j)[:2] - c[:2]))) <= 0.8]
      if len(near) < 2:
        return None
      q = np.asarray(near) - np.mean(near, axis=0)
      _, vec = np.linalg.eigh(q.T @ q)
      return vec[:, -1] / np.linalg.norm(vec[:, -1])

    def data() -> dict[str, Any]:
      gave_up = [k for k in cells if k not in inspected and tries.get(k, 0) >= PIPE_TRIES]
      return {
        "cells": len(cells), "inspected": len(inspected), "given_up": len(gave_up),
        "steps": steps,
      }  # fmt: skip

    while True:
      left = timeout - (self._b.sim_time(self._env) - t0)
      lm = (obs_fn(self._env).get("landmarks") or {}).get(name) or {}
      seen = lm.get("seen") if lm.get("visible") else None
      v, yaw = self._vehicle(), self._yaw()
      fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
      now = []
      trace = (seen or {}).get("trace") or []
      tops = [float(centre(j)[2]) for j in cells] + [float(p[2]) for p in trace]
      level = float(np.median(tops)) if len(tops) >= 3 else None
      for p in trace:
        p = np.asarray(p, dtype=np.float64)
        if level is not None and abs(float(p[2]) - level) > PIPE_LEVEL_M:
          continue  # not the pipe lying on the floor (something else of its colour)
        now.append(cells.add(p))
      for k in now:  # inspected: in range, seen from above, nearly along the pipe, in the cone
        if k in inspected:
          continue
        d = centre(k) - v[:3]
        dist = float(np.linalg.norm(d))
        h = float(np.hypot(d[0], d[1]))
        dep = math.atan2(float(d[2]), max(h, 1e-6))
        u = axis(k)
        if dist > range_m or dep < math.radians(8.0) or u is None or h < 1e-3:
          continue
        if float(d @ fwd) / dist < math.cos(math.radians(PIPE_CONE_DEG)):
          continue
        off = abs(float(u[0] * d[1] - u[1] * d[0])) / h  # sin of the angle off the axis
        if off <= PIPE_FLANK_MARGIN * math.tan(dep) / math.tan(math.radians(60.0)):
          inspected.add(k)
      if not cells:
        return self._summary("inspect_pipe", args, False, "target not visible", t0, data())
      if left <= 0:
        return self._summary("inspect_pipe", args, False, "timeout", t0, data())
      # The next viewpoint: the nearest one of an uninspected cell (either way along the pipe).
      best = None
      for k in cells:
        if k in inspected or tries.get(k, 0) >= PIPE_TRIES:
          continue
        c = centre(k)
        u = axis(k)
        if u is None:
          d = c[:2] - v[:2]
          n = float(np.hypot(*d))
          u = d / n if n > 1e-6 else fwd[:2]
          signs = (1,)
        else:
          signs = (1, -1)
        for sgn in signs:
          if (k, sgn) in blocked:
            continue
          look = sgn * u
          vp = np.array([*(c[:2] - view_m * look), c[2] - height])
          cost = float(np.linalg.norm(vp[:2] - v[:2])) + 0.5 * (1.0 - float(look @ fwd[:2]))
          if best is None or cost < best[0]:
            best = (cost, k, sgn, vp, look)
      if best is not None:
        probes.clear()
      elif not probes:
        # Everything mapped is inspected: look past the nearest unprobed end of the map (the pipe
        # may go on where its colour faded or round a bend out of view), else done.
        ends = []
        for k in cells:
          u = axis(k)
          if u is None:
            continue
          c = centre(k)
          proj = [float((centre(j)[:2] - c[:2]) @ u) for j in cells
                  if float(np.hypot(*(centre(j)[:2] - c[:2]))) <= 1.2]  # fmt: skip
          if min(proj) > -0.1:
            ends.append((k, c, -u, False))
          if max(proj) < 0.1:
            ends.append((k, c, u, True))
        todo = [e for e in ends if (e[0], e[3]) not in probed]
        if not todo:
          return self._summary("inspect_pipe", args, True, "ok", t0, data())
        _, c, out, _ = min(todo, key=lambda e: float(np.hypot(*(e[1][:2] - v[:2]))))
        for j, cj, oj, sj in ends:  # this end (both columns of cells of a pipe on a cell boundary)
          if float(np.hypot(*(cj[:2] - c[:2]))) <= 0.6 and float(oj @ out) > 0.5:
            probed.add((j, sj))
        at = np.array([*(c[:2] + PIPE_PROBE_M * out), c[2] - height])
        yaw_out = math.degrees(math.atan2(out[1], out[0]))
        probes.extend((at, yaw_out + g) for g in (0.0, PIPE_GLANCE_DEG, -PIPE_GLANCE_DEG))
      if best is None:
        at, yaw_p = probes.pop(0)
        at = at.copy()
        at[2] = _inside_depth(lim, at[2])
        try:
          self._check_position(float(at[0]), float(at[1]), float(at[2]))
        except RobotAPIError:
          continue
        d = float(np.linalg.norm(at - v[:3]))
        self.move_to(
          float(at[0]), float(at[1]), float(at[2]), yaw_p, speed,
          timeout=min(left, 10.0 + 2.0 * d / min(speed, lim.max_speed)), tolerance=0.3,
          settle=False,
        )  # fmt: skip
        steps += 1
        continue
      _, k, sgn, vp, look = best
      vp[2] = _inside_depth(lim, vp[2])
      to = vp - v[:3]
      dist = float(np.linalg.norm(to))
      last = dist <= step_m
      wp = vp if last else v[:3] + to * (step_m / dist)
      try:
        self._check_position(float(wp[0]), float(wp[1]), float(wp[2]))
      except RobotAPIError:
        blocked.add((k, sgn))
        continue
      r = self.move_to(
        float(wp[0]), float(wp[1]), float(wp[2]), math.degrees(math.atan2(look[1], look[0])),
        speed, timeout=min(left, 4.0 + 2.0 * min(dist, step_m) / min(speed, lim.max_speed)),
        tolerance=0.25, settle=False,
      )  # fmt: skip
      steps += 1
      if last:
        tries[k] = tries.get(k, 0) + 1
      if not r.ok and float(r.errors.get("position_m", 0.0)) > 0.5 * min(dist, step_m):
        blocked.add((k, sgn))  # could not get there (a wall, the structure): the other way

  def follow_target(
    self,
    name: str = "target",
    distance: float = 2.0,
    duration: float = 60.0,
    depth: float | None = None,
    update_s: float = 0.5,
    lost_s: float = 10.0,
  ) -> Result:
    """Keeps `distance` metres (horizontal) from a moving target for `duration` s of sim time,
    trailing it on its side of the vehicle and facing it, at `depth` (NED m; default: the current
    depth). Every update_s s it re-reads the estimate and moves the set-point with the target's
    estimated velocity in between. ok after the duration with data mean/max distance (m); reason
    "target lost" when it was not visible for lost_s s."""
    _finite("follow_target", distance, duration, update_s, lost_s)
    if self._est is None:
      raise RobotAPIError("no estimate source is configured")
    if not 0.5 <= distance <= 20.0:
      raise RobotAPIError("distance must be within 0.5..20 m")
    if not 0 < duration <= 900.0:
      raise RobotAPIError("duration must be within 0..900 s")
    if not 0.1 <= update_s <= 5.0:
      raise RobotAPIError("update_s must be within 0.1..5 s")
    if depth is not None:
      _finite("depth", depth)
      self._check_position(*self._vehicle()[:2], depth)
    t0 = self._b.sim_time(self._env)
    t_end = t0 + self._timeout(duration)
    args = {"name": name, "distance": distance, "duration": duration, "depth": depth}
    last: tuple[float, np.ndarray] | None = None
    vel = np.zeros(2)
    last_seen = t0
    dists: list[float] = []
    while True:
      now = self._b.sim_time(self._env)
      if now >= t_end - 1e-6:
        break
      e = self._estimate(name)
      v = self._vehicle()
      z = float(v[2]) if depth is None else float(depth)
      sp: dict[str, Any] = {}
      if e.visible and e.position is not None:
        p = np.asarray(e.position, dtype=np.float64)
        last_seen = now
        if last is not None and now - last[0] > 1e-6:
          raw = (p[:2] - last[1][:2]) / (now - last[0])
          vel = 0.5 * vel + 0.5 * raw
        last = (now, p)
        d = v[:2] - p[:2]
        n = float(np.hypot(*d))
        dists.append(n)
        if n > 1e-3:
          u = d / n
        elif float(np.hypot(*vel)) > 1e-3:
          u = -vel / float(np.hypot(*vel))
        else:
          u = np.array([-math.cos(self._yaw()), -math.sin(self._yaw())])
        goal = p[:2] + distance * u
        try:
          self._check_position(float(goal[0]), float(goal[1]), z)
        except RobotAPIError as err:
          return self._summary("follow_target", args, False, f"workspace limit: {err}", t0)
        face = math.atan2(-u[1], -u[0])
        sp = {
          "vehicle_pos": [float(goal[0]), float(goal[1]), z],
          "vehicle_vel": [float(vel[0]), float(vel[1]), 0.0],
          "vehicle_yaw": face,
          "speed_limit": self.limits.max_speed,
        }
      elif now - last_seen >= lost_s:
        return self._summary(
          "follow_target", args, False, "target lost", t0, self._dist_data(dists)
        )
      r = self._b.post(self._env, sp, st.WAIT, timeout_s=min(update_s, t_end - now)).result()
      if r.status == st.CLOSED:
        raise TrialOver("trial over during follow_target")
      if r.status == "fault":
        return self._summary("follow_target", args, False, "fault", t0, self._dist_data(dists))
    return self._summary("follow_target", args, True, "ok", t0, self._dist_data(dists))

  # -- bookkeeping of composite primitives ------------------------------------------------------------
  def _arm_out(self) -> bool:
    """The arm is out of its stowed pose (scene.ARM_STOW) by more than ARM_OUT_RAD on a joint."""
    q = np.asarray(self._b.state(self._env).get("arm_q", ()), np.float64)
    if q.size != len(ARM_STOW_Q):
      return False
    return bool(np.max(np.abs(q - ARM_STOW_Q)) > ARM_OUT_RAD)

  def _holding(self) -> bool:
    """The gripper holds an object (False on a backend without the physics to tell)."""
    return getattr(self._b, "world", None) is not None and bool(self._gripper()["holding"])

  def _obs_field(self, *path: str) -> Any:
    """The observation's field at path (e.g. "vehicle", "clearance_m"); None without an
    observation or that field."""
    obs_fn = getattr(self._est, "observation", None)
    v = obs_fn(self._env) if obs_fn is not None else None
    for k in path:
      if not isinstance(v, Mapping):
        return None
      v = v.get(k)
    return v

  def _cue(self) -> tuple[float | None, float | None, float | None]:
    """The target's quality.cue_bearing_deg, cue_range_m and cue_elevation_deg (perception: its
    colour seen too small to identify), each None when absent."""
    q = self._obs_field("target", "quality") or {}

    def num(k: str) -> float | None:
      v = q.get(k)
      return None if v is None or not math.isfinite(float(v)) else float(v)

    return num("cue_bearing_deg"), num("cue_range_m"), num("cue_elevation_deg")

  def _room_to_descend(self) -> float | None:
    """How far (m, >= 0) the vehicle may go down before it is CUE_MIN_ALTITUDE_M above the floor
    (the observation's vehicle.altitude_m); None without an altitude."""
    a = self._obs_field("vehicle", "altitude_m")
    return None if a is None else max(0.0, float(a) - CUE_MIN_ALTITUDE_M)

  def _clearance(self) -> float | None:
    """Free water ahead (m) from the observation (vehicle.clearance_m), or None without one."""
    c = self._obs_field("vehicle", "clearance_m")
    return None if c is None else float(c)

  def _clearance_or(self, default: float) -> float:
    c = self._clearance()
    return default if c is None else c

  @staticmethod
  def _dist_data(dists: list[float]) -> dict[str, Any]:
    if not dists:
      return {"mean_distance_m": None, "max_distance_m": None}
    return {
      "mean_distance_m": round(float(np.mean(dists)), 3),
      "max_distance_m": round(float(np.max(dists)), 3),
    }

  def _summary(
    self, name: str, args: dict, ok: bool, reason: str, t0: float, data: dict | None = None
  ) -> Result:
    data = dict(data or {})
    data["estimate_source"] = self._est.name if self._est else None
    result = Result(ok, reason, {}, round(self._b.sim_time(self._env) - t0, 3), data)
    self.calls.append({"primitive": name, "args": args, "result": result.to_json()})
    return result
