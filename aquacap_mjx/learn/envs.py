"""Environments with the brax / mujoco_playground contract over the World, for a learned baseline.

Owns the task environments a policy is trained on: `reset(rng) -> State` and `step(state, action) ->
State`, pure single-env functions (jit, vmap and scan them), with brax's `envs.base.State` (obs,
reward, done, metrics, info; `pipeline_state` is the sim.world.WorldState), so brax's PPO pieces
take them as they take a brax env. Also the observation model (what onboard sensors and the
perception stand-in give), the action mapping (normalised body wrench through the thruster
allocation, arm and gripper targets), the dense shaped rewards, the auto-reset wrapper, and
`reset_to_trial` for evaluating on the suite's own trials. Does not own the physics (sim/), the
success criteria (tasks/grading.py, used unchanged for `metrics["success"]`), training (learn/ppo.py)
or perception itself (aquacap_mjx/perception).

Environments (ENVS below; `make_env(task_id)`):

- NavigationEnv, task "goto_charge_station" (pool scene; any "navigation" criterion task of a "region"
  init works). Start: uniform in the task's init box (north, east, depth), heading uniform, redrawn
  when inside goal_radius + 2 m (as suite.trial_init does); current mean uniform in the scene's speed
  range, direction uniform in the horizontal plane. Goal: the criterion's landmark (fixed).
- GraspEnv, task "pick_red_shallow" (shallow scene; any "grasp" criterion task of a "predefined"
  init): start at one of the task's predefined poses (uniform), vehicle position jittered by up to
  `EnvConfig.start_jitter_m` per horizontal axis, current as above.

Action (policy output in [-1, 1], brax's tanh-Gaussian): a[0:4] = body FRD wrench [X, Y, Z, N] as a
fraction of the most each axis can get from the eight T200s alone (`wrench_capacity`: the pinv
allocation of a huge axis wrench, saturated by uniform scaling); K = M = 0 (roll and pitch are left
to the hull's passive restoring moment, as ArduSub's manual mode does). The wrench is realised
through `thrusters.allocate` into thruster commands (Action.wrench stays zero), so the thruster
curve, lag and saturation apply. GraspEnv adds a[4:8] = arm joint targets E, D, C, B as home +
a * half range (clipped to the joint ranges; zero action holds the home pose), held against their
static load by control.arm.hold_ctrl, and a[8] = gripper opening target (-1 shut ... +1 fully open)
through control.gripper.gripper_ctrl at the servo's force limit. The policy acts every
`EnvConfig.control_dt` s (default 0.1 s = 10 Hz, the stepper's tick), which is the World's control
step: the command is held over its 50 physics steps.

Observation (flat float32; only what the vehicle itself would know):

- navigation (18): goal position relative to the vehicle in body FRD (3, m) and its range (1) from
  the navigation estimate (vehicle position + Gaussian noise `pos_noise_m` per axis per step: a
  DVL/USBL navigation filter's output, not ground truth) and the task's known goal point (a map
  landmark the instruction names); depth (1, pressure sensor, noise `depth_noise_m`); gravity
  direction in body axes (3, AHRS); body velocity u, v, w (3, DVL, noise `vel_noise`); body rates
  p, q, r (3, gyro, noise `rate_noise`); the previous action (4).
- grasp (34): target position estimate in body FRD (3), visible flag (1), seconds since the last
  fix (1, capped at 10); grasp-site position in body FRD (3, from joint encoders and the arm's
  kinematics); arm joints E, D, C, B (4); gripper opening (1, m); object-detected flag (1, the
  Hand-E's stall report: commanded shut but stopped open); depth (1); altitude (1, DVL range to the
  floor); gravity in body (3); body velocity (3); body rates (3); previous action (9).

Target estimate: `SimulatedPerception`, a stand-in for aquacap_mjx.perception (which renders and runs
ICP, far too costly inside PPO rollouts). It returns the target CO with Gaussian noise of
`est_noise_m + est_noise_per_m * range` per axis when the target is in the front camera's cone
(half angle `est_half_angle_deg` about body forward, range <= `est_max_range_m`) or within
`est_wrist_range_m` of the grasp site (the wrist depth camera's close range), minus random dropouts
(`est_dropout`); otherwise the last fix is kept (in world NED, re-expressed through the current
navigation estimate) and its age grows. Recorded as such in every checkpoint's config
("target_estimate": "simulated_perception").

Rewards (dense; they read privileged state: a reward is a training signal, never an input of the
policy). Per step, with d the range being closed:

  navigation: r = 2.0 * (d_prev - d)            progress toward the goal point, m (potential-based)
                 + 20.0 * [success this step]     the grader's NavigationState.success latching
                 - 0.01 * |a|^2                   effort
                 - 5.0 * [fault]                  the World flagged a blow-up
  grasp:      r = 2.0 * (d_prev - d)            d = grasp site to target CO, m
                 + 0.2 * [held]                   both pads on the target (the grader's `held`)
                 + 10.0 * held * (lift - lift_prev)  lift of the target above its start, m
                 + 20.0 * [success this step]     GraspState.success (5 cm for 5 s, held)
                 - 0.01 * |a|^2 - 5.0 * [fault]

`done` is set on success or fault; training episodes are cut at `EnvConfig.episode_s` by brax's
EpisodeWrapper (its `truncation` flag makes PPO bootstrap them), evaluation runs to the task's own
time limit. metrics: "success" (1 on the step the grader latches, so an episode's sum is its
success), "distance" (d), "progress" and, for grasp, "held", "lift".
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jp
import numpy as np
from brax.envs import base as brax_base
from mujoco.mjx._src import smooth

from aquacap_mjx.control import arm as arm_ctl
from aquacap_mjx.control import gripper as grip_ctl
from aquacap_mjx.control import vehicle as veh_ctl
from aquacap_mjx.sim import contacts, frames, scene, thrusters
from aquacap_mjx.sim import world as world_lib
from aquacap_mjx.tasks import grading, suite

State = brax_base.State
F = jp.asarray(frames.F, jp.float32)  # NED <-> NWU (and FRD <-> FLU) sign flip


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Options of a task environment (all documented in the module docstring)."""

  control_dt: float = 0.1  # s, policy period (a multiple of world_dt)
  world_dt: float = 0.02  # s, the World's control step: stabiliser, servos and grader run at it
  episode_s: float = 60.0  # s, training episode cut (evaluation uses the task's time limit)
  wrench_fraction: float = 1.0  # of wrench_capacity per axis at |a| = 1
  stabilize: bool = True  # roll/pitch held level by control.vehicle (ArduSub STABILIZE-like)
  # Onboard sensor noise (std per axis per policy step).
  pos_noise_m: float = 0.02
  depth_noise_m: float = 0.01
  vel_noise: float = 0.02  # m/s
  rate_noise: float = 0.01  # rad/s
  # SimulatedPerception.
  est_noise_m: float = 0.01
  est_noise_per_m: float = 0.02
  est_half_angle_deg: float = 35.0
  est_max_range_m: float = 6.0
  est_wrist_range_m: float = 0.6
  est_dropout: float = 0.1
  # Starts.
  start_jitter_m: float = 0.1  # grasp: horizontal jitter of the predefined pose
  # Rewards.
  progress_weight: float = 2.0
  success_bonus: float = 20.0
  effort_weight: float = 0.01
  fault_penalty: float = 5.0
  held_bonus: float = 0.2
  lift_weight: float = 10.0
  # World options.
  hydrodynamics: bool = True
  current_noise: bool = True

  def __post_init__(self):
    n = round(self.control_dt / self.world_dt)
    if n < 1 or abs(n * self.world_dt - self.control_dt) > 1e-9:
      raise ValueError(
        f"control_dt {self.control_dt} must be a multiple of world_dt {self.world_dt}"
      )
    if not self.episode_s > 0:
      raise ValueError(f"episode_s must be positive, got {self.episode_s}")

  @property
  def inner_steps(self) -> int:
    return round(self.control_dt / self.world_dt)

  def to_json(self) -> dict[str, Any]:
    return dataclasses.asdict(self)


def _yaw_quat_nwu(yaw_ned: jax.Array) -> jax.Array:
  """(4,) NWU quaternion of a level body with NED heading yaw (rad); scene.yaw_quat_nwu in JAX."""
  h = -yaw_ned / 2.0
  return jp.stack([jp.cos(h), 0.0 * h, 0.0 * h, jp.sin(h)])


def wrench_capacity(model: thrusters.ThrusterModel) -> np.ndarray:
  """(6,) largest |wrench| per axis [X, Y, Z, K, M, N] the thrusters give alone (N, N m): the
  allocation of a 1e5 wrench along the axis, uniformly scaled to the first saturating thruster."""
  out = []
  for i in range(6):
    w = np.zeros(6)
    w[i] = 1e5
    _, achieved, _ = thrusters.allocate(model, jp.asarray(w, jp.float32))
    out.append(abs(float(achieved[i])))
  return np.asarray(out)


def _sample_current(key: jax.Array, speed_range: tuple[float, float]) -> jax.Array:
  """(3,) NED current mean: speed uniform in the range, direction uniform in the horizontal."""
  k1, k2 = jax.random.split(key)
  speed = jax.random.uniform(k1, minval=speed_range[0], maxval=speed_range[1])
  ang = jax.random.uniform(k2, minval=0.0, maxval=2.0 * math.pi)
  return jp.stack([speed * jp.cos(ang), speed * jp.sin(ang), 0.0 * speed])


_FREE4 = (veh_ctl.FREE,) * 4


class TaskEnv(brax_base.Env):
  """Common part of the task environments: World, trial model, action mapping, sensors, the step.

  Subclasses give: sample/start state (`reset`, `start`), `_obs`, `_grade` (grader update of one
  world step), `_ctrl` (actuator targets), `_reward` and `_metrics`."""

  kind = ""
  n_wrench = 4  # X, Y, Z, N

  def __init__(self, task_id: str, config: EnvConfig | None = None):
    self.task = suite.get_task(task_id)
    self.config = config or EnvConfig()
    c = self.config
    self.world = world_lib.World(
      self.task.scene,
      world_lib.WorldConfig(
        control_dt=c.world_dt, hydrodynamics=c.hydrodynamics, current_noise=c.current_noise
      ),
    )
    self.grading = suite.grading_config(self.task, control_dt=c.world_dt)
    self.time_limit_steps = int(math.floor(self.task.time_limit_s / c.control_dt + 1e-9))
    self.episode_steps = int(round(c.episode_s / c.control_dt))
    w = self.world
    fam = w.scene.config
    self.floor_depth = float(fam.floor_depth)
    self.current_speed = tuple(fam.water.current_speed) if fam.water is not None else (0.0, 0.0)
    cap = wrench_capacity(w.thrusters)
    self.wrench_scale = jp.asarray(cap[[0, 1, 2, 5]] * c.wrench_fraction, jp.float32)
    self.home_ctrl = jp.asarray(w.scene.home_ctrl, jp.float32)
    jnt = w.mj_model.body_jntadr[w.scene.vehicle_body]
    self.vehicle_qadr = int(w.mj_model.jnt_qposadr[jnt])
    self.vcfg = veh_ctl.default_config()
    self.vp = veh_ctl.vehicle_params(w)
    # The trial's model (slot leaves, hydro rows); the same for every start of the env (checked).
    self.mjx_model, self.hydro = w.mjx_model, w.hydro
    self._step_world = w

  # -- brax Env interface -----------------------------------------------------------------------
  @property
  def observation_size(self) -> int:
    return int(self._obs_size)

  @property
  def action_size(self) -> int:
    return int(self._action_size)

  @property
  def backend(self) -> str:
    return "mjx"

  @property
  def dt(self) -> float:
    return self.config.control_dt

  # -- shared pieces ----------------------------------------------------------------------------
  def _set_model(self, mjx_model: Any, hydro_model: Any) -> None:
    """Step with this model (suite.apply_trial's); World reads them at trace time."""
    self.mjx_model, self.hydro = mjx_model, hydro_model
    w = copy.copy(self.world)
    w.mjx_model, w.hydro = mjx_model, hydro_model
    self._step_world = w

  def world_step(self, ws: world_lib.WorldState, action: world_lib.Action):
    """World.step with the env's trial model (suite.step_with_model)."""
    return self._step_world.step(ws, action)

  def _place_vehicle(self, qpos: jax.Array, pos_ned: jax.Array, yaw: jax.Array) -> jax.Array:
    a = self.vehicle_qadr
    qpos = qpos.at[a : a + 3].set(F @ pos_ned)
    return qpos.at[a + 3 : a + 7].set(_yaw_quat_nwu(yaw))

  def _world_reset(
    self, key: jax.Array, qpos: jax.Array, current_ned: jax.Array
  ) -> world_lib.WorldState:
    ws = self.world.reset(key, qpos)
    mean = (F @ current_ned).astype(jp.float32)
    return ws.replace(current=mean, current_mean=mean)

  def policy_wrench(self, action: jax.Array) -> jax.Array:
    """(6,) body FRD wrench of the policy's first four outputs (K = M = 0)."""
    a = jp.clip(action[: self.n_wrench], -1.0, 1.0) * self.wrench_scale
    z = 0.0 * a[0]
    return jp.stack([a[0], a[1], a[2], z, z, a[3]])

  def world_action(
    self, ws: world_lib.WorldState, ctl: veh_ctl.VehicleControlState, action: jax.Array
  ) -> tuple[world_lib.Action, veh_ctl.VehicleControlState]:
    """The World action of one world step under the policy action: thruster commands of the
    policy wrench plus (stabilize) the level-attitude wrench of control.vehicle with every
    translation axis and yaw FREE; actuator targets from `_ctrl`."""
    wrench = self.policy_wrench(action)
    if self.config.stabilize:
      vs = self.world.vehicle_state_ned(ws.data)
      vp = self._vehicle_params(ws)
      target = veh_ctl._target((0.0, 0.0, 0.0), 0.0, _FREE4)
      ctl, w_stab, _ = veh_ctl.vehicle_control(self.vcfg, vp, ctl, vs, target, self.config.world_dt)
      wrench = wrench + w_stab
    commands, _, _ = thrusters.allocate(self.world.thrusters, wrench)
    act = world_lib.Action(thrusters=commands, wrench=jp.zeros(6), ctrl=self._ctrl(ws, action))
    return act, ctl

  def _vehicle_params(self, ws: world_lib.WorldState) -> veh_ctl.VehicleParams:
    return self.vp

  def _ctrl(self, ws: world_lib.WorldState, action: jax.Array) -> jax.Array:
    return self.home_ctrl

  def sensors(self, ws: world_lib.WorldState, key: jax.Array) -> dict[str, jax.Array]:
    """Onboard readings with their noise: nav position (3) NED, rot (3, 3) body->NED, depth,
    gravity in body (3), body velocity (3), body rates (3); and the true vehicle state (13,)."""
    c = self.config
    vs = self.world.vehicle_state_ned(ws.data)
    rot = veh_ctl.quat_to_mat(vs[3:7])
    k = jax.random.split(key, 4)
    return {
      "true": vs,
      "pos": vs[:3] + c.pos_noise_m * jax.random.normal(k[0], (3,)),
      "rot": rot,
      "depth": vs[2] + c.depth_noise_m * jax.random.normal(k[1], ()),
      "gravity": rot[2],  # world down in body axes
      "vel": vs[7:10] + c.vel_noise * jax.random.normal(k[2], (3,)),
      "rates": vs[10:13] + c.rate_noise * jax.random.normal(k[3], (3,)),
    }

  def _base_info(self, grader, key) -> dict[str, Any]:
    return {
      "grader": grader,
      "ctl": veh_ctl.init_state(),
      "prev_action": jp.zeros(self.action_size),
      "rng": key,
    }

  def step(self, state: State, action: jax.Array) -> State:
    """`inner_steps` World steps under one policy action; grader, reward, obs, done."""
    action = jp.clip(action, -1.0, 1.0)
    info = state.info

    def inner(carry, _):
      ws, ctl, grader = carry
      act, ctl = self.world_action(ws, ctl, action)
      ws = self.world_step(ws, act)
      return (ws, ctl, self._grade(grader, ws)), None

    (ws, ctl, grader), _ = jax.lax.scan(
      inner, (state.pipeline_state, info["ctl"], info["grader"]), None, self.config.inner_steps
    )
    old = info["grader"]
    new_success = (grader.success & ~old.success).astype(jp.float32)
    fault = ws.faulted.astype(jp.float32)
    rng, k_obs = jax.random.split(info["rng"])
    obs, extra = self._obs(ws, action, info, k_obs)
    reward, terms = self._reward(ws, grader, info, action, new_success, fault)
    carried = {k: v for k, v in terms.items() if k.startswith("prev_")}
    info = {**info, **extra, **carried, "grader": grader, "ctl": ctl, "prev_action": action}
    info["rng"] = rng
    done = jp.maximum(grader.success.astype(jp.float32), fault)
    metrics = self._metrics(new_success, terms)
    return state.replace(
      pipeline_state=ws, obs=obs, reward=reward, done=done, metrics=metrics, info=info
    )

  def trial_start(self, trial: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(qpos, current mean NED, seed) of the suite's trial `trial` of this task."""
    init = suite.trial_init(self.task, trial)
    self._check_trial(init)
    sc = self.world.scene
    qpos = scene.initial_qpos(sc, init.objects, init.vehicle_pos_ned, init.vehicle_yaw_deg)
    return qpos, np.asarray(init.current_mean_ned), init.seed

  def _check_trial(self, init: suite.TrialInit) -> None:
    pass


# -- navigation ------------------------------------------------------------------------------------


class NavigationEnv(TaskEnv):
  """Goto tasks: reach the criterion's goal region (module docstring)."""

  kind = "navigation"

  def __init__(self, task_id: str = "goto_charge_station", config: EnvConfig | None = None):
    super().__init__(task_id, config)
    t = self.task
    if t.criterion_kind != "navigation" or t.init["kind"] != "region" or "face" in t.init:
      raise ValueError(f"NavigationEnv needs a navigation task with a region start, not {t.id}")
    goal = t.criterion["goal"]
    if "standoff_m" in goal:
      raise ValueError(f"{t.id}: goals with a standoff depend on the start; not supported here")
    self.goal = jp.asarray(self.world.scene.landmarks[goal["landmark"]], jp.float32)
    init = t.init
    self.box_lo = jp.asarray([init["north"][0], init["east"][0], init["depth"][0]], jp.float32)
    self.box_hi = jp.asarray([init["north"][1], init["east"][1], init["depth"][1]], jp.float32)
    self.heading = tuple(math.radians(float(v)) for v in init["heading_deg"])
    self._action_size = self.n_wrench
    self._obs_size = 14 + self._action_size

  def sample_start(self, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(position NED (3,), heading (), current mean NED (3,)) of a random start."""
    k_pos, k_yaw, k_cur = jax.random.split(key, 3)
    cand = jax.random.uniform(k_pos, (16, 3), minval=self.box_lo, maxval=self.box_hi)
    ok = jp.linalg.norm(cand - self.goal, axis=-1) > self.grading.goal_radius_m + 2.0
    pos = cand[jp.argmax(ok)]
    yaw = jax.random.uniform(k_yaw, minval=self.heading[0], maxval=self.heading[1])
    return pos, yaw, _sample_current(k_cur, self.current_speed)

  def reset(self, rng: jax.Array) -> State:
    k_start, k_world, k_env = jax.random.split(rng, 3)
    pos, yaw, cur = self.sample_start(k_start)
    qpos = self._place_vehicle(jp.asarray(self.world.scene.home_qpos, jp.float32), pos, yaw)
    return self.start(self._world_reset(k_world, qpos, cur), k_env)

  def start(self, ws: world_lib.WorldState, key: jax.Array) -> State:
    """The env State at a World state (reset and reset_to_trial)."""
    vs = self.world.vehicle_state_ned(ws.data)
    grader = grading.navigation_init(self.grading, vs[:3], self.goal)
    k_obs, k_next = jax.random.split(key)
    info = self._base_info(grader, k_next)
    info["prev_dist"] = jp.linalg.norm(vs[:3] - self.goal)
    obs, extra = self._obs(ws, info["prev_action"], info, k_obs)
    info.update(extra)
    zero = jp.zeros(())
    metrics = {"success": zero, "distance": info["prev_dist"], "progress": zero}
    return State(ws, obs, zero, zero, metrics, info)

  def _obs(self, ws, prev_a, info, key):
    s = self.sensors(ws, key)
    rel = s["rot"].T @ (self.goal - s["pos"])
    obs = [rel, jp.linalg.norm(rel)[None], s["depth"][None], s["gravity"], s["vel"], s["rates"]]
    obs = jp.concatenate([*obs, prev_a]).astype(jp.float32)
    if obs.shape != (self._obs_size,):  # trace-time check of the documented layout
      raise AssertionError(f"observation has shape {obs.shape}, documented ({self._obs_size},)")
    return obs, {}

  def _grade(self, grader, ws):
    vs = self.world.vehicle_state_ned(ws.data)
    yaw = veh_ctl.euler_from_quat(vs[3:7])[2]
    return grading.navigation_update(self.grading, grader, vs[:3], yaw)

  def _reward(self, ws, grader, info, action, new_success, fault):
    c = self.config
    dist = jp.linalg.norm(grader.previous - self.goal)  # the vehicle position the grader saw last
    progress = info["prev_dist"] - dist
    reward = (
      c.progress_weight * progress * (1.0 - fault)
      + c.success_bonus * new_success
      - c.effort_weight * jp.sum(action**2)
      - c.fault_penalty * fault
    )
    return reward, {"prev_dist": dist, "progress": progress}

  def _metrics(self, new_success, terms):
    return {"success": new_success, "distance": terms["prev_dist"], "progress": terms["progress"]}

  def _check_trial(self, init: suite.TrialInit) -> None:
    if init.goal_ned is not None and not np.allclose(init.goal_ned, np.asarray(self.goal), 1e-5):
      raise ValueError(f"trial {init.trial} of {self.task.id} has another goal {init.goal_ned}")


# -- grasp -----------------------------------------------------------------------------------------


class GraspEnv(TaskEnv):
  """Pick tasks: grasp the target and lift it 5 cm for 5 s (module docstring)."""

  kind = "grasp"

  def __init__(self, task_id: str = "pick_red_shallow", config: EnvConfig | None = None):
    super().__init__(task_id, config)
    t, w = self.task, self.world
    if t.criterion_kind != "grasp" or t.init["kind"] != "predefined":
      raise ValueError(f"GraspEnv needs a grasp task with predefined poses, not {t.id}")
    sc = w.scene
    n_poses = len(t.init["poses"])
    inits = [suite.trial_init(t, i) for i in range(n_poses)]
    # One model for all starts: every pose must give the same slot leaves (same object classes).
    self._leaves = scene.variation_leaves(sc, inits[0].objects)
    for i in inits[1:]:
      self._check_trial(i)
    m, hm, _ = suite.apply_trial(w, inits[0])
    self._set_model(m, hm)
    self.qpos_table = jp.asarray(
      np.stack(
        [scene.initial_qpos(sc, i.objects, i.vehicle_pos_ned, i.vehicle_yaw_deg) for i in inits]
      ),
      jp.float32,
    )
    self.arm = arm_ctl.arm_model(w.mj_model, sc.home_qpos, w.hydro)
    self.grip = grip_ctl.gripper_model(w.mj_model)
    ti = sc.slot_index(scene.TARGET_SLOT)
    self.target_body = int(sc.object_bodies[ti])
    self.target_geom = int(sc.object_geoms[ti])
    jnt = w.mj_model.body_jntadr[self.target_body]
    self.target_qadr = int(w.mj_model.jnt_qposadr[jnt])
    self.cam_offset = jp.asarray((0.18, 0.0, -0.01), jp.float32)  # front camera, FRD from CO
    self._action_size = self.n_wrench + 4 + 1
    self._obs_size = 25 + self._action_size

  def _check_trial(self, init: suite.TrialInit) -> None:
    lv = scene.variation_leaves(self.world.scene, init.objects)
    if any(not np.array_equal(lv[k], self._leaves[k]) for k in lv):
      raise ValueError(f"trial {init.trial} of {self.task.id} needs another model than the env's")

  def target_pos(self, ws: world_lib.WorldState) -> jax.Array:
    """(3,) target body origin, world NED (the grader's target_pos)."""
    a = self.target_qadr
    return F @ ws.data.qpos[a : a + 3]

  def held(self, ws: world_lib.WorldState) -> jax.Array:
    """() the grader's `held`, as the trial runner's GraderMonitor computes it: both finger pads
    have a contact with the target geom at dist <= 0 (the last substep's contacts)."""
    return contacts.held(ws.data, self.grip.pad_geoms, self.target_geom)

  def site_pos(self, ws: world_lib.WorldState) -> jax.Array:
    """(3,) grasp site, world NED, after kinematics of the current configuration."""
    d = smooth.kinematics(self.mjx_model, ws.data)
    return F @ d.site_xpos[self.arm.site_id]

  def sample_start(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(qpos (nq,), current mean NED (3,)) of a random start."""
    k_pose, k_jit, k_cur = jax.random.split(key, 3)
    q = self.qpos_table[jax.random.randint(k_pose, (), 0, self.qpos_table.shape[0])]
    j = self.config.start_jitter_m * jax.random.uniform(k_jit, (2,), minval=-1.0, maxval=1.0)
    a = self.vehicle_qadr
    q = q.at[a : a + 3].add(F @ jp.concatenate([j, jp.zeros(1)]))
    return q, _sample_current(k_cur, self.current_speed)

  def reset(self, rng: jax.Array) -> State:
    k_start, k_world, k_env = jax.random.split(rng, 3)
    qpos, cur = self.sample_start(k_start)
    return self.start(self._world_reset(k_world, qpos, cur), k_env)

  def start(self, ws: world_lib.WorldState, key: jax.Array) -> State:
    tp = self.target_pos(ws)
    grader = grading.grasp_init(tp)
    k_obs, k_next = jax.random.split(key)
    info = self._base_info(grader, k_next)
    info["prev_dist"] = jp.linalg.norm(self.site_pos(ws) - tp)
    info["prev_lift"] = jp.zeros(())
    info["estimate"] = {
      "world": jp.zeros(3),
      "age": jp.asarray(10.0, jp.float32),
      "valid": jp.asarray(False),
    }
    obs, extra = self._obs(ws, info["prev_action"], info, k_obs)
    info.update(extra)
    zero = jp.zeros(())
    metrics = {
      "success": zero,
      "distance": info["prev_dist"],
      "progress": zero,
      "held": zero,
      "lift": zero,
    }
    return State(ws, obs, zero, zero, metrics, info)

  def perceive(self, ws, s, est, key) -> dict[str, jax.Array]:
    """SimulatedPerception: a new fix of the target (world NED) when it is visible, else the old
    one ages (module docstring)."""
    c = self.config
    tp = self.target_pos(ws)
    rot = s["rot"]
    cam = s["true"][:3] + rot @ self.cam_offset
    v_body = rot.T @ (tp - cam)
    rng_m = jp.linalg.norm(v_body)
    cos_half = math.cos(math.radians(c.est_half_angle_deg))
    in_cone = (v_body[0] >= rng_m * cos_half) & (rng_m <= c.est_max_range_m)
    near_wrist = jp.linalg.norm(self.site_pos(ws) - tp) <= c.est_wrist_range_m
    k1, k2 = jax.random.split(key)
    seen = (in_cone | near_wrist) & (jax.random.uniform(k1) >= c.est_dropout)
    sigma = c.est_noise_m + c.est_noise_per_m * rng_m
    fix = tp + sigma * jax.random.normal(k2, (3,))
    return {
      "world": jp.where(seen, fix, est["world"]),
      "age": jp.where(seen, 0.0, jp.minimum(est["age"] + c.control_dt, 10.0)),
      "valid": seen | est["valid"],
      "seen": seen,
    }

  def _obs(self, ws, prev_a, info, key):
    k_s, k_p = jax.random.split(key)
    s = self.sensors(ws, k_s)
    est = self.perceive(ws, s, info["estimate"], k_p)
    rot_t = s["rot"].T
    rel = jp.where(est["valid"], rot_t @ (est["world"] - s["pos"]), 0.0)
    # Grasp site in body axes: kinematics relative to the vehicle (no navigation error in it).
    site_body = rot_t @ (self.site_pos(ws) - s["true"][:3])
    g = grip_ctl.gripper_status(self.mjx_model, self.grip, ws.data)
    obs = jp.concatenate(
      [
        rel,
        est["seen"].astype(jp.float32)[None],
        est["age"][None],
        site_body,
        arm_ctl.arm_joints(self.arm, ws.data.qpos),
        g.opening[None],
        g.stalled.astype(jp.float32)[None],
        s["depth"][None],
        (self.floor_depth - s["depth"])[None],
        s["gravity"],
        s["vel"],
        s["rates"],
        prev_a,
      ]
    ).astype(jp.float32)
    if obs.shape != (self._obs_size,):  # trace-time check of the documented layout
      raise AssertionError(f"observation has shape {obs.shape}, documented ({self._obs_size},)")
    return obs, {"estimate": {k: est[k] for k in ("world", "age", "valid")}}

  def _vehicle_params(self, ws):
    return veh_ctl.with_arm_pose(self.world, self.vp, ws.data)

  def _ctrl(self, ws, action):
    """Arm targets home + a * half range held against their static load; gripper opening."""
    half = (self.arm.upper - self.arm.lower) / 2.0
    q_target = self.arm.home + jp.clip(action[4:8], -1.0, 1.0) * half
    ctrl = arm_ctl.hold_ctrl(self.mjx_model, self.arm, ws.data, self.home_ctrl, q_target)
    width = (jp.clip(action[8], -1.0, 1.0) + 1.0) * self.grip.stroke  # 0 .. 2 * stroke
    return grip_ctl.gripper_ctrl(self.grip, ws.data.qpos, ctrl, width)

  def _grade(self, grader, ws):
    return grading.grasp_update(self.grading, grader, self.target_pos(ws), self.held(ws))

  def _reward(self, ws, grader, info, action, new_success, fault):
    c = self.config
    tp = self.target_pos(ws)
    held = self.held(ws).astype(jp.float32)
    dist = jp.linalg.norm(self.site_pos(ws) - tp)
    lift = -tp[2] - grader.initial_height
    progress = info["prev_dist"] - dist
    reward = (
      c.progress_weight * progress * (1.0 - fault)
      + c.held_bonus * held
      + c.lift_weight * held * (lift - info["prev_lift"])
      + c.success_bonus * new_success
      - c.effort_weight * jp.sum(action**2)
      - c.fault_penalty * fault
    )
    return reward, {"prev_dist": dist, "prev_lift": lift, "progress": progress, "held": held}

  def _metrics(self, new_success, terms):
    return {
      "success": new_success,
      "distance": terms["prev_dist"],
      "progress": terms["progress"],
      "held": terms["held"],
      "lift": terms["prev_lift"],
    }


# -- registry, trials, wrappers --------------------------------------------------------------------

ENVS = {"navigation": NavigationEnv, "grasp": GraspEnv}
TRAINABLE_TASKS = {"goto_charge_station": "navigation", "pick_red_shallow": "grasp"}


def make_env(task_id: str, config: EnvConfig | None = None) -> TaskEnv:
  """The environment of a task (its criterion kind picks the class)."""
  task = suite.get_task(task_id)
  kind = task.criterion_kind
  if kind not in ENVS:
    raise ValueError(
      f"no learning environment for {task_id} (criterion {kind!r}); "
      f"supported criteria: {sorted(ENVS)}, e.g. tasks {sorted(TRAINABLE_TASKS)}"
    )
  return ENVS[kind](task_id, config)


def reset_to_trial(env: TaskEnv, trials: list[int] | np.ndarray) -> State:
  """Batched State (leading axis = len(trials)) at the suite's own trials of env.task: their start
  pose, current mean and seed (the seed keys the World's PRNG, as suite.reset_trial does)."""
  starts = [env.trial_start(int(i)) for i in trials]
  qpos = jp.asarray(np.stack([s[0] for s in starts]), jp.float32)
  cur = jp.asarray(np.stack([s[1] for s in starts]), jp.float32)
  keys = jp.stack([jax.random.PRNGKey(s[2]) for s in starts])

  def one(q, c, key):
    k_world, k_env = jax.random.split(key)
    return env.start(env._world_reset(k_world, q, c), k_env)

  return jax.jit(jax.vmap(one))(qpos, cur, keys)


class AutoResetWrapper(brax_base.Wrapper):
  """Resets a done env to a fresh random start (a new reset(rng), not brax's stored first state,
  so every episode draws its own start and the env's info — grader, estimate — starts anew).

  Keeps brax's EpisodeWrapper bookkeeping (steps, truncation, episode_done, episode_metrics) as
  brax's AutoResetWrapper does. Needs batched states (apply after VmapWrapper)."""

  _KEEP = ("steps", "truncation", "episode_done", "episode_metrics", "reset_rng")

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)
    state.info["reset_rng"] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
    return state

  def step(self, state: State, action: jax.Array) -> State:
    if "steps" in state.info:
      steps = jp.where(state.done, jp.zeros_like(state.info["steps"]), state.info["steps"])
      state.info.update(steps=steps)
    state = state.replace(done=jp.zeros_like(state.done))
    state = self.env.step(state, action)
    keys = jax.vmap(jax.random.split)(state.info["reset_rng"])
    fresh = self.env.reset(keys[:, 0])  # the inner (vmapped, unwrapped-info) reset
    done = state.done

    def where_done(x, y):
      d = jp.reshape(done, (x.shape[0],) + (1,) * (x.ndim - 1))
      return jp.where(d, x, y)

    info = dict(state.info)
    for k, v in fresh.info.items():
      if k not in self._KEEP:
        info[k] = jax.tree.map(where_done, v, state.info[k])
    info["reset_rng"] = keys[:, 1]
    return state.replace(
      pipeline_state=jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state),
      obs=jax.tree.map(where_done, fresh.obs, state.obs),
      info=info,
    )


def wrap_for_training(env: TaskEnv, episode_length: int | None = None) -> brax_base.Wrapper:
  """brax's VmapWrapper and EpisodeWrapper with the fresh-start AutoResetWrapper above."""
  from brax.envs.wrappers import training as brax_training

  n = env.episode_steps if episode_length is None else episode_length
  wrapped = brax_training.VmapWrapper(env)
  wrapped = brax_training.EpisodeWrapper(wrapped, n, action_repeat=1)
  return AutoResetWrapper(wrapped)
