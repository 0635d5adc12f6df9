"""Scene families: they compile, MJX accepts them, their static world is primitives with few
explicit pairs, one step runs on each, objects rest (or move) as they should, and a task's variation
changes model leaves without recompiling the step."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from aquacap_mjx.sim import frames, params, scene, world
from aquacap_mjx.tasks import suite

FAMILIES = sorted(scene.FAMILIES)
PRIMITIVES = {int(t) for t in scene.GEOM_TYPES.values()}
# A resting object drifts by contact softness and float32 only: 2 mm over 0.2 s (objects.toml
# targets weigh 0.26-2.2 N net; the floor's solref 0.02 s settles them within a millimetre).
REST_TOL = 2e-3


@pytest.fixture(scope="module")
def compiled():
  return {n: scene.build(scene.scene_family(n)) for n in FAMILIES}


_WORLDS: dict[str, world.World] = {}
_STEPS: dict[str, object] = {}


def _world(name: str) -> world.World:
  """One World per family per session, with its step jitted with the model as an argument."""
  if name not in _WORLDS:
    _WORLDS[name] = world.World(name, world.WorldConfig(current_noise=False))
    w = _WORLDS[name]
    _STEPS[name] = jax.jit(lambda m, hm, s, a, w=w: suite.step_with_model(w, m, hm, s, a))
  return _WORLDS[name]


def _steps(name: str, m, hm, state, n: int):
  w, step = _WORLDS[name], _STEPS[name]
  a = suite.commit(w.zero_action())
  for _ in range(n):
    state = step(m, hm, state, a)
  return state


# -- structure (no MJX compile) --------------------------------------------------------------------


@pytest.mark.parametrize("name", FAMILIES)
def test_family_compiles_and_mjx_accepts_it(compiled, name):
  sc = compiled[name]
  m = sc.mj_model
  mjx.put_model(m)  # raises on unsupported pairs (box-cylinder, ...)
  assert set(np.unique(m.geom_type).tolist()) <= PRIMITIVES  # no meshes, no heightfields
  # Static structures are worldbody geoms (no joint); only the robot, the slots and the boat move.
  for g in sc.config.statics:
    assert m.geom_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g.name)] == 0
  assert m.njnt == (1 + 6 if sc.config.arm else 1) + len(sc.config.objects)
  # Explicit pairs only, and few of them: nothing collides through contype/conaffinity.
  assert not np.any(m.geom_contype & m.geom_conaffinity)
  assert 0 < m.npair <= 25
  for i in range(m.npair):
    t1, t2 = m.geom_type[m.pair_geom1[i]], m.geom_type[m.pair_geom2[i]]
    assert (
      frozenset({mujoco.mjtGeom(t1).name[7:].lower(), mujoco.mjtGeom(t2).name[7:].lower()})
      in scene._MJX_PAIRS
    )


def test_family_contents(compiled):
  c = {n: compiled[n].config for n in FAMILIES}
  lm = {n: set(compiled[n].landmarks) for n in FAMILIES}
  assert {"charge_station_dock", "pool_pipe_start"} <= lm["pool"]
  assert {"water_tower", "sea_pipe_start"} <= lm["sea"] and c["sea"].boat is not None
  assert compiled["sea"].boat_mocap == 0 and compiled["sea"].mj_model.nmocap == 1
  assert (
    "basket" in lm["shallow"] and "wreck" in lm["ancient_wreck"] and "wreck" in lm["modern_wreck"]
  )
  for n in ("shallow", "factory"):  # grasp families: a target slot and two distractor slots
    assert [o.name for o in c[n].objects] == [scene.TARGET_SLOT, *scene.DISTRACTOR_SLOTS]
    assert c[n].gripper_floor
  for n in ("pool", "sea", "ancient_wreck", "modern_wreck"):
    assert not c[n].objects and c[n].hull_proxy_radius > 0
  # The vehicle can hit the pool walls and the structures it navigates around.
  pool_hits = {g.name for g in c["pool"].statics if "vehicle" in g.hits}
  assert {"wall_north", "wall_south", "wall_east", "wall_west", "station_platform"} <= pool_hits
  # The basket rims collide with the target slot (capsule-cylinder) and sit around its landmark.
  rims = [g for g in c["shallow"].statics if g.name.startswith("basket_rim")]
  assert len(rims) == 4 and all(g.type == "capsule" and "target" in g.hits for g in rims)


def test_scene_water_data():
  jerlov = scene.scene_data()["jerlov"]
  for n in FAMILIES:
    w = scene.scene_water(n)
    assert w.jerlov in jerlov and w.kd == tuple(jerlov[w.jerlov]) and len(w.kd) == 4
    assert 0 <= w.current_speed[0] <= w.current_speed[1] <= 0.5  # reference/bluerov2.md: sea <= 0.5
    assert w.source
  assert scene.scene_water("pool").current_speed == (0.05, 0.15)  # reference/bluerov2.md pool tests
  assert scene.scene_water("pool").jerlov == "I"
  assert scene.scene_water("shallow").jerlov.endswith("C") and scene.scene_water(
    "sea"
  ).jerlov.endswith("C")
  assert scene.scene_data()["jerlov"]["3C"] == [0.39, 0.19, 0.33, 0.46]  # reference/bluerov2.md


def test_unsupported_pair_is_refused():
  cfg = scene.shallow()
  bad = scene.prim("crate", "box", (0.2, 0.2, 0.2), (5.0, 5.0, 2.8), hits=("target",))
  with pytest.raises(ValueError, match="MJX has no cylinder-box collision"):
    scene.build(dataclasses.replace(cfg, statics=cfg.statics + (bad,)))


def test_static_geometry_frames():
  # A segment's capsule spans its end points; prim's NED rotation lands on MuJoCo's NWU axes.
  g = scene.segment("s", "capsule", 0.1, (1.0, 2.0, 3.0), (1.0, 4.0, 3.0))
  r = np.zeros(9)
  mujoco.mju_quat2Mat(r, np.asarray(g.quat))
  axis = r.reshape(3, 3)[:, 2]
  np.testing.assert_allclose(np.abs(axis), [0, 1, 0], atol=1e-12)  # east = -y NWU
  np.testing.assert_allclose(g.pos, [1.0, -3.0, -3.0])
  assert g.size[1] == pytest.approx(1.0)
  b = scene.prim("b", "box", (2.0, 1.0, 0.5), (0.0, 0.0, 1.0), scene.rot_ned(0, 0, 90.0))
  mujoco.mju_quat2Mat(r, np.asarray(b.quat))
  # Heading 90 deg (east): the box's long local x axis points east, NWU -y.
  np.testing.assert_allclose(r.reshape(3, 3)[:, 0], [0, -1, 0], atol=1e-12)


def test_coverage_points():
  for tid, n_min in (
    ("inspect_pipe_pool", 200),
    ("inspect_pipe_sea", 200),
    ("scan_ship_ancient", 40),
    ("scan_ship_modern", 80),
  ):
    t = suite.get_task(tid)
    p, n = suite.coverage_samples(t)
    floor = scene.scene_family(t.scene).floor_depth
    assert len(p) >= n_min
    assert np.all(p[:, 2] < floor - 0.049)  # nothing buried
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    assert np.all(
      n[:, 2] <= math.sin(math.radians(30.0)) + 1e-9
    )  # never facing more than 30 deg down
  # Pipe samples lie on the upper half of the pipe surface: crown and +-60 deg.
  p, n = suite.coverage_samples("inspect_pipe_pool")
  assert np.all(-n[:, 2] >= math.cos(math.radians(60.0)) - 1e-9)


def test_boat_pose_is_jax_and_heads_along_its_velocity():
  path = scene.BoatPath.make(
    center_ne=(1.0, -2.0),
    amplitude_ne=(8.0, 5.0),
    omega_ne=(0.03, 0.03),
    phase_ne=(0.0, math.pi / 2),
  )
  ts = jp.linspace(0.0, 200.0, 401)
  pose = jax.jit(jax.vmap(scene.boat_pose, in_axes=(0, None)))
  pos, _ = pose(ts, path)
  _, yaw_mid = pose(0.5 * (ts[1:] + ts[:-1]), path)
  pos, yaw_mid = np.asarray(pos), np.asarray(yaw_mid)
  assert np.all(pos[:, 2] == 0.0)  # on the surface
  np.testing.assert_allclose(pos[0, :2], [1.0, -2.0 + 5.0], atol=1e-5)
  d = np.diff(pos[:, :2], axis=0)
  err = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - yaw_mid)))  # wrapped to (-pi, pi]
  assert np.max(np.abs(err)) < 1e-3
  still = scene.BoatPath.make(center_ne=(3.0, 4.0), yaw0=0.7)
  p, y = scene.boat_pose(5.0, still)
  np.testing.assert_allclose(np.asarray(p), [3.0, 4.0, 0.0])
  assert float(y) == pytest.approx(0.7)


def test_variation_changes_leaves_and_keeps_structure(compiled):
  sc = compiled["shallow"]
  red = suite.trial_init("pick_red_shallow", 0)
  pipe = suite.trial_init("pick_pipe0_shallow", 0)
  m0 = mjx.put_model(sc.mj_model)
  la, lb = scene.variation_leaves(sc, red.objects), scene.variation_leaves(sc, pipe.objects)
  ma, mb = scene.vary_mjx_model(m0, la), scene.vary_mjx_model(m0, lb)
  assert jax.tree_util.tree_structure(ma) == jax.tree_util.tree_structure(m0)
  assert jax.tree_util.tree_structure(mb) == jax.tree_util.tree_structure(m0)
  g, b = sc.object_geoms[0], sc.object_bodies[0]
  np.testing.assert_allclose(np.asarray(ma.geom_size[g, :2]), [0.02, 0.075], rtol=1e-6)
  np.testing.assert_allclose(
    np.asarray(mb.geom_size[g, :2]), [0.02, 0.15], rtol=1e-6
  )  # objects.toml pipe
  assert float(mb.body_mass[b]) == pytest.approx(0.60) and float(ma.body_mass[b]) == pytest.approx(
    0.50  # objects.toml [objects.target]
  )
  # A re-put varied MuJoCo model has exactly the static fields of the compiled one: no recompile.
  mv = mjx.put_model(scene.vary_mj_model(sc, pipe.objects))
  assert jax.tree_util.tree_structure(mv) == jax.tree_util.tree_structure(m0)
  for k in scene.VARIED_MODEL_FIELDS:
    np.testing.assert_allclose(
      np.asarray(getattr(mv, k)), np.asarray(getattr(mb, k)), rtol=1e-6, atol=1e-7
    )
  # Derived constants follow the mass (mj_setConst), as MuJoCo's compiler would give them.
  direct = dataclasses.replace(
    sc.config,
    objects=tuple(
      dataclasses.replace(o, kind="pipe") if o.name == scene.TARGET_SLOT else o
      for o in sc.config.objects
    ),
  )
  mc = scene.build(direct).mj_model
  np.testing.assert_allclose(lb["body_invweight0"][b], mc.body_invweight0[b], rtol=1e-6)
  # Parked slots: transparent, out of the water model.
  assert la["geom_rgba"][sc.object_geoms[1], 3] == 0.0
  hb = scene.varied_hydro_bodies(sc, red.objects)
  assert hb[-1].volume == 0.0 and not np.any(hb[-1].added_mass)


# -- stepping (compiles one MJX step per family: slow on two cores) --------------------------------


def _rest_check(name: str, task_id: str):
  w = _world(name)
  init = suite.trial_init(task_id, 0)
  m, hm, qpos = suite.apply_trial(w, init)
  s0 = suite.reset_trial(w, init, qpos)
  s = _steps(name, m, hm, s0, 10)
  assert not bool(s.faulted)
  for i, o in enumerate(init.objects):
    b = w.scene.object_bodies[i]
    moved = np.linalg.norm(
      np.asarray(s.data.xpos[b])
      - frames.F
      @ np.asarray(
        o.pos_ned if o.active else scene.park_position_ned(i, w.scene.config.floor_depth, o)
      )
    )
    assert moved < REST_TOL, (o.name, moved)
  return w, m, hm, s


@pytest.mark.slow
def test_shallow_step_objects_rest_and_tasks_do_not_recompile():
  name = "shallow"
  w, m, hm, s = _rest_check(name, "pick_redx_shallow")
  step = _STEPS[name]
  size0 = step._cache_size()
  # Another task of the family (a lying pipe, distractors parked): new leaves, the same executable.
  init = suite.trial_init("pick_pipe0_shallow", 3)
  m2, hm2, q2 = suite.apply_trial(w, init)
  s2 = _steps(name, m2, hm2, suite.reset_trial(w, init, q2), 10)
  assert step._cache_size() == size0 == 1
  assert not bool(s2.faulted)
  g = w.scene.object_geoms[0]
  assert float(m2.geom_size[g, 1]) == pytest.approx(0.15) and float(
    m.geom_size[g, 1]
  ) == pytest.approx(0.075)
  tgt = np.asarray(s2.data.xpos[w.scene.object_bodies[0]])
  np.testing.assert_allclose(tgt, frames.F @ np.asarray(init.objects[0].pos_ned), atol=REST_TOL)


@pytest.mark.slow
def test_factory_step_target_rests():
  _rest_check("factory", "pick_pipe1_factory")


@pytest.mark.slow
def test_pool_step_and_the_walls_hold_the_vehicle():
  name = "pool"
  w = _world(name)
  init = suite.trial_init("goto_charge_station", 0)
  m, hm, _ = suite.apply_trial(w, init)
  # 5 cm into the north wall (hull proxy radius 0.30 m): the wall pushes the vehicle back south.
  q = scene.initial_qpos(w.scene, (), (10.0 - scene.HULL_PROXY_RADIUS + 0.05, 0.0, 2.0), 0.0)
  s = _steps(name, m, hm, suite.reset_trial(w, init, q), 10)
  assert not bool(s.faulted)
  x = float(s.data.qpos[0])
  assert x < 10.0 - scene.HULL_PROXY_RADIUS + 0.05 - 1e-3


@pytest.mark.slow
def test_sea_step_and_the_boat_follows_its_path():
  name = "sea"
  w = _world(name)
  init = suite.trial_init("follow_boat", 0)
  m, hm, q = suite.apply_trial(w, init)
  s = suite.reset_trial(w, init, q)
  path, dt, mid = init.boat(), w.config.control_dt, w.scene.boat_mocap
  for k in range(3):
    pos, yaw = scene.boat_pose(k * dt, path)
    s = s.replace(data=scene.set_mocap_pose(s.data, mid, pos, yaw))
    s = _steps(name, m, hm, s, 1)
  assert not bool(s.faulted)
  bid = w.scene.body_id("boat")
  pos, _ = scene.boat_pose(2 * dt, path)
  np.testing.assert_allclose(np.asarray(s.data.xpos[bid]), frames.F @ np.asarray(pos), atol=1e-4)
  # The vehicle starts behind the boat, within the tracking criterion's mean distance.
  v = np.asarray(init.vehicle_pos_ned)
  p0, _ = scene.boat_pose(0.0, path)
  assert np.linalg.norm(v[:2] - np.asarray(p0)[:2]) == pytest.approx(3.0, abs=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ancient_wreck", "modern_wreck"])
def test_wreck_step_runs(name):
  w = _world(name)
  tid = {"ancient_wreck": "scan_ship_ancient", "modern_wreck": "scan_ship_modern"}[name]
  init = suite.trial_init(tid, 0)
  m, hm, q = suite.apply_trial(w, init)
  s = _steps(name, m, hm, suite.reset_trial(w, init, q), 2)
  assert not bool(s.faulted)
  assert np.all(np.isfinite(np.asarray(s.data.qpos)))


def test_hydro_of_slots_matches_objects_toml():
  # The target slot in water with the pipe kind carries exactly the pipe's hydrodynamics.
  sc = scene.build(scene.scene_family("factory"))
  init = suite.trial_init("pick_pipe0_factory", 0)
  hb = scene.varied_hydro_bodies(sc, init.objects)
  i = sc.hydro_body_names.index(scene.TARGET_SLOT)
  ref = params.free_object("pipe")
  assert hb[i].volume == pytest.approx(ref.volume)
  np.testing.assert_allclose(hb[i].added_mass, ref.added_mass)
