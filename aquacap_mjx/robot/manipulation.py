"""Manipulation primitives of the robot API: the gripper, the arm in joint space and in Cartesian
space, aligning the open gripper with a target, lifting and placing.

Owns `ManipulationAPI`, a mixin that `robot.api.RobotAPI` inherits: it uses RobotAPI's plumbing
(`self._run` posts set-points to the backend and waits for the command's jitted completion check;
`self._b`, `self._env`, `self._est`, `self.limits`, `self._timeout`; `self._seen`, the last
sighting of each target, which `_estimate` keeps) and adds the primitives below.
It does not own the controllers (control/arm.py IK and joint hold, control/gripper.py force-limited
fingers and the held readout), the stepper, or the motion limits' values (api.MotionLimits).

Frames (the API's surface): world NED (x north, y east, z down, metres); the vehicle body frame FRD
(x forward, y right, z down, metres from the vehicle's centre of origin CO). Arm joints E, D, C, B
in radians within the Alpha 5 ranges. Grip force in newtons per finger. Targets come from the
configured estimate source (perception; ground truth only when the privileged source was selected,
which every result records as data["estimate_source"]).

Grasp geometry. A standing target (axis within 45 deg of vertical) is taken from the side: the
approach axis points forward (about 15 deg up in the arm's home pose, scene.ARM_HOME; the task
scenes start stowed, scene.ARM_STOW, out of the front camera's line of sight), the fingers close
across the target horizontally. A lying target is taken from above: the approach axis points down, the vehicle
heads along the target's axis so the fingers close across it. In both the gripper first stops
`PREGRASP` m short of the target (behind it along the approach, or above it) and then moves in along
a straight line of IK waypoints, re-solved from the latest vehicle pose and estimate at each one.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import threading
from typing import Any

import jax
import mujoco
import numpy as np

from aquacap_mjx.control import arm as arm_lib
from aquacap_mjx.control import gripper as gripper_lib
from aquacap_mjx.robot import stepper as st
from aquacap_mjx.sim import frames, scene

# Body-frame FRD grasp-centre positions of the two grasp poses (m) and their approach directions.
# SIDE: the arm's home pose (scene.HOME_GRASP_CENTER_FLU), in the front camera's view. TOP: the arm
# hanging down in front of the hull, the approach axis within a few degrees of vertical.
SIDE_GRASP_FRD = tuple(float(v) for v in frames.F @ np.asarray(scene.HOME_GRASP_CENTER_FLU))
SIDE_APPROACH_FRD = (1.0, 0.0, 0.0)
# TOP: E, D, C, B = pi, 0.25, 3.35, 2.094; approach 2.4 deg off vertical, C off its 3.5 limit.
TOP_GRASP_FRD = (0.256, 0.0, 0.484)
TOP_APPROACH_FRD = (0.0, 0.0, 1.0)
STANDING_COS = math.cos(math.radians(45.0))  # |axis . down| above this: a standing target
PREGRASP = 0.08  # m: the gripper stops this far short of the target before moving in
# m, world up: a side grasp's pre-grasp point is this much above the grasp goal, and the goal this
# much above the target's centre. The Alpha 5 has no wrist pitch: at the home pose's reach the
# fingers point 21 deg up, at the pre-grasp's (8 cm shorter) 34 deg, which lowers the rear of the
# Hand-E body (its collision capsule, r 28 mm, ends 0.108 m behind the grasp centre) by
# 0.108 (sin 34 - sin 21) = 2.2 cm. With a standing 0.151 m target's centre 7.55 cm above the
# floor, the body then lay on the floor 8 cm short of the target and the move in timed out
# (pick_red_factory trial 1, MuJoCo's contacts: hande_body_col-floor; "pre-grasp: timeout" opened
# most grasps of agent_results.md sample 7); at the goal itself its clearance is
# 0.0755 - 0.108 sin 21 - 0.028 = 8 mm, less than the vehicle's station-keeping error. The 21 mm
# pads stay on the target's side.
SIDE_PREGRASP_RISE = 0.03
SIDE_GRASP_RISE = 0.01
# m: ... and from above, this far: the wrist camera sits 51 mm behind the grasp centre (hande_base
# camera z 0.085 against the grasp_center site's 0.136), and perception's near limit is 0.15 m
# (perception.toml [nearfield] min_depth_m). From PREGRASP above lying pipe0 its top was 0.11 m from
# the camera: too_few_points (14 and 38 points) in pick_pipe0_factory and pick_pipe0_shallow trial 0
# (session 7's per-estimate logs), so the align never re-fitted and descended on the first fit, taken
# 12 s earlier from 0.9 m away. The Factory pipe lay still; the Shallow one had rolled 4 cm in the
# current by then, the jaws came down on its side and closed on nothing. From TOP_PREGRASP the top is
# 0.19 m away and the pipe's sides 0.19-0.23 m: inside the near-field's band.
TOP_PREGRASP = 0.16
RISE_FIRST_M = 0.05  # m: a top grasp from this much below its pre-grasp depth rises there first
# Both grasps aim the grasp centre at the pads' middle, the target's axis crossing their straight
# part (+-8.5 mm along the approach, models/alpha5_hande.xml) with the most margin either way. Past
# it, on the rounded ends, the squeeze pushes the object further toward the palm until it leaves the
# fingers. Aiming 3.5 mm past the axis did that twice: a top grasp's last vehicle correction (3-4 mm
# off) put lying pipe0 8.6 mm toward the palm (pick_pipe0_shallow trial 0), and a side grasp's arm
# overshoot (see ARM_SETTLE) put the red target 7.6 mm there, out during the 0.3 m lift
# (transfer_red_shallow trials 0 and 2; tests/robot/test_manipulation.py env 3). The 3.5 mm was
# set against an outward creep that came from MJX's capsule-cylinder contact, which sim/collide.py
# replaces.
# An align that starts with the target not visible holds station and looks again every
# REACQUIRE_STEP_S for up to ALIGN_REACQUIRE_S (sim time) before it fails. At 1.4-1.6 m the wrist
# camera's fit is at its depth-noise limit and comes and goes from one 0.1 s frame to the next, with
# nothing in the front view to fall back on: transfer_red_shallow trial 19 (GPU, 2026-12-25) had it
# fitted at t = 0, rejected as too noisy 0.1 s later when align_with_target began, and the failed
# align cost a replan (the replan's locate_target found it in 0.1 s).
ALIGN_REACQUIRE_S = 1.0
REACQUIRE_STEP_S = 0.1
WAYPOINT_STEP = 0.02  # m between IK waypoints on a straight end-effector path
# Waypoints one straight line may take. A goal that keeps moving (an estimate jumping between two
# fits 14 cm apart, a toppled target) can use them all without arriving; the line then ends and
# says how far from the goal (before: "ended nan mm from the goal", transfer_red_shallow trial 18).
LINE_MAX_WAYPOINTS = 200
ALIGN_TOLERANCE = 0.01  # m: grasp centre within this of the goal counts as aligned
FINE_TOLERANCE = 0.001  # m: a final residual above this gets a corrective step
# The end of a straight arm line (the side grasp's move in, move_end_effector) waits ARM_SETTLE s
# of sim time before it reads the residual, and corrects it up to FINE_STEPS times. An arm command
# is done once every joint is within ARM_TOLERANCE (0.03 rad, up to 15 mm at the pads), while the
# joints are still closing in. A residual read then and aimed past overshot: the side grasp's one
# correction put the red target's axis 7.6 mm toward the palm from the pads' middle (goal 3.5 mm
# then), past their straight part (+-6.5 mm then, models/alpha5_hande.xml). On the rounded ends the
# squeeze pushed it further in, and it left the fingers during the 0.3 m lift
# (transfer_red_shallow trials 0 and 2; measured in a 0.2 m/s current along the approach,
# tests/robot/test_manipulation.py env 3).
ARM_SETTLE = 0.6  # s of sim time: the servos' settling (0.5 rad/s, about 5 time constants)
FINE_STEPS = 2
ARM_TOLERANCE = 0.03  # rad: an arm command is done when every joint is this close
# rad: a straight-line waypoint (2 cm) never needs more joint motion on one elbow branch; more means
# the IK found the target on another branch only
BRANCH_SWING = 1.0
ARM_WAYPOINT_TOLERANCE = 0.06  # rad: intermediate waypoints need not settle
GRIPPER_TOLERANCE = 0.002  # m of opening
SQUEEZE_SETTLE = 0.3  # s of sim time after the fingers stop, before reading the grasp
PLACE_CLEARANCE = 0.15  # m: place() lowers from this high above the goal and backs off by it
VEHICLE_TOLERANCE = 0.03  # m: vehicle set-points of manipulation are reached this close
VEHICLE_SPEED = 0.2  # m/s: manipulation moves the vehicle gently
LIFT_SPEED = (
  0.05  # m/s: lifting and placing, gentler still (a held object's inertia loads the pads)
)
SAG_TOLERANCE = 0.01  # rad: a held load's residual joint sag that lift() leaves alone
SAG_STEPS = 3  # set-point corrections for a held load (see _hold_arm_under_load)
SAG_SETTLE = ARM_SETTLE  # s of sim time after each: the servos' settling
SAG_MAX_STEP = 0.3  # rad per correction: the servos saturate (9 N m) at 0.3 rad of error


@dataclasses.dataclass(frozen=True)
class _Kit:
  """Per-world models and jitted readouts shared by every env's API."""

  arm: arm_lib.ArmModel
  grip: gripper_lib.GripperModel
  mjx_model: Any
  status: Any  # jitted d -> GripperStatus
  grasp_frame: Any  # jitted (d, q) -> (pos FRD, approach FRD)
  geom_names: dict[int, str]


_KITS: dict[int, tuple[Any, _Kit]] = {}
_KITS_LOCK = threading.Lock()


def _kit(world) -> _Kit:
  with _KITS_LOCK:
    hit = _KITS.get(id(world))
    if hit is not None and hit[0] is world:
      return hit[1]
    m = world.mj_model
    arm = arm_lib.arm_model(m, world.scene.home_qpos, world.hydro)
    grip = gripper_lib.gripper_model(m)
    mx = world.mjx_model
    names = {}
    for o, g in zip(world.scene.config.objects, world.scene.object_geoms, strict=False):
      names[int(g)] = o.name
    kit = _Kit(
      arm=arm,
      grip=grip,
      mjx_model=mx,
      status=jax.jit(lambda d: gripper_lib.gripper_status(mx, grip, d)),
      grasp_frame=jax.jit(lambda d, q: arm_lib.grasp_frame(mx, d, arm, q)),
      geom_names=names,
    )
    _KITS[id(world)] = (world, kit)
    return kit


def _quat_to_mat(q) -> np.ndarray:
  r = np.zeros(9)
  mujoco.mju_quat2Mat(r, np.asarray(q, dtype=np.float64))
  return r.reshape(3, 3)


def _finite_args(name: str, **vals: Any) -> None:
  for k, v in vals.items():
    if isinstance(v, bool | np.bool_) or not isinstance(v, numbers.Real) or not math.isfinite(v):
      from aquacap_mjx.robot.api import RobotAPIError

      raise RobotAPIError(f"{name}: {k} must be a finite number, got {v!r}")


def _error(msg: str) -> Exception:
  from aquacap_mjx.robot.api import RobotAPIError

  return RobotAPIError(msg)


def _result(ok: bool, reason: str, errors: dict, elapsed: float, data: dict):
  from aquacap_mjx.robot.api import Result

  return Result(
    ok=bool(ok),
    reason=reason,
    errors={k: round(float(v), 4) for k, v in errors.items()},
    elapsed_s=round(float(elapsed), 3),
    data=data,
  )


class ManipulationAPI:
  """Gripper, arm and grasping primitives (mixed into RobotAPI; see the module docstring)."""

  # -- plumbing ------------------------------------------------------------------------------------
  def _mk(self) -> _Kit:
    return _kit(self._b.world)

  def _data(self):
    env_data = getattr(self._b, "env_data", None)
    if env_data is not None:
      return env_data(self._env)
    with self._b._lock:
      return jax.tree_util.tree_map(lambda a: a[self._env], self._b.wstate.data)

  def _now(self) -> float:
    return float(self._b.sim_time(self._env))

  def _vehicle_pose(self) -> tuple[np.ndarray, np.ndarray]:
    """(position NED (3,), rotation body FRD -> NED (3, 3)) of the vehicle now."""
    v = np.asarray(self._b.state(self._env)["vehicle"], dtype=np.float64)
    return v[:3], _quat_to_mat(v[3:7])

  def _gripper(self, d=None) -> dict[str, Any]:
    """The gripper state: opening_m, holding (both pads press the same object above
    gripper.HELD_FORCE), object (its name or None), pad_force_n (left, right)."""
    k = self._mk()
    s = k.status(self._data() if d is None else d)
    held = bool(s.held)
    g = int(s.pad_geom[0])
    return {
      "opening_m": round(float(s.opening), 4),
      "holding": held,
      "object": k.geom_names.get(g) if held else None,
      "pad_force_n": [round(float(f), 2) for f in np.asarray(s.pad_force)],
    }

  def _grasp_center(self, d=None, q=None) -> tuple[np.ndarray, np.ndarray]:
    """(grasp centre (3,), approach axis (3,)) in the vehicle frame FRD at arm joints q (default:
    the current ones)."""
    k = self._mk()
    d = self._data() if d is None else d
    q = arm_lib.arm_joints(k.arm, d.qpos) if q is None else np.asarray(q, np.float32)
    p, a = k.grasp_frame(d, q)
    return np.asarray(p, np.float64), np.asarray(a, np.float64)

  def _arm_q(self) -> np.ndarray:
    """The arm's joint angles now (rad)."""
    return np.asarray(self._b.state(self._env)["arm_q"], np.float64)

  def _arm_setpoint(self) -> np.ndarray:
    sp = getattr(self._b, "setpoints", None)
    if sp is None:
      return self._arm_q()
    return np.asarray(sp.arm_q[self._env], np.float64)

  def _estimate(self, name: str):
    if not isinstance(name, str) or not name:
      raise _error(f"target name must be a non-empty string, got {name!r}")
    if self._est is None:
      raise _error("no estimate source is configured")
    e = self._est.estimate(self._env, name)
    if e.visible and e.position is not None:
      # Where it was last seen, for a search that starts with it out of view (search_for_target).
      self._seen[name] = (np.asarray(e.position, np.float64).copy(), self._b.sim_time(self._env))
    return e

  def _data_base(self) -> dict[str, Any]:
    return {"estimate_source": self._est.name if self._est else None}

  def _post_arm(self, name: str, args: dict, q: np.ndarray, timeout: float, tol: float):
    return self._run(
      name, args, {"arm_q": [float(v) for v in q]}, st.ARM, timeout, pos_tol=float(tol)
    )

  def _post_vehicle(
    self, name, args, pos, yaw, timeout, tol=VEHICLE_TOLERANCE, speed=VEHICLE_SPEED
  ):
    self._check_position(float(pos[0]), float(pos[1]), float(pos[2]))
    sp = {
      "vehicle_pos": [float(v) for v in pos],
      "vehicle_yaw": float(yaw),
      "speed_limit": min(speed, self.limits.max_speed),
    }
    return self._run(
      name, args, sp, st.VEHICLE, timeout, pos_tol=tol, yaw_tol=math.radians(3.0), speed_tol=0.03
    )

  def _ik(self, target_frd, approach=None, wrist_roll=None, d=None) -> arm_lib.IKSolution:
    k = self._mk()
    d = self._data() if d is None else d
    return arm_lib.solve_ik(k.mjx_model, k.arm, d, target_frd, approach, wrist_roll=wrist_roll)

  def _ik_from(self, target_frd, q_ref, wrist_roll=None) -> arm_lib.IKSolution:
    """IK for target_frd on the elbow branch of joints q_ref: least joint motion from q_ref."""
    d = self._data()
    adr = jax.numpy.asarray(self._mk().arm.qpos_adr)
    ref = d.replace(qpos=d.qpos.at[adr].set(jax.numpy.asarray(q_ref, d.qpos.dtype)))
    return self._ik(target_frd, None, wrist_roll, ref)

  def _line(
    self,
    name: str,
    goal_fn,
    approach,
    timeout_end: float,
    wrist_roll=None,
    step: float = WAYPOINT_STEP,
    fine: bool = True,
  ):
    """Moves the grasp centre to goal_fn() (body FRD, re-evaluated at every waypoint: the vehicle
    drifts) along a straight line in waypoints of `step` m; fine: settles and corrects the end
    (_fine), else it ends once the last waypoint's joints are within ARM_TOLERANCE. Returns (Result
    of the last arm command or a refusal, final error m)."""
    last = None
    for _ in range(LINE_MAX_WAYPOINTS):
      d = self._data()
      here, _ = self._grasp_center(d)
      goal = np.asarray(goal_fn(), np.float64)
      gap = goal - here
      dist = float(np.linalg.norm(gap))
      final = dist <= step * 1.5
      wp = goal if final else here + gap * (step / dist)
      # Waypoints stay on the current elbow branch: least joint motion from the current pose, no
      # approach preference (a preferred branch elsewhere would swing the fingers through the
      # target). The branch is picked once, by the caller's joint move to the start.
      sol = self._ik(wp, None, wrist_roll, d)
      if not sol.reachable:
        return _result(False, f"unreachable: {sol.reason}", {"grasp_center_m": dist}, 0.0, {}), dist
      q_now = np.asarray(arm_lib.arm_joints(self._mk().arm, d.qpos))
      swing = float(np.max(np.abs(np.asarray(sol.joints)[:3] - q_now[:3])))
      if swing > BRANCH_SWING:
        # Off the current branch: the arm would swing through the workspace (and the target).
        reason = (
          f"unreachable: the straight line leaves the arm's current elbow branch at "
          f"{np.round(wp, 3).tolist()} m (a {swing:.2f} rad swing)"
        )
        return _result(False, reason, {"grasp_center_m": dist}, 0.0, {}), dist
      left = timeout_end - self._now()
      if left <= 0.05:
        return _result(False, "timeout", {"grasp_center_m": dist}, 0.0, {}), dist
      tol = ARM_TOLERANCE if final else ARM_WAYPOINT_TOLERANCE
      args = {
        "waypoint_frd": [round(float(v), 4) for v in wp],
        "goal_frd": [round(float(v), 4) for v in goal],
        "from_frd": [round(float(v), 4) for v in here],
      }
      last = self._post_arm(name, args, sol.joints, min(left, 10.0), tol)
      trace = getattr(self, "manipulation_trace", None)
      if trace is not None:
        trace(name, args, last)
      if last.reason == "fault":
        return last, dist
      if final and fine:
        return self._fine(name, args, goal_fn, wp, wrist_roll, timeout_end, last)
      if final:
        break
    # At the last waypoint, or out of waypoints (LINE_MAX_WAYPOINTS): how far from the goal now.
    here, _ = self._grasp_center()
    return last, float(np.linalg.norm(np.asarray(goal_fn(), np.float64) - here))

  def _fine(self, name, args, goal_fn, cmd, wrist_roll, timeout_end, last):
    """The end of a straight line: lets the arm settle on the last waypoint `cmd` (body FRD), then
    up to FINE_STEPS corrections aim past the goal by the servos' steady error (cmd minus where the
    grasp centre settled). Returns (Result, final error m)."""
    cmd = np.asarray(cmd, np.float64)
    err = float("nan")
    for k in range(FINE_STEPS + 1):
      if last.ok and timeout_end - self._now() > ARM_SETTLE:
        self._run(name + "/settle", {}, {}, st.WAIT, ARM_SETTLE)
      here, _ = self._grasp_center()
      goal = np.asarray(goal_fn(), np.float64)
      err = float(np.linalg.norm(goal - here))
      if k == FINE_STEPS or err <= FINE_TOLERANCE or not last.ok:
        break
      cmd = goal + (cmd - here)
      sol = self._ik(cmd, None, wrist_roll)
      left = timeout_end - self._now()
      if not sol.reachable or left <= 0.05:
        break
      last = self._post_arm(name + "/fine", args, sol.joints, min(left, 5.0), ARM_TOLERANCE)
    return last, err

  # -- gripper -------------------------------------------------------------------------------------
  def open_gripper(self, width: float | None = None, timeout: float = 5.0):
    """Opens the Hand-E gripper to `width` m between the finger pads (default None: fully open,
    0.05 m; allowed 0.005..0.05 m). Done when the opening is within 2 mm, or the fingers stop.
    Releases whatever is held. Result data["gripper"]: opening_m, holding, object, pad_force_n."""
    stroke = 2.0 * self._mk().grip.stroke
    w = stroke if width is None else width
    _finite_args("open_gripper", width=w, timeout=timeout)
    if not 0.005 <= w <= stroke + 1e-9:
      raise _error(f"open_gripper: width must be within 0.005..{stroke:.3f} m, got {w}")
    if not 0 < timeout <= 30.0:
      raise _error("open_gripper: timeout must be within 0..30 s")
    sp = {"gripper_opening": float(w), "grip_force": float(self.limits.max_grip_force)}
    r = self._run(
      "open_gripper", {"width": width}, sp, st.GRIPPER, timeout, pos_tol=GRIPPER_TOLERANCE
    )
    g = self._gripper()
    data = {**r.data, "gripper": g}
    ok = r.ok and abs(g["opening_m"] - w) <= 0.003
    reason = "ok" if ok else (r.reason if not r.ok else f"stopped at {g['opening_m']:.3f} m")
    return _result(ok, reason, {**r.errors}, r.elapsed_s, data)

  def close_gripper(self, force: float | None = None, timeout: float = 5.0):
    """Closes the gripper with a squeeze of `force` N per finger (default: the limit,
    MotionLimits.max_grip_force = 65 N; allowed 1..max_grip_force). Done when the fingers stop (on
    an object or fully shut), then waits 0.3 s for the squeeze to settle. ok is True only when an
    object is held (both pads press the same object); reason says "closed on nothing" otherwise.
    Result data["gripper"]: opening_m, holding, object, pad_force_n."""
    lim = float(self.limits.max_grip_force)
    f = lim if force is None else force
    _finite_args("close_gripper", force=f, timeout=timeout)
    if not 1.0 <= f <= lim:
      raise _error(f"close_gripper: force must be within 1..{lim:g} N per finger, got {f}")
    if not 0 < timeout <= 30.0:
      raise _error("close_gripper: timeout must be within 0..30 s")
    t0 = self._now()
    sp = {"gripper_opening": 0.0, "grip_force": float(f)}
    r = self._run(
      "close_gripper", {"force": force}, sp, st.GRIPPER, timeout, pos_tol=GRIPPER_TOLERANCE
    )
    if r.reason != "fault":
      self._run("close_gripper/settle", {}, {}, st.WAIT, SQUEEZE_SETTLE)
    g = self._gripper()
    data = {**r.data, "gripper": g}
    if g["holding"]:
      reason = "ok"
    elif r.reason == "fault":
      reason = "fault"
    else:
      reason = "closed on nothing: no object between the pads"
    return _result(g["holding"], reason, r.errors, self._now() - t0, data)

  def gripper_state(self) -> dict[str, Any]:
    """The gripper now: opening_m (between the pads), holding (an object is squeezed by both
    pads), object (its name, or None), pad_force_n (contact force on the left/right pad, N),
    grasp_center_frd (the grasp centre in the vehicle body frame FRD, m, from the arm's joints:
    a base for move_end_effector(frame="body") offsets when the cameras cannot see the target),
    approach_frd (the unit direction the open fingers point along, body FRD: forward for a side
    grasp, down for one from above; "deeper into the target" is along it). Takes no sim time."""
    d = self._data()  # one snapshot for both
    p, a = self._grasp_center(d)  # a: the grasp site's z axis, a unit vector
    return {
      **self._gripper(d),
      "grasp_center_frd": [round(float(v), 4) for v in p],
      "approach_frd": [round(float(v), 4) for v in a],
    }

  # -- arm -----------------------------------------------------------------------------------------
  def move_arm(
    self,
    e: float | None = None,
    d: float | None = None,
    c: float | None = None,
    b: float | None = None,
    timeout: float = 15.0,
    tolerance: float = ARM_TOLERANCE,
  ):
    """Moves the Alpha 5 joints to the given angles in radians (None keeps a joint's current
    set-point): e = base yaw (0..6.3, pi faces forward), d = shoulder (0..3.8), c = elbow
    (0..3.5), b = wrist roll (0..6.2; turns the gripper about its approach axis). The servos move at
    most 0.5 rad/s. Done when every joint is within `tolerance` rad (0.005..0.3). Refused (ok False)
    if the grasp centre would end inside the hull. Task scenes start with the arm stowed below the
    front camera's view (e, d, c, b = pi, 0.3, 1.8, 2.094; grasp centre (0.55, 0, 0.20) m);
    align_with_target brings it to the grasp pose itself. Result data: arm_q (rad),
    grasp_center_frd (m, vehicle body FRD), gripper."""
    k = self._mk()
    q = self._arm_setpoint().copy()
    lo, hi = np.asarray(k.arm.lower), np.asarray(k.arm.upper)
    for i, (nm, v) in enumerate(zip("edcb", (e, d, c, b), strict=True)):
      if v is None:
        continue
      _finite_args("move_arm", **{nm: v})
      if not lo[i] - 1e-9 <= v <= hi[i] + 1e-9:
        raise _error(
          f"move_arm: joint {nm.upper()} = {v:.3f} rad is outside its range "
          f"{lo[i]:.2f}..{hi[i]:.2f}"
        )
      q[i] = float(v)
    _finite_args("move_arm", timeout=timeout, tolerance=tolerance)
    if not 0.005 <= tolerance <= 0.3:
      raise _error("move_arm: tolerance must be within 0.005..0.3 rad")
    if not 0 < timeout <= 60.0:
      raise _error("move_arm: timeout must be within 0..60 s")
    p, _ = self._grasp_center(q=q)
    if bool(np.all(np.abs(p) < np.asarray(k.arm.hull_half))):
      return _result(
        False,
        f"refused: the grasp centre {np.round(p, 3).tolist()} m would be inside the hull",
        {},
        0.0,
        {**self._data_base(), "gripper": self._gripper()},
      )
    args = {"e": e, "d": d, "c": c, "b": b}
    r = self._post_arm("move_arm", args, q, timeout, tolerance)
    p, _ = self._grasp_center()
    data = {
      **r.data,
      "arm_q": [round(float(v), 4) for v in np.asarray(self._b.state(self._env)["arm_q"])],
      "grasp_center_frd": [round(float(v), 4) for v in p],
      "gripper": self._gripper(),
    }
    return _result(r.ok, r.reason, r.errors, r.elapsed_s, data)

  def move_end_effector(
    self,
    x: float,
    y: float,
    z: float,
    frame: str = "body",
    approach: str | None = None,
    timeout: float = 20.0,
  ):
    """Moves the gripper's grasp centre (the point midway between the finger pads) to (x, y, z)
    metres along a straight line, with the vehicle holding station.

    frame="body": the vehicle body frame FRD (x forward, y right, z down from the vehicle's CO),
    e.g. (0.60, 0.0, 0.08) is the arm's home pose in front of the hull. frame="world": world NED,
    converted with the vehicle pose at the call (the arm does not follow later vehicle drift).
    approach: None, "forward" or "down" picks the arm's elbow branch whose approach axis is closest
    to that direction (the position fixes the rest: the Alpha 5 has no wrist pitch); the arm then
    swings onto that branch in joint space first (not a straight line). Reach: about
    0.47 m from the arm's base (0.17 m ahead of CO, 0.11 m below it), outside the hull. Unreachable
    targets are refused (ok False) with the reason and the closest approach, before moving. Result
    errors["grasp_center_m"]: final distance to the goal; data: arm_q, grasp_center_frd, gripper.
    """
    _finite_args("move_end_effector", x=x, y=y, z=z, timeout=timeout)
    if frame not in ("body", "world"):
      raise _error(f"move_end_effector: frame must be 'body' or 'world', got {frame!r}")
    if approach not in (None, "forward", "down"):
      raise _error(
        f"move_end_effector: approach must be None, 'forward' or 'down', got {approach!r}"
      )
    if not 0 < timeout <= 60.0:
      raise _error("move_end_effector: timeout must be within 0..60 s")
    goal = np.array([x, y, z], np.float64)
    if frame == "world":
      pos, rot = self._vehicle_pose()
      goal = rot.T @ (goal - pos)
    app = {None: None, "forward": SIDE_APPROACH_FRD, "down": TOP_APPROACH_FRD}[approach]
    sol = self._ik(goal, app)
    base = {**self._data_base(), "goal_frd": [round(float(v), 4) for v in goal]}
    if not sol.reachable:
      return _result(
        False,
        f"unreachable: {sol.reason}",
        {"grasp_center_m": sol.residual},
        0.0,
        {**base, "gripper": self._gripper()},
      )
    t0 = self._now()
    end = t0 + self._timeout(timeout)
    if app is not None:
      # The branch nearest the approach direction: a joint move onto it (not a straight line).
      r = self._post_arm("move_end_effector/branch", {}, sol.joints, end - t0, ARM_TOLERANCE)
    r, err = self._line("move_end_effector", lambda: goal, app, end)
    p, _ = self._grasp_center()
    data = {
      **base,
      "arm_q": [round(float(v), 4) for v in np.asarray(self._b.state(self._env)["arm_q"])],
      "grasp_center_frd": [round(float(v), 4) for v in p],
      "gripper": self._gripper(),
    }
    ok = r.ok and err <= ALIGN_TOLERANCE
    reason = "ok" if ok else (r.reason if not r.ok else f"ended {err * 1000:.0f} mm from the goal")
    return _result(ok, reason, {**r.errors, "grasp_center_m": err}, self._now() - t0, data)

  # -- grasping ------------------------------------------------------------------------------------
  def align_with_target(
    self, name: str = "target", height: float = 0.0, timeout: float = 90.0, depth: float = 0.0
  ):
    """Puts the open gripper around the target named `name` (default "target"), ready for
    close_gripper: the vehicle moves next to the target and the arm brings the grasp centre to the
    target's estimated centre raised by `height` m (world up; 0..0.3; e.g. 0.1 hovers the gripper
    above/beside it) and moved `depth` m further along the fingers' approach (-0.05..0.08; forward
    from the side, down from above: "deeper into the target"; the vehicle's pose takes it, so the
    arm's reach does not limit it). Opens the gripper first. A standing target (axis near
    vertical) is taken from the side with the arm in front of the hull; a lying one from above with
    the arm hanging down in front, the vehicle turned along the target's axis. The gripper stops
    short of it (side: 0.08 m behind it and 3 cm higher, keeping the gripper's body off the floor,
    then the arm moves in along a straight line, re-reading the estimate at each 2 cm step; top:
    0.16 m above it, where the wrist camera sees it, moves over where it is now, then the vehicle
    descends at 5 cm/s and makes the last correction; a vehicle lower than that point rises to its
    depth first, so the arm does not hang into the floor).
    Uses the estimate source only (perception; ground truth only with the privileged source); a
    target not visible at the start is looked for, holding station, for up to 1 s before it fails
    ("target not visible").
    The grasp centre (the pads' middle) ends on the target's centre (from the side 1 cm above it),
    moved by `depth`.
    ok when it ends within 1 cm of that goal. Result errors: grasp_center_m; data: mode ("side" |
    "top"), target_position (NED m), estimate_age_s (sim seconds since the estimate the goal
    followed was taken), gripper."""
    _finite_args("align_with_target", height=height, timeout=timeout, depth=depth)
    if not 0.0 <= height <= 0.3:
      raise _error("align_with_target: height must be within 0..0.3 m")
    if not -0.05 <= depth <= 0.08:
      raise _error("align_with_target: depth must be within -0.05..0.08 m")
    if not 0 < timeout <= 300.0:
      raise _error("align_with_target: timeout must be within 0..300 s")
    t0 = self._now()
    end = t0 + self._timeout(timeout)
    est = self._estimate(name)
    base = self._data_base()
    look_end = min(end, t0 + ALIGN_REACQUIRE_S)
    while not (est.visible and est.position is not None):
      if self._now() + 1e-6 >= look_end:
        return _result(
          False, "target not visible", {}, self._now() - t0, {**base, "gripper": self._gripper()}
        )
      self._run("align_with_target/look", {}, {}, st.WAIT, REACQUIRE_STEP_S)
      est = self._estimate(name)
    t_est = self._now()
    p = np.asarray(est.position, np.float64)
    axis = np.array([0.0, 0.0, 1.0]) if est.axis is None else np.asarray(est.axis, np.float64)
    axis = axis / max(np.linalg.norm(axis), 1e-9)
    standing = abs(axis[2]) >= STANDING_COS
    vpos, vrot = self._vehicle_pose()
    cur = math.atan2(vrot[1, 0], vrot[0, 0])  # the current heading
    if standing:
      mode, grasp_frd, app = "side", np.asarray(SIDE_GRASP_FRD), SIDE_APPROACH_FRD
      d = p[:2] - vpos[:2]
      yaw = math.atan2(d[1], d[0]) if np.hypot(*d) > 0.05 else cur
    else:
      mode, grasp_frd, app = "top", np.asarray(TOP_GRASP_FRD), TOP_APPROACH_FRD
      # Head along the target's axis (of its two directions, the one nearer the current heading):
      # the pads' width then lies along the axis and the fingers close across it.
      ax_yaw = math.atan2(axis[1], axis[0])
      yaw = min((ax_yaw, ax_yaw + math.pi), key=lambda a: abs(frames.wrap_rad(a - cur)))
      yaw = frames.wrap_rad(yaw)
    # The goal's height above the estimated centre (world up): a side grasp keeps the gripper's
    # body off the floor (SIDE_GRASP_RISE).
    rise = height + (SIDE_GRASP_RISE if mode == "side" else 0.0)
    rz = np.array(
      [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    )
    # The goal's offset from the estimated centre (world): up by rise, `depth` along the approach.
    offset = np.array([0.0, 0.0, -rise]) + depth * (rz @ np.asarray(app, np.float64))
    goal_w = p + offset
    # Pre-grasp offset in the body frame: behind the target along the approach (side: the arm
    # moves in), or above it (top: the arm hangs straight down only when fully extended, so the
    # vehicle stops higher and descends).
    pre_frd = -PREGRASP * np.asarray(app, np.float64)
    if mode == "side":
      pre_frd = pre_frd + np.array([0.0, 0.0, -SIDE_PREGRASP_RISE])
    veh_goal = goal_w - rz @ grasp_frd
    arm_pre = grasp_frd + pre_frd
    if mode == "top":
      veh_goal = veh_goal + np.array([0.0, 0.0, -TOP_PREGRASP])
      arm_pre = grasp_frd
    data = {**base, "mode": mode, "target_position": [round(float(v), 4) for v in p]}

    r = self.open_gripper()
    if not r.ok:
      return _result(
        False,
        f"could not open the gripper: {r.reason}",
        {},
        self._now() - t0,
        {**data, "gripper": self._gripper()},
      )
    # Arm to the grasp pose's pre-grasp point first (the vehicle has not moved yet: a body-frame
    # goal), then the vehicle. The elbow branch is the one that takes the target with the wanted
    # approach; the pre-grasp point is solved on that branch (least motion from the grasp joints).
    # Picking the branch at the pre-grasp point instead chose the arm flipped over the top (E + pi)
    # there, whose approach is nearer horizontal, and the move in then swung it back (7-10 s, often
    # "pre-grasp: timeout"; measured in pick_red_shallow trial 0 and on pipe1).
    sol = self._ik(grasp_frd, app)
    if sol.reachable and mode == "side":
      sol = self._ik_from(arm_pre, sol.joints)
    if not sol.reachable:
      return _result(
        False,
        f"unreachable: {sol.reason}",
        {},
        self._now() - t0,
        {**data, "gripper": self._gripper()},
      )
    if mode == "top" and vpos[2] > veh_goal[2] + RISE_FIRST_M:
      # Lower than the pre-grasp pose (e.g. after an approach that went down to keep a lying target
      # in the front camera's view): rise there first, since the arm hanging down would reach the
      # floor (pick_pipe0_shallow trial 0: the arm's move timed out 0.41 m above the floor, then
      # the vehicle's, 100 s).
      up = np.array([vpos[0], vpos[1], veh_goal[2]])
      self._post_vehicle(
        "align_with_target/rise",
        {"goal": up.tolist()},
        up,
        cur,
        max(0.1, min(20.0, end - self._now())),
      )
    r = self._post_arm(
      "align_with_target/arm", {}, sol.joints, max(0.1, min(20.0, end - self._now())), ARM_TOLERANCE
    )
    if r.reason in ("fault", "timeout") and self._now() >= end:
      return _result(
        False, r.reason, r.errors, self._now() - t0, {**data, "gripper": self._gripper()}
      )
    r = self._post_vehicle(
      "align_with_target/vehicle",
      {"goal": veh_goal.tolist()},
      veh_goal,
      yaw,
      max(0.1, end - self._now()),
    )
    if not r.ok:
      return _result(
        False,
        f"vehicle: {r.reason}",
        r.errors,
        self._now() - t0,
        {**data, "gripper": self._gripper()},
      )

    # The goal follows the estimate, but only a fitted one (with an axis: near-field geometry, or
    # the privileged pose). Close in, the wrist camera is inside its minimum range and the arm
    # hides the target from the front camera, so what remains is a coarse front position, biased
    # by the fingers around the target (6 cm in pick_red_shallow 0): it keeps the last fit. A
    # source that never fits (the VLM-only ablation: no axis) is followed as it is.
    last = {"p": p, "fit": est.axis is not None, "t": t_est}

    def target_now() -> np.ndarray:
      e = self._estimate(name)
      if e.visible and e.position is not None and (e.axis is not None or not last["fit"]):
        last["p"] = np.asarray(e.position, np.float64)
        last["fit"] = last["fit"] or e.axis is not None
        last["t"] = self._now()
      return last["p"]

    def goal_body() -> np.ndarray:
      q = target_now()
      vp, vr = self._vehicle_pose()
      return vr.T @ (q + offset - vp)

    def pre_body() -> np.ndarray:
      return goal_body() + pre_frd

    if mode == "top":
      # Above it, where the wrist camera sees it (TOP_PREGRASP): re-read the estimate and move over
      # where it is now (a lying target may have rolled since the first fit).
      q = target_now()
      if np.hypot(*(q[:2] - p[:2])) > ALIGN_TOLERANCE:
        over = q + offset + np.array([0.0, 0.0, -TOP_PREGRASP]) - rz @ grasp_frd
        # (Should it time out, the descent below still aims at the estimate read then.)
        self._post_vehicle(
          "align_with_target/over", {"goal": over.tolist()}, over, yaw, max(0.1, end - self._now())
        )
      # Descend onto the target: the vehicle pose that puts the (measured) grasp centre there.
      gc, _ = self._grasp_center()
      q = target_now()
      _, vr = self._vehicle_pose()
      low = q + offset - vr @ gc
      r = self._post_vehicle(
        "align_with_target/descend",
        {"goal": low.tolist()},
        low,
        yaw,
        max(0.1, end - self._now()),
        tol=0.01,
        speed=0.05,
      )
    else:
      # The approach below re-aims from wherever this ends: no settling here.
      r, _ = self._line("align_with_target/pregrasp", pre_body, app, end, fine=False)
    if not r.ok:
      return _result(
        False,
        f"pre-grasp: {r.reason}",
        r.errors,
        self._now() - t0,
        {**data, "gripper": self._gripper()},
      )
    if mode == "top":
      # The hanging arm is near the edge of its reach: correct with the vehicle, not the arm.
      err = float("nan")
      for _ in range(2):
        gc, _ = self._grasp_center()
        miss = goal_body() - gc
        err = float(np.linalg.norm(miss))
        if err <= 0.003:
          break
        vp, vr = self._vehicle_pose()
        fix = vp + vr @ miss
        r = self._post_vehicle(
          "align_with_target/correct",
          {"goal": fix.tolist()},
          fix,
          yaw,
          max(0.1, end - self._now()),
          tol=0.004,
          speed=0.05,
        )
        gc, _ = self._grasp_center()
        err = float(np.linalg.norm(goal_body() - gc))
    else:
      r, err = self._line("align_with_target/approach", goal_body, app, end)
    ok = r.ok and err <= ALIGN_TOLERANCE
    reason = "ok" if ok else (r.reason if not r.ok else f"ended {err * 1000:.0f} mm from the goal")
    # How old the estimate the goal followed is (s of sim time): the target may have moved since.
    data["estimate_age_s"] = round(self._now() - last["t"], 2)
    return _result(
      ok,
      reason,
      {**r.errors, "grasp_center_m": err},
      self._now() - t0,
      {**data, "gripper": self._gripper()},
    )

  def lift(self, height: float = 0.1, timeout: float = 30.0):
    """Raises whatever the gripper holds by `height` m (0.01..1.0) by moving the vehicle up at
    0.05 m/s, the arm keeping its pose (its set-point is then raised until the joints sit on that
    pose again under the object's weight), then holds station there. Refused (RobotAPIError) if
    the vehicle would rise above the depth limit. ok when the vehicle rose by `height` (within
    3 cm) and the object is still held. Result errors: position_m; data: lift_m (vehicle rise),
    arm_sag_rad (the load's joint sag before the correction), gripper."""
    _finite_args("lift", height=height, timeout=timeout)
    if not 0.01 <= height <= 1.0:
      raise _error("lift: height must be within 0.01..1.0 m")
    if not 0 < timeout <= 120.0:
      raise _error("lift: timeout must be within 0..120 s")
    t0 = self._now()
    pos, rot = self._vehicle_pose()
    goal = pos + np.array([0.0, 0.0, -height])
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    r = self._post_vehicle("lift", {"height": height}, goal, yaw, timeout, speed=LIFT_SPEED)
    sag = 0.0
    if r.ok and self._gripper()["holding"]:
      sag = self._hold_arm_under_load(t0 + self._timeout(timeout))
    now, _ = self._vehicle_pose()
    g = self._gripper()
    risen = float(pos[2] - now[2])
    ok = r.ok and g["holding"]
    reason = "ok" if ok else (r.reason if not r.ok else "the object is no longer held")
    data = {**r.data, "lift_m": round(risen, 4), "arm_sag_rad": round(sag, 4), "gripper": g}
    return _result(ok, reason, r.errors, self._now() - t0, data)

  def _hold_arm_under_load(self, end: float) -> float:
    """Cancels the arm's sag under a held object: the servos (kp 30 N m/rad) compensate the arm's
    own static load only (control.arm.hold_ctrl), so a payload's weight pulls each joint off its
    set-point by torque / kp (a 7.9 N pipe held 0.45 m out: 0.11 rad on D, 6.7 cm at the pads).
    The set-point is raised by the measured error until the joints sit on the commanded pose
    (SAG_STEPS corrections, each settled SAG_SETTLE s; the raised set-point stays while the object
    is held). Returns the sag before the correction (rad, the largest joint error)."""
    k = self._mk()
    lo, hi = np.asarray(k.arm.lower), np.asarray(k.arm.upper)
    want = self._arm_setpoint()
    q0 = self._arm_q()
    sag = float(np.max(np.abs(want - q0)))
    cmd = want.copy()
    for _ in range(SAG_STEPS):
      q = self._arm_q()
      err = want - q
      if float(np.max(np.abs(err))) <= SAG_TOLERANCE or end - self._now() <= SAG_SETTLE:
        break
      cmd = np.clip(cmd + np.clip(err, -SAG_MAX_STEP, SAG_MAX_STEP), lo, hi)
      self._run("lift/arm_load", {}, {"arm_q": [float(v) for v in cmd]}, st.WAIT, SAG_SETTLE)
    return sag

  def place(
    self,
    x: float,
    y: float,
    z: float,
    release: bool = True,
    timeout: float = 120.0,
  ):
    """Puts the held object down at world position (x, y, z) NED metres (e.g. a landmark's position
    from observe(); z is where the grasp centre goes, so give the resting height of the object's
    centre): the vehicle carries it to 0.15 m above that point, lowers it there, opens the gripper
    (release=True) and backs off 0.15 m upwards. The arm keeps its pose; the vehicle keeps its
    heading. ok when every stage succeeded. Result errors: position_m of the lowering; data:
    released, gripper."""
    _finite_args("place", x=x, y=y, z=z, timeout=timeout)
    if not isinstance(release, bool):
      raise _error("place: release must be True or False")
    if not 0 < timeout <= 300.0:
      raise _error("place: timeout must be within 0..300 s")
    t0 = self._now()
    end = t0 + self._timeout(timeout)
    _, rot = self._vehicle_pose()
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    g_frd, _ = self._grasp_center()
    rz = np.array(
      [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    )
    goal = np.array([x, y, z], np.float64)
    # The vehicle pose whose grasp centre is at `goal` (level vehicle at this heading).
    veh = goal - rz @ g_frd
    above = veh + np.array([0.0, 0.0, -PLACE_CLEARANCE])
    self._check_position(*[float(v) for v in above])
    self._check_position(*[float(v) for v in veh])
    base = self._data_base()
    for stage, target in (("carry", above), ("lower", veh)):
      r = self._post_vehicle(
        f"place/{stage}",
        {"goal": target.tolist()},
        target,
        yaw,
        max(0.1, end - self._now()),
        speed=VEHICLE_SPEED if stage == "carry" else LIFT_SPEED,
      )
      if not r.ok:
        return _result(
          False,
          f"{stage}: {r.reason}",
          r.errors,
          self._now() - t0,
          {**base, "released": False, "gripper": self._gripper()},
        )
    errors = dict(r.errors)
    if not release:
      return _result(
        True,
        "ok",
        errors,
        self._now() - t0,
        {**base, "released": False, "gripper": self._gripper()},
      )
    r = self.open_gripper()
    if not r.ok:
      return _result(
        False,
        f"release: {r.reason}",
        errors,
        self._now() - t0,
        {**base, "released": False, "gripper": self._gripper()},
      )
    r = self._post_vehicle("place/back_off", {}, above, yaw, max(0.1, end - self._now()))
    ok = r.ok
    return _result(
      ok,
      "ok" if ok else f"back off: {r.reason}",
      errors,
      self._now() - t0,
      {**base, "released": True, "gripper": self._gripper()},
    )
