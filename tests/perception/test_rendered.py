"""Perception on scenes rendered by aquacap_mjx/render (R's renderer), scored against the sim's
ground-truth object pose (tests may read it; the product path never does). Slow: each scene
compiles a World and a renderer on CPU."""

from __future__ import annotations

import types

import jax
import numpy as np
import pytest

from aquacap_mjx.perception import estimates, vocab
from aquacap_mjx.robot.api import TargetEstimate
from tests.perception import rendered

pytestmark = pytest.mark.slow
WRIST = (192, 144)


@pytest.fixture(scope="module")
def perceptions():
  cache = {}

  def get(task):
    if task.id not in cache:
      cache[task.id] = estimates.Perception(vocab.spec_for_task(task), instruction=task.instruction)
    return cache[task.id]

  return get


def _errors(obs, p, a):
  pos = np.linalg.norm(np.asarray(obs["position"]) - p)
  axis = np.asarray(obs["axis"], np.float64)
  axis = axis / np.linalg.norm(axis)  # the observation rounds it to 3 decimals
  ax = np.degrees(np.arccos(min(1.0, abs(float(np.dot(axis, a))))))
  return pos, ax


RANGES = (0.3, 0.5, 0.7, 1.0)
# The lying pipe is taken from above: its pre-grasp view rises with the range (about 15 deg down).
RISE = {"pick_pipe0_shallow": 0.25}


def _at_range(task_id, range_m, **kw):
  """Frames with the wrist camera range_m from the target's centre (checked by kinematics)."""
  rise = RISE.get(task_id, 0.0) * range_m
  s = rendered.standoff_for_range(task_id, range_m, rise=rise)
  out = rendered.frames(task_id, standoff=s, rise=rise, wrist=WRIST, **kw)
  f, p = out[0], out[3]
  rng = np.linalg.norm(np.asarray(f.T_world_wrist, np.float64)[:3, 3] - p)
  assert abs(rng - range_m) < 2e-3, rng
  return out


TASKS = ("pick_redx_shallow", "pick_bluex_factory", "pick_pipe1_factory", "pick_pipe0_shallow")


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("range_m", RANGES)
@pytest.mark.parametrize("task_id", TASKS)
def test_accuracy_by_range_in_clear_water(perceptions, task_id, range_m, seed):
  # The bounds at 0.3-1.0 m from the wrist camera: position < 2 cm, axis < 5 deg, scored
  # against the sim's object pose, over two noise seeds. The wrist camera's colour image (the D405
  # streams colour from its depth imager) seeds the geometry where the front camera cannot: the
  # lying pipe at 0.7 / 1.0 m, and pipe1 at 1.0 m with seed 1 (test below).
  f, w, task, p, a = _at_range(task_id, range_m, optics="clear", seed=seed)
  obs, it = perceptions(task).target(f, key=(task_id, range_m, seed))
  assert obs["quality"]["accepted"], obs["quality"]
  pos, ax = _errors(obs, p, a)
  print(f"{task_id} {range_m} m seed {seed}: position {pos * 100:.2f} cm, axis {ax:.2f} deg")
  assert pos < 0.02 and ax < 5.0, (pos, ax)
  # T_BO = T_BC T_CO agrees with the world pose through the vehicle's pose.
  t_wb = np.asarray(f.T_world_wrist, np.float64) @ np.linalg.inv(
    np.asarray(f.T_body_wrist, np.float64)
  )
  np.testing.assert_allclose(t_wb @ it["T_body_obj"], it["T_world_obj"], atol=1e-4)


@pytest.mark.parametrize(
  "task_id,range_m,seed,front_reason",
  [("pick_pipe0_shallow", 1.0, 0, "not_in_view"), ("pick_pipe1_factory", 1.0, 1, "too_small")],
)
def test_the_wrist_colour_image_finds_what_the_front_camera_misses(
  perceptions, task_id, range_m, seed, front_reason
):
  # The lying pipe 1.0 m from the wrist camera (about 1.37 m from the front one, seen from 15 deg
  # above) is hidden from the front camera (under 3 front pixels by the ground-truth ids); pipe1 at
  # 1.0 m is 36 front pixels, too few after the opening with this noise seed. The wrist RGB-D
  # camera sees either over 100 pixels, and its colour blob seeds the near-field geometry.
  f, w, task, p, a = _at_range(task_id, range_m, optics="clear", seed=seed)
  target = w.scene.object_geoms[0]
  assert np.sum(np.asarray(f.wrist_seg) == target) > 100
  obs, it = perceptions(task).target(f, key=("wrist_seed", task_id))
  assert not it["detection"].visible and it["detection"].reason == front_reason
  if front_reason == "not_in_view":
    assert np.sum(np.asarray(f.front_seg) == target) < 3
  assert it["seed_px"] is not None and obs["quality"]["accepted"], obs["quality"]
  pos, ax = _errors(obs, p, a)
  assert pos < 0.02 and ax < 5.0, (pos, ax)


@pytest.mark.parametrize("task_id", ["pick_redx_shallow", "pick_bluex_factory"])
def test_x_tasks_pick_the_requested_colour(perceptions, task_id):
  f, w, task, p, a = rendered.frames(task_id, standoff=0.3, optics="clear", wrist=WRIST)
  obs, it = perceptions(task).target(f, key="x")
  det = it["detection"]
  target_geom = w.scene.object_geoms[0]  # slot 0 holds the requested object
  assert det.visible and np.mean(np.asarray(f.front_seg)[det.mask] == target_geom) > 0.8
  assert obs["quality"]["accepted"] and np.linalg.norm(np.asarray(obs["position"]) - p) < 0.02


def test_turbid_water_is_rejected(perceptions):
  # Jerlov 9C at the 0.3 m pre-grasp: the veil takes the target's colour, so no target and no
  # estimate, though it is in the image. The reason is the water: the front image's visibility
  # (segment.visibility, 1.8 m measured) is under perception.toml [turbidity] min_visibility_m.
  # Under that verdict the wrist colour image is not used either (0.36 m away it finds the red
  # target in 2 of 3 noise seeds, with a partial blob: colour at its limit).
  f, w, task, p, a = rendered.frames(
    "pick_redx_shallow", standoff=0.3, optics="turbid", wrist=WRIST
  )
  obs, it = perceptions(task).target(f, key="turbid")
  assert not obs["quality"]["accepted"] and not obs["visible"]
  assert obs["axis"] is None and obs["position"] is None
  assert obs["quality"]["reason"] == "too_turbid"
  assert np.sum(np.asarray(f.front_seg) == w.scene.object_geoms[0]) > 50  # it is in the image


def test_turbid_water_gives_the_too_turbid_reason(perceptions):
  # 1.0 m short of the grasp pose (the target 1.4 m from the front camera, 20 px in clear water).
  f, w, task, p, a = rendered.frames(
    "pick_redx_shallow", standoff=1.0, optics="turbid", wrist=WRIST
  )
  obs, it = perceptions(task).target(f, key="turbid_reason")
  assert obs["quality"]["reason"] == "too_turbid"
  assert it["detection"].visibility_m < vocab.data()["turbidity"]["min_visibility_m"]


# The views of this file's clear and coastal tests (pre-grasp standoff, lateral shift) and 9C ones.
VIEWS = [
  ("clear", 0.3, 0.0),
  ("clear", 1.0, 0.0),
  ("clear", 2.5, 0.0),
  ("clear", 0.3, 3.0),
  ("coastal", 0.3, 0.0),
  ("coastal", 0.5, 0.0),
  ("coastal", 1.0, 0.0),
  ("coastal", 0.3, 3.0),
  ("turbid", 0.3, 0.0),
  ("turbid", 1.0, 0.0),
]


@pytest.mark.parametrize("optics,standoff,lateral", VIEWS)
def test_visibility_tells_turbid_water_from_clear_and_coastal(optics, standoff, lateral):
  # Only 9C is under the "too_turbid" visibility. And the measure is the water's: the image's
  # contrast against the veil decays with range at a rate between the water's direct and
  # backscatter coefficients (render/optics.py, from the Jerlov tables; an independent reference),
  # fitted over the range bins from 0.7 m (past the vehicle light's near field) whose contrast is
  # over 1.5 x the threshold (clear of the noise floor).
  from aquacap_mjx.perception import segment
  from aquacap_mjx.render import load_optics

  f, w, task, p, a = rendered.frames(
    "pick_redx_shallow", standoff=standoff, lateral=lateral, optics=optics, wrist=WRIST
  )
  v = segment.visibility(np.asarray(f.rgb), np.asarray(f.front_depth))
  lim = float(vocab.data()["turbidity"]["min_visibility_m"])
  print(f"{optics} standoff {standoff} lateral {lateral}: visibility {v.range_m:.2f} m")
  assert (v.range_m < lim) == (optics == "turbid"), v.range_m
  zc = [(np.sqrt(lo * hi), c) for lo, hi, n, c in v.bins if lo >= 0.7 and c >= 1.5 * v.threshold]
  assert len(zc) >= 4, v.bins
  z, c = np.array(zc).T
  rate = -np.polyfit(z, np.log(c), 1)[0]
  o = load_optics(optics)
  print(f"  contrast decay {rate:.3f} 1/m, beta_D {o.beta_d}, beta_B {o.beta_b}")
  assert float(np.min(o.beta_d)) <= rate <= float(np.max(o.beta_b))


@pytest.mark.parametrize("lateral", [0.0, 0.15])
def test_distant_target_is_too_small(perceptions, lateral):
  # 2.5 m short of the grasp pose (about 3 m from the front camera) the 40 mm target covers 10
  # front pixels in clear water: seen, too small to confirm.
  f, w, task, p, a = rendered.frames(
    "pick_redx_shallow", standoff=2.5, lateral=lateral, optics="clear", wrist=WRIST
  )
  obs, _ = perceptions(task).target(f, key=("small", lateral))
  assert 0 < np.sum(np.asarray(f.front_seg) == w.scene.object_geoms[0]) < 12
  assert not obs["visible"] and obs["position"] is None and obs["axis"] is None
  assert obs["quality"]["reason"] == "too_small"
  # Its colour's bearing, to look closer: against the true bearing from the front camera.
  t_wf = np.asarray(f.T_world_front, np.float64)
  d, fwd = np.asarray(p)[:3] - t_wf[:3, 3], t_wf[:3, 2]
  true = np.degrees(np.arctan2(d[1], d[0]) - np.arctan2(fwd[1], fwd[0]))
  true = (true + 180.0) % 360.0 - 180.0
  assert abs(obs["quality"]["cue_bearing_deg"] - true) < 1.0, (obs["quality"], true)
  # ... its elevation (NED: z down, so up is -z) against the true one of the target's centre
  elev = np.degrees(np.arctan2(-d[2], np.hypot(d[0], d[1])))
  assert abs(obs["quality"]["cue_elevation_deg"] - elev) < 1.5, (obs["quality"], elev)
  # ... and its range, from the front depth of the clump (its near surface: the target's radius,
  # 2 cm, short of the centre), against the true range of the centre
  assert abs(obs["quality"]["cue_range_m"] - np.linalg.norm(d)) < 0.1, (obs["quality"], d)


@pytest.mark.parametrize("optics", ["clear", "coastal"])
def test_target_out_of_view_is_rejected(perceptions, optics):
  f, w, task, p, a = rendered.frames(
    "pick_redx_shallow", standoff=0.3, lateral=3.0, optics=optics, wrist=WRIST
  )
  obs, _ = perceptions(task).target(f, key=("away", optics))
  assert not obs["visible"] and obs["position"] is None
  assert obs["quality"]["reason"] == "not_in_view"


class _Backend:
  """The slice of MjxBatchBackend that PerceptionEstimates reads, over one rendered state."""

  def __init__(self, w, st):
    self.world = w
    self.wstate = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], st)
    v = np.asarray(jax.jit(w.vehicle_state_ned)(st.data))
    self._state = {"vehicle": v, "time": np.array(0.0), "gripper_opening": np.array(0.05)}

  def state(self, env):
    return dict(self._state)


def test_perception_estimates_observation_and_estimate_source():
  w, task, init, model, st = rendered.state("pick_redx_shallow", 0, 0.3)
  r = rendered.renderer(task.scene, "clear", wrist=WRIST)
  models = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], model)
  est = estimates.PerceptionEstimates(_Backend(w, st), r, task, models=models)
  assert est.name == "perception"
  obs = est.observation(0)
  assert set(obs) == {"time_s", "vehicle", "gripper", "camera", "target", "landmarks"}
  assert set(obs["target"]) >= {
    "name",
    "class",
    "colour",
    "visible",
    "confidence",
    "range_m",
    "bearing_deg",
    "position",
    "axis",
    "quality",
    "source",
  }
  assert obs["camera"] == {"front": "ok", "wrist": "ok"}
  assert "basket" in obs["landmarks"]
  p, _ = rendered.truth(w, st)
  e = est.estimate(0, "target")
  assert isinstance(e, TargetEstimate) and e.source == "perception" and e.visible
  assert np.linalg.norm(e.position - p) < 0.02
  assert obs["target"]["bearing_deg"] is not None and abs(obs["target"]["bearing_deg"]) < 30
  import json

  json.dumps(obs)  # JSON-able, no arrays
  _ = types  # (namespace kept for fixtures)


def test_too_far_for_the_depth_noise_gives_no_wrong_estimate(perceptions):
  # 1.5 m from the wrist camera (sigma 0.013 z^2 = 2.9 cm) the protrusion mask keeps 12 points
  # (measured; under min_points 40): no near-field estimate, whichever gate says so first (the
  # noise gate would: its standard error over 12 points is 8 mm, above 5 % of the 40 mm
  # diameter); the coarse front position stays, without an axis.
  f, w, task, p, a = _at_range("pick_redx_shallow", 1.5, optics="clear")
  obs, _ = perceptions(task).target(f, key="far")
  assert obs["axis"] is None and not obs["quality"]["accepted"]
  print("1.5 m:", obs["quality"], obs["visible"])
  assert obs["quality"]["reason"] in ("too_noisy", "too_small", "too_few_points")
  if obs["position"] is not None:
    assert np.linalg.norm(np.asarray(obs["position"]) - p) < 0.05  # the front camera's estimate


def test_observe_batch_matches_the_per_env_path():
  w, task, init, model, st = rendered.state("pick_redx_shallow", 0, 0.3)
  r = rendered.renderer(task.scene, "clear", wrist=WRIST)
  b = _Backend(w, st)
  b.wstate = jax.tree_util.tree_map(lambda a: np.stack([np.asarray(a)] * 2), st)
  models = jax.tree_util.tree_map(lambda a: np.stack([np.asarray(a)] * 2), model)
  est = estimates.PerceptionEstimates(b, r, task, models=models)
  out = est.observe_batch()
  p, a = rendered.truth(w, st)
  assert len(out) == 2
  for t in out:
    assert t["quality"]["accepted"], t["quality"]
    assert np.linalg.norm(np.asarray(t["position"]) - p) < 0.02


@pytest.mark.parametrize("standoff", [0.3, 0.5])
def test_red_in_coastal_water_is_found_to_about_1m(perceptions, standoff):
  # Jerlov 3C (the shallow scene's own water): red fades first. 0.3 / 0.5 m standoffs put the
  # target 0.71 / 0.91 m from the front camera (balanced median S 93 / 77 >= sat_min 65).
  f, w, task, p, a = rendered.frames(
    "pick_redx_shallow", standoff=standoff, optics="coastal", wrist=WRIST
  )
  obs, _ = perceptions(task).target(f, key=("coastal", standoff))
  assert obs["visible"] and obs["quality"]["accepted"], obs["quality"]
  pos, ax = _errors(obs, p, a)
  assert pos < 0.02 and ax < 5.0, (pos, ax)


def test_red_in_coastal_water_beyond_its_colour_range_gives_no_estimate(perceptions):
  # The measured limit: 1.0 m standoff, 1.4 m from the front camera, median S 45 after white
  # balance (hue 162): the colour test no longer finds it, and nothing wrong is reported.
  f, w, task, p, a = rendered.frames(
    "pick_redx_shallow", standoff=1.0, optics="coastal", wrist=WRIST
  )
  obs, _ = perceptions(task).target(f, key=("coastal", 1.0))
  assert not obs["quality"]["accepted"] and obs["axis"] is None
  assert obs["position"] is None or np.linalg.norm(np.asarray(obs["position"]) - p) < 0.05


# align_with_target's top-grasp arm pose (robot/manipulation.py TOP_GRASP_FRD: E, D, C, B).
TOP_ARM_Q = {"alpha_e": np.pi, "alpha_d": 0.25, "alpha_c": 3.35, "alpha_b": 2.094}


def _top_view_frames(task_id: str, height: float, optics: str, seed: int = 0):
  """(Frames, task, true position, true axis) with the arm hanging down in the top-grasp pose,
  the vehicle headed along the lying target's axis and the grasp centre `height` m straight above
  the target's centre (placed by MuJoCo forward kinematics, world frame NWU -> NED by hand)."""
  import math

  import mujoco

  from aquacap_mjx.sim import scene
  from aquacap_mjx.tasks import suite

  task = suite.get_task(task_id)
  init = suite.trial_init(task, 0)
  w = rendered.world(task.scene)
  model, _, qpos0 = suite.apply_trial(w, init)
  p, a = rendered.truth(w, suite.reset_trial(w, init, qpos0))
  yaw = math.degrees(math.atan2(a[1], a[0]))
  m = w.mj_model

  def qpos_at(v_ned):
    q = np.array(scene.initial_qpos(w.scene, init.objects, tuple(v_ned), yaw), np.float64)
    for name, val in TOP_ARM_Q.items():
      q[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = val
    return q

  v0 = p - np.array([0.0, 0.0, 0.6])
  d = mujoco.MjData(m)
  d.qpos[:] = qpos_at(v0)
  mujoco.mj_kinematics(m, d)
  g = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "grasp_center")]
  g_ned = np.array([g[0], -g[1], -g[2]])
  v = p + np.array([0.0, 0.0, -height]) - (g_ned - v0)
  st = suite.reset_trial(w, init, qpos_at(v))
  f = jax.device_get(rendered.renderer(task.scene, optics, wrist=WRIST).render(
    st.data, jax.random.PRNGKey(seed), model))  # fmt: skip
  return f, task, p, a


@pytest.mark.parametrize(("task_id", "optics"), [("pick_pipe0_shallow", "coastal"),
                                                 ("pick_pipe0_factory", "clear")])  # fmt: skip
def test_the_wrist_camera_fits_a_lying_pipe_from_the_top_pregrasp_height(
  perceptions, task_id, optics
):
  # align_with_target stops TOP_PREGRASP above a lying target before it descends, so that the
  # wrist camera (51 mm behind the grasp centre) has the pipe beyond perception's 0.15 m near
  # limit and can re-fit it there. From PREGRASP (0.08 m) the trials' logs read too_few_points.
  from aquacap_mjx.robot import manipulation

  f, task, p, a = _top_view_frames(task_id, manipulation.TOP_PREGRASP, optics)
  obs, _ = perceptions(task).target(f, key=("top", task_id))
  assert obs["quality"]["accepted"], obs["quality"]
  pos, ax = _errors(obs, p, a)
  print(f"{task_id} from {manipulation.TOP_PREGRASP} m above: {pos * 100:.2f} cm, {ax:.2f} deg")
  assert pos < 0.02 and ax < 5.0, (pos, ax)
  f, task, p, a = _top_view_frames(task_id, manipulation.PREGRASP, optics)
  obs, _ = perceptions(task).target(f, key=("top-low", task_id))
  print(f"{task_id} from {manipulation.PREGRASP} m above: {obs['quality']}")


def _shallow_view(task_id: str, vehicle_ned, yaw_deg: float):
  """(Frames, world) of a Shallow task's trial 0 with the vehicle at vehicle_ned heading yaw_deg,
  rendered in the scene's own water."""
  from aquacap_mjx.sim import scene
  from aquacap_mjx.tasks import suite

  task = suite.get_task(task_id)
  init = suite.trial_init(task, 0)
  w = rendered.world(task.scene)
  model, _, _ = suite.apply_trial(w, init)
  st = suite.reset_trial(w, init, scene.initial_qpos(w.scene, init.objects, vehicle_ned, yaw_deg))
  r = rendered.renderer(task.scene, None)
  return jax.device_get(r.render(st.data, jax.random.PRNGKey(0), model)), w


def _shallow_perception(instruction: str) -> estimates.Perception:
  w = rendered.world("shallow")
  lms = estimates.landmarks_for_scene(w.scene.config, "shallow")
  return estimates.Perception(instruction, landmarks=lms)


@pytest.mark.parametrize(
  ("range_m", "from_deg", "altitude_m"),
  [(1.5, 0.0, 0.6), (3.0, 100.0, 0.6), (5.0, 250.0, 0.6), (8.0, 130.0, 1.2), (3.0, -50.0, 1.2)],
)
def test_the_basket_is_found_by_its_rim_in_shallow_water(range_m, from_deg, altitude_m):
  # The rim has the sand's colour after this water and white balance (agent_results.md sample 2),
  # so a colour mask finds nothing; its shape in the front depth does. From 1.2 m above the floor
  # (the heuristic's DEST_SEARCH_ALTITUDE_M) it is found from 3 m to 8 m, the farthest a transfer
  # trial's grasp site lies from it. Truth: the scene's basket landmark (its centre, 5 cm above
  # the floor on the 3 m floor).
  import math

  b = np.asarray(rendered.world("shallow").scene.landmarks["basket"], np.float64)
  a = math.radians(from_deg)
  v = (b[0] - range_m * math.cos(a), b[1] - range_m * math.sin(a), 3.0 - altitude_m)
  f, _ = _shallow_view("transfer_red_shallow", v, from_deg)
  out = _shallow_perception("Transfer the red object to the basket").landmarks(f)["basket"]
  assert out["visible"], out
  assert np.linalg.norm(np.asarray(out["position"])[:2] - b[:2]) < 0.15, (out["position"], b)
  assert abs(out["range_m"] - range_m) < 0.5


def test_the_basket_is_neither_a_rock_nor_the_orange_pipe():
  per = _shallow_perception("Pick up the orange pipe")
  b = np.asarray(rendered.world("shallow").scene.landmarks["basket"], np.float64)
  # A rock 3 m ahead (scenes.toml: the rock at north -2.5, east 2.0), the basket behind the vehicle.
  f, _ = _shallow_view("transfer_red_shallow", (0.5, 2.0, 2.4), 180.0)
  assert not per.landmarks(f)["basket"]["visible"]
  # The pick task's start view: the orange pipe on the floor ahead, the basket 3.9 m from it and in
  # view. The basket found is the basket (the colour test found nothing here).
  f, _, _, pipe, _ = rendered.frames("pick_pipe0_shallow", standoff=None, optics=None)
  seen = per.landmarks(f)["basket"]
  assert seen["visible"] and np.linalg.norm(np.asarray(seen["position"])[:2] - b[:2]) < 0.15, seen
  # Closer, with the pipe filling the view and the basket out of it: no basket.
  f, _, _, _, _ = rendered.frames("pick_pipe0_shallow", standoff=0.6, optics=None)
  assert not per.landmarks(f)["basket"]["visible"]
  assert np.linalg.norm(pipe[:2] - b[:2]) > 3.0
