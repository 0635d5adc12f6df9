"""A test double of the RobotAPI surface and of a trial context, for fast agent-loop tests.

`FakeRobot` is a tiny kinematic world (no physics, no JAX): a vehicle that moves instantly (each
motion costs sim time at its speed), one target on the floor, a gripper, two cameras. Its public
methods have the names, signatures and `Result` return values of the real robot API's primitives
(robot/api.py, robot/manipulation.py), with docstrings, so the agent generates its API reference
from this class exactly as it does from the real one. Knobs make outcomes deterministic:
  grasp_needs_lower: a grasp holds only if the grasp centre went at least this far deeper than the
    target estimate (align_with_target's depth, or a world-frame move_end_effector after it) (a
    stand-in for "closed on nothing until the grasp goes deeper"),
  lose_target_after: the target becomes invisible after this many primitive calls,
  camera_fault_at: the front camera reports "fault" from this sim time on.
`FakeContext` is the trial context the loop needs (instruction, observe, clock, pause/resume).
The observation follows CONTRACTS.md's structured observation (source "privileged": a double).
"""

from __future__ import annotations

import math
from typing import Any

from aquacap_mjx.robot.api import BudgetExceeded, Result, RobotAPIError


class FakeRobot:
  """Kinematic stand-in for RobotAPI (see the module docstring)."""

  def __init__(
    self,
    *,
    target_ne: tuple[float, float] = (6.0, 0.0),
    target_depth: float = 5.0,
    start_depth: float = 3.0,
    target_visible_range: float = 20.0,
    grasp_needs_lower: float = 0.0,
    lose_target_after: int | None = None,
    camera_fault_at: float | None = None,
    landmarks: dict[str, tuple[float, float, float]] | None = None,
  ) -> None:
    self.pos = [0.0, 0.0, start_depth]
    self.yaw = 0.0
    self.t = 0.0
    self.target_pos = [target_ne[0], target_ne[1], target_depth]
    self.visible_range = target_visible_range
    self.grasp_needs_lower = grasp_needs_lower
    self.lose_target_after = lose_target_after
    self.camera_fault_at = camera_fault_at
    self.landmarks = dict(landmarks or {})
    self.opening = 0.0
    self.holding = False
    self.lifted = False
    self.aligned = False
    self.lowered = 0.0
    self.budget_end: float | None = None
    self.calls: list[tuple[str, dict[str, Any]]] = []
    self.paused = 0

  # --- loop controls (not part of a program's API) --------------------------------------------
  def set_budget(self, seconds: float | None) -> None:
    """Sets the action's sim-time budget (None: unlimited)."""
    self.budget_end = None if seconds is None else self.t + float(seconds)

  def _spend(self, seconds: float) -> float:
    if self.budget_end is not None:
      left = self.budget_end - self.t
      if left <= 1e-9:
        raise BudgetExceeded("the action's time budget is spent")
      seconds = min(seconds, left)
    self.t += seconds
    return seconds

  def _log(self, name: str, **args: Any) -> None:
    self.calls.append((name, args))

  def _visible(self) -> bool:
    if self.lose_target_after is not None and len(self.calls) >= self.lose_target_after:
      return False
    return math.dist(self.pos, self.target_pos) <= self.visible_range

  def observation(self) -> dict[str, Any]:
    vis = self._visible()
    rng = math.dist(self.pos, self.target_pos)
    d = [self.target_pos[i] - self.pos[i] for i in range(3)]
    bearing = math.degrees(math.atan2(d[1], d[0])) - self.yaw
    near = rng <= 1.0
    fault = self.camera_fault_at is not None and self.t >= self.camera_fault_at
    return {
      "time_s": round(self.t, 3),
      "vehicle": {
        "position": [round(a, 3) for a in self.pos],
        "yaw_deg": round(self.yaw, 2),
        "depth_m": round(self.pos[2], 3),
        "velocity": [0.0, 0.0, 0.0],
      },
      "gripper": {"opening_m": round(self.opening, 4), "holding": self.holding},
      "camera": {"front": "fault" if fault else "ok", "wrist": "ok"},
      "target": {
        "name": "target",
        "class": "object",
        "colour": "red",
        "visible": vis,
        "confidence": 0.9 if vis else 0.0,
        "range_m": round(rng, 3) if vis else None,
        "bearing_deg": round((bearing + 180) % 360 - 180, 2) if vis else None,
        "position": [round(a, 3) for a in self.target_pos] if vis else None,
        "axis": [1.0, 0.0, 0.0] if vis else None,  # lying: grasped from above
        "quality": {
          "accepted": bool(vis and near),
          "reason": "ok" if vis and near else "far",
          "fitness": 0.9,
          "rmse_m": 0.004,
          "points": 500 if near else 0,
        },
        "source": "privileged",
      },
      "landmarks": {
        k: {
          "visible": True,
          "range_m": round(math.dist(self.pos, p), 3),
          "bearing_deg": 0.0,
          "position": list(p),
        }
        for k, p in self.landmarks.items()
      },
    }

  # --- primitives -------------------------------------------------------------------------------
  def observe(self) -> dict[str, Any]:
    """Returns the robot state (position NED m, yaw_deg, time). Takes no sim time."""
    return {"position": list(self.pos), "yaw_deg": self.yaw, "time": self.t}

  def target(self, name: str = "target") -> dict[str, Any]:
    """The current estimate of a target: visible, position (NED m), confidence."""
    vis = self._visible()
    return {"visible": vis, "position": list(self.target_pos) if vis else None, "confidence": 0.9}

  def move_to(
    self,
    x: float,
    y: float,
    z: float,
    yaw_deg: float | None = None,
    speed: float = 0.3,
    timeout: float = 60.0,
    tolerance: float = 0.05,
  ) -> Result:
    """Moves the vehicle to (x, y, z) NED metres at up to `speed` m/s."""
    self._log("move_to", x=x, y=y, z=z)
    for v in (x, y, z, speed, timeout):
      if not isinstance(v, int | float) or not math.isfinite(v):
        raise RobotAPIError("move_to arguments must be finite numbers")
    dist = math.dist(self.pos, [x, y, z])
    need = dist / max(min(speed, 0.5), 1e-3)
    spent = self._spend(min(need, timeout))
    frac = min(1.0, spent / need) if need > 0 else 1.0
    self.pos = [self.pos[i] + frac * ([x, y, z][i] - self.pos[i]) for i in range(3)]
    if yaw_deg is not None:
      self.yaw = float(yaw_deg)
    ok = frac >= 1.0
    return Result(ok, "ok" if ok else "timeout", {"position": round(dist * (1 - frac), 3)}, spent)

  def move_relative(
    self, forward: float = 0.0, right: float = 0.0, down: float = 0.0, turn_deg: float = 0.0,
    speed: float = 0.3, timeout: float = 60.0,
  ) -> Result:  # fmt: skip
    """Moves by (forward, right, down) metres in the heading frame and turns by turn_deg."""
    y = math.radians(self.yaw)
    x = self.pos[0] + forward * math.cos(y) - right * math.sin(y)
    e = self.pos[1] + forward * math.sin(y) + right * math.cos(y)
    return self.move_to(x, e, self.pos[2] + down, self.yaw + turn_deg, speed, timeout)

  def hold_station(self, seconds: float) -> Result:
    """Keeps the current pose for `seconds` of sim time."""
    self._log("hold_station", seconds=seconds)
    if not 0 < seconds <= 120:
      raise RobotAPIError("seconds must be within 0..120")
    return Result(True, "ok", {}, self._spend(seconds))

  def search_for_target(self, name: str = "target", timeout: float = 60.0) -> Result:
    """Turns in place until the target is visible (or the timeout)."""
    self._log("search_for_target", name=name)
    spent = self._spend(min(10.0, timeout))
    vis = self._visible()
    return Result(vis, "ok" if vis else "not found", {}, spent)

  def approach_target(
    self, name: str = "target", standoff: float = 0.6, timeout: float = 90.0
  ) -> Result:
    """Moves to `standoff` metres from the target at its depth, facing it. Fails if not visible."""
    self._log("approach_target", standoff=standoff)
    if not self._visible():
      return Result(False, "target not visible", {}, 0.0)
    d = [self.target_pos[i] - self.pos[i] for i in range(2)]
    h = math.hypot(*d)
    k = max(0.0, h - standoff) / h if h > 0 else 0.0
    goal = [self.pos[0] + k * d[0], self.pos[1] + k * d[1], self.target_pos[2]]
    return self.move_to(*goal, yaw_deg=math.degrees(math.atan2(d[1], d[0])), timeout=timeout)

  def open_gripper(self, timeout: float = 10.0) -> Result:
    """Opens the gripper fully."""
    self._log("open_gripper")
    self.opening, self.holding = 0.05, False
    return Result(True, "ok", {}, self._spend(1.0))

  def close_gripper(self, force: float | None = None, timeout: float = 5.0) -> Result:
    """Closes the gripper with up to `force` N per finger; ok only when an object is held."""
    self._log("close_gripper", force=force)
    near = self._visible() and math.dist(self.pos, self.target_pos) <= 1.0
    deep = self.lowered >= self.grasp_needs_lower - 1e-9
    self.holding = bool(near and self.aligned and deep)
    self.opening = 0.03 if self.holding else 0.0
    return Result(self.holding, "ok" if self.holding else "closed on nothing", {}, self._spend(2.0))

  def align_with_target(
    self, name: str = "target", height: float = 0.0, timeout: float = 90.0, depth: float = 0.0
  ) -> Result:
    """Puts the open gripper around the target's estimated centre raised by `height` m and
    `depth` m deeper along the fingers' approach. data: target_position (NED m)."""
    self._log("align_with_target", height=height, depth=depth)
    if not self._visible():
      return Result(False, "target not visible", {}, 0.0)
    self.pos = [self.target_pos[0] - 0.5, self.target_pos[1], self.target_pos[2]]
    self.opening, self.holding, self.aligned = 0.05, False, True
    self.lowered = float(depth) - float(height)
    data = {"target_position": list(self.target_pos)}
    return Result(True, "ok", {}, self._spend(min(20.0, timeout)), data)

  def move_end_effector(
    self, x: float, y: float, z: float, frame: str = "body", approach: str | None = None,
    timeout: float = 20.0,
  ) -> Result:  # fmt: skip
    """Moves the grasp centre to (x, y, z) m (frame "world": NED) along a straight line."""
    self._log("move_end_effector", x=x, y=y, z=z, frame=frame)
    if frame == "world" and self.aligned:
      self.lowered = float(z) - self.target_pos[2]
    return Result(True, "ok", {}, self._spend(2.0))

  def lift(self, height: float = 0.2, timeout: float = 30.0) -> Result:
    """Raises the end effector by `height` m."""
    self._log("lift", height=height)
    self.lifted = self.holding
    return Result(self.holding, "ok" if self.holding else "nothing held", {}, self._spend(3.0))


class FakeContext:
  """The trial context over a FakeRobot: instruction, observation, sim clock, pause/resume."""

  def __init__(
    self,
    robot: FakeRobot,
    instruction: str = "Pick up the red object",
    *,
    task_id: str = "fake_pick",
    time_limit_s: float = 600.0,
  ) -> None:
    self.robot, self.instruction, self.task_id = robot, instruction, task_id
    self.time_limit_s = time_limit_s
    self.pauses = 0

  def observe(self) -> dict[str, Any]:
    return self.robot.observation()

  def sim_time(self) -> float:
    return self.robot.t

  def pause(self) -> None:
    self.pauses += 1
    self.robot.paused += 1

  def resume(self) -> None:
    self.robot.paused -= 1
