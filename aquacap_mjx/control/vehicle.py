"""Pose and velocity control of the BlueROV2 Heavy: a body FRD wrench, then T200 commands.

Owns the vehicle controller: its gains (`VehicleControlConfig`), its integrator state
(`VehicleControlState`), the target struct (`VehicleTarget`, with constructors for station keeping,
waypoints, depth hold, heading hold and velocity commands), the model terms it feeds forward
(`VehicleParams`, derived from the compiled scene: rigid + added inertia, damping, weight and
buoyancy of the whole robot) and the control law `vehicle_control`. It uses `sim.thrusters.allocate`
and must not touch the physics (sim/) or the motion limits the robot API puts on user commands
(robot/); the speed limits here are the controller's own last line.

Structure (per translational axis in NED, and for roll, pitch and yaw in Euler angles):
  position error -> speed-limited velocity setpoint (P) -> acceleration (P on velocity error + a
  conditional integral) -> wrench = M_rb+a @ acceleration + damping(setpoint) + C_A(nu) nu +
  restoring.
With vel_gain = 4 pos_gain the linear loop is critically damped (s^2 + 4 s + 4 for pos_gain = 1), so
a step approaches without overshoot; the integral only runs near the target, so it learns the
current without winding up in transit. The restoring feed-forward cancels the robot's net buoyancy
and its righting moments, so roll and pitch are held by feedback (required: above ~0.5 m/s surge the
Munk moment beats the 2 cm CoG righting arm).

Single-world pure functions in jax.numpy; callers jit and vmap. Frames: Fossen, world NED, body FRD
at CO.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jp
import mujoco
import numpy as np

from aquacap_mjx.sim import frames, hydro, thrusters
from aquacap_mjx.sim.world import Action, World

# Per-axis modes of VehicleTarget.mode, over [x, y, z, yaw].
FREE = 0  # no feedback on the axis (the restoring feed-forward still trims it)
VELOCITY = 1  # track VehicleTarget.vel on the axis
POSITION = 2  # go to / hold VehicleTarget.pos_ned (or .yaw), VehicleTarget.vel as feed-forward


@dataclasses.dataclass(frozen=True)
class VehicleControlConfig:
  """Gains and limits. Linear gains are accelerations per error (mass-normalised: the inertia in
  VehicleParams turns them into forces), so they hold with or without the arm."""

  pos_gain: float = 1.0  # 1/s: position error -> velocity setpoint
  vel_gain: float = 4.0  # 1/s: velocity error -> acceleration; 4 x pos_gain is critically damped
  pos_integral_gain: float = 1.5  # 1/s^3: position error -> bias acceleration rate
  vel_integral_gain: float = 0.5  # 1/s^2: velocity error (VELOCITY axes) -> bias acceleration rate
  integral_zone: float = 0.06  # m: integrate position error only this close (no windup in transit)
  integral_limit: float = 0.4  # m/s^2 of bias acceleration (about 7 N on the bare hull)
  tilt_gain: float = 4.0  # 1/s: roll/pitch error -> Euler rate setpoint
  yaw_gain: float = 2.0  # 1/s: yaw error -> yaw rate setpoint
  rate_gain: float = 12.0  # 1/s: angular rate error -> angular acceleration (T200 lag: PM ~40 deg)
  tilt_integral_gain: float = 20.0  # 1/s^3; roll/pitch targets never step, so no zone is needed
  yaw_integral_gain: float = 6.0  # 1/s^3
  # rad. Wider than the largest steady heading error the P loop leaves under the scenes' currents:
  # the current's moment across the arm depends on the heading, so each turn must learn its own
  # bias. At 3 deg the Sea's 0.49 m/s held turns 3.8-5.5 deg off, outside the zone, for good (the
  # API's 3 deg heading check then timed out). Within the loop's linear range (the rate setpoint
  # saturates at max_yaw_rate / yaw_gain = 15 deg), so a turn's approach winds up little.
  yaw_integral_zone: float = math.radians(10.0)
  att_integral_limit: float = 10.0  # rad/s^2 of bias angular acceleration (~3 N m on the bare hull)
  max_speed: float = 0.5  # m/s, translational speed setpoint cap
  max_yaw_rate: float = math.radians(30.0)  # rad/s
  max_tilt_rate: float = math.radians(30.0)  # rad/s, roll/pitch rate setpoint cap
  damping_feedforward: bool = True  # D(nu_d) nu_d from the hull's damping
  coriolis_feedforward: bool = True  # C_A(nu) nu: cancels the Munk moment


def default_config() -> VehicleControlConfig:
  return VehicleControlConfig()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VehicleControlState:
  """Integrators. lin_integral: (3,) bias acceleration, world NED, m/s^2 (a current's push lives
  in the world frame, so it survives yaw turns). att_integral: (3,) roll, pitch, yaw bias angular
  acceleration, rad/s^2."""

  lin_integral: jax.Array
  att_integral: jax.Array

  def replace(self, **changes) -> VehicleControlState:
    return dataclasses.replace(self, **changes)


def init_state() -> VehicleControlState:
  return VehicleControlState(lin_integral=jp.zeros(3), att_integral=jp.zeros(3))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VehicleTarget:
  """What the controller regulates.

  pos_ned: (3,) target CO position, world NED, m. yaw: () target heading, rad (NED: 0 = north,
  positive clockwise seen from above). mode: (4,) int32 per axis [x, y, z, yaw], FREE / VELOCITY /
  POSITION. vel: (4,) [vn, ve, vd m/s, yaw rate rad/s]: the setpoint on VELOCITY axes, a
  feed-forward on POSITION axes. speed_limit: () m/s, translational cap (the config's max_speed caps
  it too). Roll and pitch are always regulated to 0.
  """

  pos_ned: jax.Array
  yaw: jax.Array
  mode: jax.Array
  vel: jax.Array
  speed_limit: jax.Array

  def replace(self, **changes) -> VehicleTarget:
    return dataclasses.replace(self, **changes)


def _target(pos, yaw, mode, vel=(0.0, 0.0, 0.0, 0.0), speed_limit=math.inf) -> VehicleTarget:
  return VehicleTarget(
    pos_ned=jp.asarray(pos, jp.float32).reshape(3),
    yaw=jp.asarray(yaw, jp.float32).reshape(()),
    mode=jp.asarray(mode, jp.int32).reshape(4),
    vel=jp.asarray(vel, jp.float32).reshape(4),
    speed_limit=jp.asarray(speed_limit, jp.float32).reshape(()),
  )


def station_keeping(pos_ned, yaw) -> VehicleTarget:
  """Hold a pose: position (3,) NED and heading (rad)."""
  return _target(pos_ned, yaw, (POSITION,) * 4)


def waypoint(pos_ned, yaw, speed: float = 0.25) -> VehicleTarget:
  """Go to a position and heading at no more than `speed` m/s, then hold there."""
  return _target(pos_ned, yaw, (POSITION,) * 4, speed_limit=speed)


def depth_hold(depth: float, yaw=None) -> VehicleTarget:
  """Hold depth (NED z, m); with `yaw`, the heading too. Horizontal axes are left free."""
  mode = (FREE, FREE, POSITION, FREE if yaw is None else POSITION)
  return _target((0.0, 0.0, depth), 0.0 if yaw is None else yaw, mode)


def heading_hold(yaw) -> VehicleTarget:
  """Hold heading only; translation free."""
  return _target((0.0, 0.0, 0.0), yaw, (FREE, FREE, FREE, POSITION))


def velocity_command(vel_ned, yaw_rate: float = 0.0) -> VehicleTarget:
  """Track a world NED velocity (3,) and a yaw rate."""
  v = jp.concatenate(
    [jp.asarray(vel_ned, jp.float32).reshape(3), jp.asarray(yaw_rate, jp.float32).reshape(1)]
  )
  return _target((0.0, 0.0, 0.0), 0.0, (VELOCITY,) * 4, vel=v)


def hold_pose(vehicle_state_ned: jax.Array) -> VehicleTarget:
  """Station keeping where the vehicle is now (13,) state."""
  return station_keeping(vehicle_state_ned[:3], euler_from_quat(vehicle_state_ned[3:7])[2])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VehicleParams:
  """Model terms the controller feeds forward, all body FRD about CO.

  inertia: (6, 6) rigid-body + added inertia of the whole robot (arm joints locked), kg / kg m / kg
  m^2. added_mass: (6, 6) the hull's M_A (for C_A(nu) nu). linear_damping: (6,) and
  quadratic_damping: (6,) the hull's diagonal damping. weight, buoyancy: () N of the whole robot
  (vehicle + trim foam + arm). weight_moment, buoyancy_moment: (3,) N m, sum_i W_i r_g,i and sum_i
  B_i r_b,i from CO (the arm's share depends on its pose: `with_arm_pose` updates them). thrusters:
  the allocation model.
  """

  inertia: jax.Array
  added_mass: jax.Array
  linear_damping: jax.Array
  quadratic_damping: jax.Array
  weight: jax.Array
  buoyancy: jax.Array
  weight_moment: jax.Array
  buoyancy_moment: jax.Array
  thrusters: thrusters.ThrusterModel

  def replace(self, **changes) -> VehicleParams:
    return dataclasses.replace(self, **changes)


def _robot_bodies(world: World) -> tuple[np.ndarray, np.ndarray]:
  """(bodies of the vehicle's kinematic tree, their index in world.hydro or -1: not in water)."""
  m = world.mj_model
  vb = world.scene.vehicle_body
  if vb < 0:
    raise ValueError("the scene has no vehicle")
  ids = np.nonzero(m.body_rootid == m.body_rootid[vb])[0]
  hydro_ids = list(np.asarray(world.hydro.body_id))
  return ids, np.array([hydro_ids.index(b) if b in hydro_ids else -1 for b in ids])


def restoring_terms(world: World, d) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
  """Weight, buoyancy (N) and their first moments (3,) about CO, body FRD, of the whole robot.

  d: anything with xpos (nbody, 3), xmat (nbody, 3, 3) or (nbody, 9) and xipos after kinematics (MJX
  data inside jit, or a mujoco.MjData on the host). The arm's buoyancy counts: the joints are stiff
  servos, so every link's weight and buoyancy end up on the hull, and the robot's net is what the
  thrusters must hold (+2 N with the trim foam).
  """
  ids, hidx = _robot_bodies(world)
  m, w = world.mj_model, world.water
  xp = jp if isinstance(d.xpos, jax.Array) else np
  vb = world.scene.vehicle_body
  xmat = d.xmat.reshape(-1, 3, 3)
  rot, org = xmat[vb], d.xpos[vb]
  flu_to_frd = np.array([1.0, -1.0, -1.0])
  mass = m.body_mass[ids] * w.gravity
  r_g = ((d.xipos[ids] - org) @ rot) * flu_to_frd  # rows: R^T (x - x_v), then FLU -> FRD
  inw = hidx >= 0
  hb = hidx[inw]
  vol = np.asarray(world.hydro.volume)[hb].astype(np.float64)
  r_b_local = np.asarray(world.hydro.r_b)[hb].astype(np.float64)  # FLU, body-local
  bids = ids[inw]
  cob = d.xpos[bids] + xp.einsum("kij,kj->ki", xmat[bids], r_b_local)
  r_b = ((cob - org) @ rot) * flu_to_frd
  buoy = w.density * w.gravity * vol * float(world.hydro.enabled)  # no water, no buoyancy
  return (
    xp.sum(mass),
    xp.sum(buoy),
    xp.sum(mass[:, None] * r_g, axis=0),
    xp.sum(buoy[:, None] * r_b, axis=0),
  )


def with_arm_pose(world: World, vp: VehicleParams, d) -> VehicleParams:
  """vp with the weight and buoyancy moments of the arm's current pose (d: after kinematics)."""
  wgt, buoy, wm, bm = restoring_terms(world, d)
  return vp.replace(weight=wgt, buoyancy=buoy, weight_moment=wm, buoyancy_moment=bm)


def vehicle_params(world: World, qpos: np.ndarray | None = None) -> VehicleParams:
  """Feed-forward terms of a World's robot, on the host, at `qpos` (default: the scene's home pose).

  Inertia: MuJoCo's joint-space mass matrix of the free joint (the composite rigid body with the arm
  joints locked) at an identity vehicle pose, plus sum_i J_i^T M_A,i J_i over the robot's bodies in
  water, exactly what the World adds to M. Damping: the hull's. Restoring: `restoring_terms`.
  """
  m = world.mj_model
  vb = world.scene.vehicle_body
  ids, hidx = _robot_bodies(world)
  d = mujoco.MjData(m)
  d.qpos[:] = world.scene.home_qpos if qpos is None else qpos
  jnt = m.body_jntadr[vb]
  if jnt < 0 or m.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
    raise ValueError("the vehicle must have a free joint")
  qa, da = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
  d.qpos[qa : qa + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # world axes = body axes (NWU = FLU)
  mujoco.mj_forward(m, d)
  full = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, full)
  inertia = full[da : da + 6, da : da + 6].copy()
  added = np.asarray(world.hydro.added_mass, dtype=np.float64)
  for b, h in zip(ids, hidx, strict=True):
    if h < 0:
      continue
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, jacr, d.xpos[b], b)
    rot_t = d.xmat[b].reshape(3, 3).T
    jac = np.concatenate([rot_t @ jacp, rot_t @ jacr])[:, da : da + 6]
    inertia += jac.T @ added[h] @ jac
  hull = world.scene.hydro_bodies[0]
  wgt, buoy, wm, bm = restoring_terms(world, d)
  f32 = lambda x: jp.asarray(np.asarray(x, dtype=np.float64), jp.float32)  # noqa: E731
  return VehicleParams(
    inertia=f32(frames.mat6_frd_to_flu(inertia)),
    added_mass=f32(hull.added_mass),
    linear_damping=f32(np.diag(hull.linear_damping)),
    quadratic_damping=f32(hull.quadratic_damping),
    weight=f32(wgt),
    buoyancy=f32(buoy),
    weight_moment=f32(wm),
    buoyancy_moment=f32(bm),
    thrusters=world.thrusters,
  )


# -- rotations (NED / FRD) -------------------------------------------------------------------------
def quat_to_mat(q: jax.Array) -> jax.Array:
  """(3, 3) rotation of a unit quaternion (4,) w, x, y, z."""
  w, x, y, z = q / jp.linalg.norm(q)
  return jp.array(
    [
      [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
  )


def euler_from_mat(rot: jax.Array) -> jax.Array:
  """(3,) roll, pitch, yaw (ZYX, Fossen's Theta) of a body FRD -> NED rotation (3, 3)."""
  return jp.array(
    [
      jp.arctan2(rot[2, 1], rot[2, 2]),
      -jp.arcsin(jp.clip(rot[2, 0], -1.0, 1.0)),
      jp.arctan2(rot[1, 0], rot[0, 0]),
    ]
  )


def euler_from_quat(q: jax.Array) -> jax.Array:
  return euler_from_mat(quat_to_mat(q))


def _euler_rates_to_body(euler: jax.Array, rates: jax.Array) -> jax.Array:
  """Body rates (p, q, r) of Euler angle rates (Fossen 2011, eq. 2.28 inverted)."""
  sr, cr = jp.sin(euler[0]), jp.cos(euler[0])
  sp, cp = jp.sin(euler[1]), jp.cos(euler[1])
  dr, dp, dy = rates
  return jp.array([dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy])


def _body_to_euler_rates(euler: jax.Array, omega: jax.Array) -> jax.Array:
  sr, cr = jp.sin(euler[0]), jp.cos(euler[0])
  tp, cp = jp.tan(euler[1]), jp.cos(euler[1])
  p, q, r = omega
  return jp.array([p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp])


def _clip_norm(v: jax.Array, cap: jax.Array) -> jax.Array:
  n = jp.linalg.norm(v)
  return v * jp.minimum(1.0, cap / jp.maximum(n, 1e-9))


# -- the control law -------------------------------------------------------------------------------
def restoring_feedforward(vp: VehicleParams, rot: jax.Array) -> jax.Array:
  """(6,) body FRD wrench that cancels weight and buoyancy of the robot at attitude rot (3, 3)."""
  down = rot[2]  # world down (NED z) in body axes: R^T e_z = third row of R
  force = (vp.weight - vp.buoyancy) * down
  moment = jp.cross(vp.weight_moment - vp.buoyancy_moment, down)
  return -jp.concatenate([force, moment])


def vehicle_control(
  cfg: VehicleControlConfig,
  vp: VehicleParams,
  state: VehicleControlState,
  vehicle_state_ned: jax.Array,
  target: VehicleTarget,
  dt: float,
) -> tuple[VehicleControlState, jax.Array, dict[str, jax.Array]]:
  """One control tick.

  Args:
    vehicle_state_ned: (13,) x, y, z NED; qw, qx, qy, qz body FRD -> NED; u, v, w, p, q, r body FRD
      (World.vehicle_state_ned). dt: control period, s.
  Returns:
    (new state, wrench (6,) body FRD at CO [X, Y, Z, K, M, N] in N and N m, info) with info:
    thrusters (8,) commands (thrusters.allocate of the wrench), scale () allocation scale (< 1 when
    saturated), vel_setpoint (3,) NED m/s, rate_setpoint (3,) body rad/s, pos_error (3,) NED m,
    euler (3,) rad, yaw_error () rad.
  """
  x = jp.asarray(vehicle_state_ned)
  if x.shape != (13,):
    raise ValueError(f"vehicle_state_ned must have shape (13,) (no batch dimension), got {x.shape}")
  pos, quat, nu = x[:3], x[3:7], x[7:13]
  rot = quat_to_mat(quat)
  v_ned = rot @ nu[:3]
  mode = target.mode
  held = mode == POSITION
  active = mode != FREE

  # Translation: position error -> speed-limited velocity setpoint -> acceleration (world NED).
  e_p = jp.where(held[:3], target.pos_ned - pos, 0.0)
  v_sp = jp.where(active[:3], target.vel[:3] + cfg.pos_gain * e_p, 0.0)
  v_sp = _clip_norm(v_sp, jp.minimum(cfg.max_speed, target.speed_limit))
  e_v = jp.where(active[:3], v_sp - v_ned, 0.0)
  acc = cfg.vel_gain * e_v + jp.where(active[:3], state.lin_integral, 0.0)

  # Attitude: Euler errors -> rate setpoints (roll, pitch to 0 always) -> body angular acceleration.
  eul = euler_from_mat(rot)
  yaw_err = jp.where(held[3], frames.wrap_rad(target.yaw - eul[2]), 0.0)
  eul_rate = _body_to_euler_rates(eul, nu[3:])
  tilt_rate = jp.clip(-cfg.tilt_gain * eul[:2], -cfg.max_tilt_rate, cfg.max_tilt_rate)
  yaw_rate = jp.where(
    active[3],
    jp.clip(target.vel[3] + cfg.yaw_gain * yaw_err, -cfg.max_yaw_rate, cfg.max_yaw_rate),
    eul_rate[2],  # FREE: no yaw feedback
  )
  w_sp = _euler_rates_to_body(eul, jp.concatenate([tilt_rate, yaw_rate[None]]))
  yaw_on = jp.stack([1.0, 1.0, active[3].astype(jp.float32)])  # roll, pitch always; yaw unless FREE
  # A FREE yaw has w_sp[2] equal to the measured r up to the tilt coupling, so no yaw rate loop.
  alpha = cfg.rate_gain * (w_sp - nu[3:]) + state.att_integral * yaw_on

  # Wrench: inertia x acceleration + feed-forwards.
  a_body = jp.concatenate([rot.T @ acc, alpha])
  wrench = vp.inertia @ a_body
  nu_sp = jp.concatenate([rot.T @ v_sp, w_sp * yaw_on])
  if cfg.damping_feedforward:
    wrench = wrench + vp.linear_damping * nu_sp + vp.quadratic_damping * jp.abs(nu_sp) * nu_sp
  if cfg.coriolis_feedforward:
    wrench = wrench + hydro.added_mass_coriolis(vp.added_mass, nu)
  wrench = wrench + restoring_feedforward(vp, rot)

  commands, _, scale = thrusters.allocate(vp.thrusters, wrench)

  # Conditional integration: only near the target and while the thrusters are not saturated.
  ok = scale >= 1.0 - 1e-6
  lin_rate = jp.where(
    held[:3],
    cfg.pos_integral_gain * e_p * (jp.abs(e_p) < cfg.integral_zone),
    cfg.vel_integral_gain * e_v,
  )
  lin_i = jp.clip(state.lin_integral + dt * lin_rate * ok, -cfg.integral_limit, cfg.integral_limit)
  e_att = jp.concatenate([-eul[:2], yaw_err[None]])
  att_rate = e_att * jp.array(
    [cfg.tilt_integral_gain, cfg.tilt_integral_gain, cfg.yaw_integral_gain]
  )
  att_rate = att_rate * (jp.abs(e_att) < jp.array([jp.inf, jp.inf, cfg.yaw_integral_zone])) * yaw_on
  att_i = jp.clip(
    state.att_integral + dt * att_rate * ok, -cfg.att_integral_limit, cfg.att_integral_limit
  )
  info = {
    "thrusters": commands,
    "scale": scale,
    "vel_setpoint": v_sp,
    "rate_setpoint": w_sp,
    "pos_error": target.pos_ned - pos,
    "euler": eul,
    "yaw_error": frames.wrap_rad(target.yaw - eul[2]),
  }
  return VehicleControlState(lin_integral=lin_i, att_integral=att_i), wrench, info


def wrench_to_thrusters(
  model: thrusters.ThrusterModel, wrench_frd: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(8,) T200 commands for a body FRD wrench (6,), with the achieved wrench (6,) and scale ()."""
  return thrusters.allocate(model, wrench_frd)


def vehicle_action(world: World, wrench_frd: jax.Array, ctrl: jax.Array | None = None) -> Action:
  """A world.Action that realises the wrench through the thrusters (no direct wrench), with `ctrl`
  (nu,) actuator targets (default: the scene's home pose)."""
  commands, _, _ = thrusters.allocate(world.thrusters, wrench_frd)
  ctrl = jp.asarray(world.scene.home_ctrl, jp.float32) if ctrl is None else ctrl
  return Action(thrusters=commands, wrench=jp.zeros(6), ctrl=ctrl)
