"""The Renderer on a compiled scene family (shallow, a grasp trial): every pixel's depth and geom
against MuJoCo's C mj_ray (a peer ray caster that handles cylinders), the static culling changes no
pixel, T_body_wrist composes with the vehicle pose to T_world_wrist, the target is in view at a
trial start and in the wrist camera at the pre-grasp pose, and `aquacap render` writes its PNGs."""

from __future__ import annotations

import json
import math

import jax
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aquacap_mjx.render import CameraSpec, Renderer
from aquacap_mjx.render.cli import pregrasp_vehicle_pos, with_arm_home
from aquacap_mjx.sim import scene
from aquacap_mjx.sim.world import World
from aquacap_mjx.tasks import suite

pytestmark = pytest.mark.slow
TASK, TRIAL = (
  "pick_red_shallow",
  4,
)  # trial 4: the target stands 8 deg off the bow, clear of the arm
FW, FH, WW, WH = 80, 60, 64, 48


@pytest.fixture(scope="module")
def setup():
  w = World("shallow")
  task = suite.get_task(TASK)
  init = suite.trial_init(task, TRIAL)
  model, _, qpos = suite.apply_trial(w, init)
  cams = dict(
    front=CameraSpec("front", FW, FH, max_range=60.0),
    wrist=CameraSpec("wrist", WW, WH, max_range=60.0, rgb=True, depth_noise=False),
  )
  r = Renderer(w, snow=False, noise=False, optics="clear", **cams)
  return w, init, model, qpos, r, cams


def _state(w, init, qpos):
  return suite.reset_trial(w, init, qpos)


def _mj(w, init, qpos):
  m = scene.vary_mj_model(w.scene, init.objects)
  d = mujoco.MjData(m)
  d.qpos[:] = qpos
  mujoco.mj_kinematics(m, d)
  mujoco.mj_camlight(m, d)
  return m, d


@pytest.mark.parametrize("cam", ["front", "wrist"])
def test_every_pixel_against_mj_ray(setup, cam):
  w, init, model, qpos, r, _ = setup
  f = jax.device_get(r.render(_state(w, init, qpos).data, jax.random.PRNGKey(0), model))
  m, d = _mj(w, init, qpos)
  c = getattr(r, cam)
  cid = c.cam_id
  rot = d.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
  seg = np.asarray(getattr(f, f"{cam}_seg")).reshape(-1)
  depth = np.asarray(getattr(f, f"{cam}_depth")).reshape(-1)
  groups = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)  # MuJoCo's visible groups 0-2
  gid = np.zeros(1, dtype=np.int32)
  same, n = 0, len(seg)
  for i in range(n):
    v = rot @ c.dirs[i]
    dist = mujoco.mj_ray(m, d, d.cam_xpos[cid], v, groups, 1, -1, gid)
    if dist < 0:
      same += seg[i] == -1
      continue
    if seg[i] != gid[0]:
      continue
    same += 1
    assert depth[i] == pytest.approx(dist * c.dirs[i][2], abs=2e-3), i
  assert same / n > 0.995, f"{cam}: {same} of {n} pixels agree with mj_ray"


def test_culling_changes_no_pixel(setup):
  w, init, model, qpos, r, cams = setup
  full = Renderer(w, snow=False, noise=False, optics="clear", cull=False, **cams)
  assert sum(map(len, full.front.groups.values())) > sum(map(len, r.front.groups.values()))
  data = _state(w, init, qpos).data
  a = jax.device_get(r.render(data, jax.random.PRNGKey(0), model))
  b = jax.device_get(full.render(data, jax.random.PRNGKey(0), model))
  for name in ("front_seg", "wrist_seg"):
    np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
  for name in ("front_depth", "wrist_depth"):  # other fusion, same numbers up to float rounding
    np.testing.assert_allclose(
      np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), atol=1e-5
    )
  diff = np.abs(np.asarray(a.rgb).astype(int) - np.asarray(b.rgb).astype(int))
  assert diff.max() <= 1


def test_wrist_pose_composes_with_the_vehicle_pose(setup):
  w, init, model, qpos, r, _ = setup
  st = _state(w, init, qpos)
  f = jax.device_get(r.render(st.data, jax.random.PRNGKey(0), model))
  x = np.asarray(
    jax.jit(w.vehicle_state_ned)(st.data)
  )  # NED position, FRD -> NED quaternion (w, x, y, z)
  t_wb = np.eye(4)
  t_wb[:3, :3] = Rotation.from_quat(x[3:7], scalar_first=True).as_matrix()
  t_wb[:3, 3] = x[:3]
  np.testing.assert_allclose(
    t_wb @ np.asarray(f.T_body_wrist), np.asarray(f.T_world_wrist), atol=1e-4
  )
  # and the wrist camera sits ahead of and below the CO with the arm at home, looking forward
  t = np.asarray(f.T_body_wrist)
  assert t[0, 3] > 0.4 and t[2, 3] > 0 and t[0, 2] > 0.9


def test_target_in_view_at_start_and_in_the_wrist_at_pregrasp(setup):
  w, init, model, qpos, r, _ = setup
  tg = w.scene.object_geoms[0]
  f = jax.device_get(r.render(_state(w, init, qpos).data, jax.random.PRNGKey(0), model))
  mask = np.asarray(f.front_seg) == tg
  assert mask.sum() >= 5
  rgb = np.asarray(f.rgb)[mask].astype(float).mean(0)
  assert rgb[0] > rgb[2]  # a red target looks red in clear water at 1.5 m
  for standoff in (0.2, 0.4):
    q = scene.initial_qpos(
      w.scene, init.objects, pregrasp_vehicle_pos(init, standoff), init.vehicle_yaw_deg
    )
    q = with_arm_home(w.mj_model, q)  # the task scenes start stowed; the grasp pose is ARM_HOME
    f = jax.device_get(r.render(_state(w, init, q).data, jax.random.PRNGKey(0), model))
    wm = np.asarray(f.wrist_seg) == tg
    assert wm.sum() > 20  # 64 x 48 pixels
    # nearest target depth: the target's front surface, from the camera pose (independent: the
    # trial's target position and the reported T_world_wrist)
    t_cw = np.linalg.inv(np.asarray(f.T_world_wrist))
    c = t_cw[:3, :3] @ np.asarray(init.objects[0].pos_ned) + t_cw[:3, 3]
    radius = init.objects[0].diameter / 2
    dmin = np.asarray(f.wrist_depth)[wm].min()
    assert dmin == pytest.approx(c[2] - radius, abs=0.01)
    # the camera sits 6 cm behind the grasp centre (T_body_wrist x 0.544 m vs 0.604 m)
    assert math.isclose(c[2], standoff + 0.06, abs_tol=0.02)


def test_cli_writes_pngs(tmp_path):
  import cv2

  from aquacap_mjx import cli

  out = tmp_path / "r"
  rc = cli.main(["render", "--task", TASK, "--trial", str(TRIAL), "--out", str(out), "--seg"])
  assert rc == 0
  meta = json.loads((out / "frames.json").read_text())
  for name in ("front_rgb", "front_depth", "wrist_depth", "wrist_rgb", "front_seg", "wrist_seg"):
    img = cv2.imread(str(out / f"{name}.png"))
    assert img is not None and img.shape[2] == 3
    assert img.shape[:2] == ((240, 320) if name.startswith("front") else (144, 192))
  assert meta["target_pixels_front"] > 0 and meta["optics"] == "3C"
  assert cli.main(["render", "--task", "no_such_task", "--out", str(out)]) == 2
  assert cli.main(["render", "--task", TASK, "--trial", "999", "--out", str(out)]) == 2
  assert cli.main(["render", "--task", TASK, "--optics", "muddy", "--out", str(out)]) == 2
  assert (
    cli.main(["render", "--task", "goto_water_tower", "--pose", "pregrasp", "--out", str(out)]) == 2
  )
