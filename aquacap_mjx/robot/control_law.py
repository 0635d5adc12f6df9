"""The per-env control law the stepper runs: set-points -> controllers (control/) -> World action.

Owns the glue only: the vehicle tracks its set-point pose as a speed-limited waypoint (in tracking
mode the set-point moves at the set-point velocity, which is also fed forward), the arm holds its
set-point joints with the static-load offset, the gripper drives toward its set-point opening with
the set-point force limit. The control laws themselves live in aquacap_mjx/control.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jp
import numpy as np

from aquacap_mjx.control import arm as arm_ctl
from aquacap_mjx.control import gripper as grip_ctl
from aquacap_mjx.control import vehicle as veh_ctl
from aquacap_mjx.robot import stepper as st
from aquacap_mjx.sim import world as world_lib


def make_backend(
  w: world_lib.World,
  num_envs: int,
  *,
  tick_s: float = 0.1,
  seed: int = 0,
  initial_state: world_lib.WorldState | None = None,
  env_task: st.EnvTask | None = None,
  monitor: st.Monitor | None = None,
  ticks_per_call: int = 1,
  host_device: Any = "auto",
):
  """An MjxBatchBackend whose envs run the project's controllers (trial arguments and host_device:
  see MjxBatchBackend)."""
  cfg = veh_ctl.default_config()
  vp = veh_ctl.vehicle_params(w)
  has_arm = "alpha_e" in [w.mj_model.joint(i).name for i in range(w.mj_model.njnt)]
  arm = arm_ctl.arm_model(w.mj_model, w.scene.home_qpos, w.hydro) if has_arm else None
  grip = grip_ctl.gripper_model(w.mj_model) if has_arm else None
  home_ctrl = jp.asarray(w.scene.home_ctrl, jp.float32)
  dt = w.config.control_dt

  def control(sp: st.Setpoints, cs, ws: world_lib.WorldState):
    vs = w.vehicle_state_ned(ws.data)
    target = veh_ctl.VehicleTarget(
      pos_ned=sp.vehicle_goal(ws.data.time).astype(jp.float32),
      yaw=jp.asarray(sp.vehicle_yaw, jp.float32),
      mode=jp.full(4, veh_ctl.POSITION, jp.int32),
      vel=jp.concatenate([sp.vehicle_vel, jp.zeros(1)]).astype(jp.float32),
      speed_limit=jp.asarray(sp.speed_limit, jp.float32),
    )
    cs, _, info = veh_ctl.vehicle_control(cfg, vp, cs, vs, target, dt)
    ctrl = home_ctrl
    if arm is not None:
      ctrl = arm_ctl.hold_ctrl(w.mjx_model, arm, ws.data, ctrl, sp.arm_q)
      ctrl = grip_ctl.gripper_ctrl(grip, ws.data.qpos, ctrl, sp.gripper_opening, sp.grip_force)
    action = world_lib.Action(thrusters=info["thrusters"], wrench=jp.zeros(6), ctrl=ctrl)
    return action, cs

  def setpoints_init(ws: world_lib.WorldState) -> st.Setpoints:
    vs = w.vehicle_state_ned(ws.data)
    q = ws.data.qpos
    return st.Setpoints(
      vehicle_pos=vs[:3],
      vehicle_yaw=st.yaw_of(vs[3:7]),
      speed_limit=jp.array(0.3, jp.float32),
      arm_q=q[np.asarray(arm.qpos_adr)] if arm is not None else jp.zeros(0),
      gripper_opening=grip_ctl.opening(grip, q) if grip is not None else jp.array(0.0),
      grip_force=jp.array(grip.force_max if grip is not None else 0.0, jp.float32),
    )

  return st.MjxBatchBackend(
    w,
    num_envs,
    control,
    lambda ws: veh_ctl.init_state(),
    setpoints_init,
    tick_s=tick_s,
    seed=seed,
    initial_state=initial_state,
    env_task=env_task,
    host_device=host_device,
    monitor=monitor,
    ticks_per_call=ticks_per_call,
  )
