"""The task scenes start with the arm stowed (scene.ARM_STOW) out of the front camera's line of sight:
rays cast by MuJoCo C (mj_ray, the renderer's visible groups 0-2, the vehicle's own geoms excluded as
the renderer excludes them) from the front camera to points on the target reach the target in every
grasp start pose of paper.toml [init.grasp]; with the arm at ARM_HOME the gripper hides it in some."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from aquacap_mjx.sim import scene
from aquacap_mjx.tasks import suite

VISIBLE_GROUPS = np.array([1, 1, 1, 0, 0, 0], np.uint8)  # render/renderer.py VISIBLE_GROUPS


@pytest.fixture(scope="module")
def shallow():
  return scene.build(scene.shallow())


def _set_arm(sc, q, pose):
  m = sc.mj_model
  for name, v in pose.items():
    q[m.jnt_qposadr[m.joint(name).id]] = v
  return q


def _visible_fraction(sc, qpos) -> float:
  """Share of 24 points on the target (8 along its axis x 3 across) that a ray from the front
  camera reaches first."""
  m = sc.mj_model
  d = mujoco.MjData(m)
  d.qpos[:] = qpos
  mujoco.mj_forward(m, d)
  cam = m.camera("front").id
  cp, right = d.cam_xpos[cam].copy(), d.cam_xmat[cam].reshape(3, 3)[:, 0]
  tg = sc.object_geoms[sc.slot_index(scene.TARGET_SLOT)]
  c, ax = d.geom_xpos[tg], d.geom_xmat[tg].reshape(3, 3)[:, 2]
  hits, gid = [], np.array([-1], np.int32)
  for s in np.linspace(-0.07, 0.07, 8):
    for lat in (-0.015, 0.0, 0.015):
      v = c + s * ax + lat * right - cp
      mujoco.mj_ray(m, d, cp, v / np.linalg.norm(v), VISIBLE_GROUPS, 1, sc.vehicle_body, gid)
      hits.append(gid[0] == tg)
  return float(np.mean(hits))


def _start_qpos(sc, task, trial):
  init = suite.trial_init(task, trial)
  return scene.initial_qpos(sc, init.objects, init.vehicle_pos_ned, init.vehicle_yaw_deg)


def test_task_scenes_start_stowed_and_the_grasp_scene_at_home(shallow):
  m = shallow.mj_model
  for name, v in scene.ARM_STOW.items():
    assert shallow.home_qpos[m.jnt_qposadr[m.joint(name).id]] == pytest.approx(v)
  g = scene.build(scene.grasp())
  for name, v in scene.ARM_HOME.items():
    assert g.home_qpos[g.mj_model.jnt_qposadr[g.mj_model.joint(name).id]] == pytest.approx(v)
  with pytest.raises(ValueError, match="arm_start"):
    scene.build(scene.SceneConfig(name="bad", arm=True, arm_start="up"))


def test_stowed_grasp_centre(shallow):
  """The stowed grasp centre in the vehicle frame is STOW_GRASP_CENTER_FLU (MuJoCo C kinematics)."""
  m = shallow.mj_model
  d = mujoco.MjData(m)
  d.qpos[:] = shallow.home_qpos
  mujoco.mj_forward(m, d)
  vb = shallow.vehicle_body
  rot = d.xmat[vb].reshape(3, 3)
  p = rot.T @ (d.site_xpos[m.site("grasp_center").id] - d.xpos[vb])
  np.testing.assert_allclose(p, scene.STOW_GRASP_CENTER_FLU, atol=1.5e-3)
  # Below the camera's line of sight to a target 1.2 m ahead on the floor at 0.5 m altitude.
  cam = m.camera("front")
  depression = math.degrees(math.atan2(cam.pos[2] - p[2], p[0] - cam.pos[0]))
  assert depression > 25.0


@pytest.mark.parametrize("task", ["pick_red_shallow", "pick_pipe1_factory"])
def test_the_target_is_in_sight_at_every_grasp_start_pose(shallow, task):
  sc = shallow if "shallow" in task else scene.build(scene.factory())
  stowed, home = [], []
  for trial in range(10):
    q = _start_qpos(sc, task, trial)
    stowed.append(_visible_fraction(sc, q))
    home.append(_visible_fraction(sc, _set_arm(sc, q.copy(), scene.ARM_HOME)))
  print(f"\n{task}: visible share stowed {np.round(stowed, 2)}, at ARM_HOME {np.round(home, 2)}")
  assert min(stowed) >= 0.9
  assert min(home) < 0.5  # the reason for the stow pose: the gripper hid the target at home
