"""Rendered test scenes: a suite trial's world, a pre-grasp vehicle pose, R's renderer, and the truth.

For the perception tests and benchmarks only: the ground-truth object pose read here is the
independent reference the estimates are scored against (the product path never reads it).
"""

from __future__ import annotations

import functools
import math

import jax
import numpy as np

from aquacap_mjx.render import CameraSpec, Renderer, wrist_spec
from aquacap_mjx.render.cli import pregrasp_vehicle_pos, with_arm_home
from aquacap_mjx.sim import scene
from aquacap_mjx.sim.world import World
from aquacap_mjx.tasks import suite


@functools.cache
def world(scene_name: str) -> World:
  return World(scene_name)


@functools.cache
def renderer(scene_name: str, optics: str | None, front=(160, 120), wrist=(192, 144), noise=True):
  return Renderer(
    world(scene_name),
    front=CameraSpec("front", *front, max_range=30.0),
    wrist=wrist_spec(*wrist),
    optics=optics,
    snow=noise,
    noise=noise,
  )


def pregrasp_qpos(w: World, init, standoff: float, lateral: float = 0.0, rise: float = 0.0):
  """(nq,) qpos of the pre-grasp view: the vehicle `standoff` m short of the target (render CLI's
  pregrasp_vehicle_pos), shifted `lateral` m to starboard and `rise` m up, with the arm at ARM_HOME
  (the grasp pose align_with_target moves it to before closing in; the task scenes start stowed)."""
  p = np.asarray(pregrasp_vehicle_pos(init, standoff))
  yaw = math.radians(init.vehicle_yaw_deg)
  p = p + lateral * np.array([-math.sin(yaw), math.cos(yaw), 0.0]) - np.array([0.0, 0.0, rise])
  qpos = scene.initial_qpos(w.scene, init.objects, tuple(p), init.vehicle_yaw_deg)
  return with_arm_home(w.mj_model, qpos)


def state(
  task_id: str, trial: int = 0, standoff: float | None = 0.3, lateral: float = 0.0, rise=0.0
):
  """(world, task, init, mjx model, world state) with the vehicle at the pre-grasp pose `standoff`
  m short of the target (None: the trial's start pose), shifted `lateral` m to starboard and
  `rise` m up (pregrasp_qpos)."""
  task = suite.get_task(task_id)
  init = suite.trial_init(task, trial)
  w = world(task.scene)
  model, _, qpos = suite.apply_trial(w, init)
  if standoff is not None:
    qpos = pregrasp_qpos(w, init, standoff, lateral, rise)
  st = suite.reset_trial(w, init, qpos)
  return w, task, init, model, st


def wrist_range(task_id: str, standoff: float, trial: int = 0, rise: float = 0.0) -> float:
  """Distance (m) from the wrist camera to the target's centre at the pre-grasp view (MuJoCo
  forward kinematics on CPU; no render)."""
  import mujoco

  task = suite.get_task(task_id)
  init = suite.trial_init(task, trial)
  w = world(task.scene)
  m = w.mj_model
  d = mujoco.MjData(m)
  d.qpos[:] = pregrasp_qpos(w, init, standoff, 0.0, rise)
  mujoco.mj_kinematics(m, d)
  mujoco.mj_camlight(m, d)
  cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "wrist")
  return float(np.linalg.norm(d.cam_xpos[cam] - d.xpos[w.scene.object_bodies[0]]))


@functools.cache
def standoff_for_range(task_id: str, range_m: float, trial: int = 0, rise: float = 0.0) -> float:
  """The pre-grasp standoff (m) that puts the wrist camera `range_m` from the target's centre
  (secant iterations on wrist_range; the camera's offset from the grasp centre depends on the arm's
  home pose, so ranges are set through this rather than through fixed standoffs)."""

  def err(s):
    return wrist_range(task_id, s, trial, rise) - range_m

  s0, s1 = range_m - 0.1, range_m
  r0, r1 = err(s0), err(s1)
  for _ in range(20):
    if abs(r1) < 1e-4 or r1 == r0:
      break
    s0, s1, r0 = s1, s1 - r1 * (s1 - s0) / (r1 - r0), r1
    r1 = err(s1)
  if abs(r1) > 1e-3:
    raise ValueError(f"{task_id}: no standoff puts the wrist camera {range_m} m from the target")
  return float(s1)


def truth(w: World, st, slot: int = 0) -> tuple[np.ndarray, np.ndarray]:
  """Ground-truth (position (3,) NED, axis (3,) unit NED) of an object slot."""
  s = np.asarray(jax.jit(lambda d: w.body_state_ned(d, w.scene.object_bodies[slot]))(st.data))
  q = s[3:7]
  import mujoco

  axis = np.zeros(3)
  mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, 1.0]), q.astype(np.float64))
  return s[:3], axis


def frames(
  task_id: str, *, trial=0, standoff=0.3, optics="clear", seed=0, lateral=0.0, rise=0.0, **kw
):
  """(Frames (host), world, task, true position, true axis)."""
  w, task, init, model, st = state(task_id, trial, standoff, lateral, rise)
  r = renderer(task.scene, optics, **kw)
  f = jax.device_get(r.render(st.data, jax.random.PRNGKey(seed), model))
  p, a = truth(w, st)
  return f, w, task, p, a
