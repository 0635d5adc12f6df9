"""Objects on the floor: the rolling friction of the floor-object pairs (scene.FLOOR_OBJECT_CONDIM,
FLOOR_OBJECT_FRICTION) slows a lying pipe pushed sideways, where the sliding-only contact (condim 3)
lets it roll away (MuJoCo C, same compiled model with the pair's condim switched)."""

from __future__ import annotations

import copy

import mujoco
import pytest

from aquacap_mjx.sim import scene


@pytest.fixture(scope="module")
def pipe_scene():
  cfg = scene.SceneConfig(
    name="roll",
    vehicle=False,
    floor_depth=1.0,
    objects=(scene.ObjectSpec(name="target", kind="pipe", axis="y", pos_ned=(0.0, 0.0, 0.98)),),
  )
  return scene.build(cfg)


def _pushed(sc, model, force: float) -> float:
  """m moved across its axis in 2 s of a horizontal force at the centre, after 1 s of rest."""
  b = sc.object_bodies[0]
  d = mujoco.MjData(model)
  d.qpos[:] = sc.home_qpos
  mujoco.mj_forward(model, d)
  for _ in range(500):
    mujoco.mj_step(model, d)
  x0 = float(d.xpos[b][0])
  for _ in range(1000):
    d.xfrc_applied[b, :3] = [force, 0.0, 0.0]
    mujoco.mj_step(model, d)
  return float(d.xpos[b][0]) - x0


def test_floor_pairs_of_objects_have_rolling_friction(pipe_scene):
  m = pipe_scene.mj_model
  (i,) = [k for k in range(m.npair) if m.pair_geom2[k] == pipe_scene.object_geoms[0]]
  assert m.pair_dim[i] == scene.FLOOR_OBJECT_CONDIM == 6
  assert list(m.pair_friction[i]) == pytest.approx(scene.FLOOR_OBJECT_FRICTION)


@pytest.mark.parametrize("force", [0.1, 0.3])
def test_a_pushed_lying_pipe_rolls_far_less(pipe_scene, force):
  """0.1-0.3 N: the broadside drag 7.2 v^2 N of a 0.12-0.2 m/s current on pipe0 (d 0.04, L 0.3)."""
  sliding_only = copy.deepcopy(pipe_scene.mj_model)
  sliding_only.pair_dim[:] = 3
  rolled = _pushed(pipe_scene, pipe_scene.mj_model, force)
  free = _pushed(pipe_scene, sliding_only, force)
  print(
    f"\n{force} N for 2 s: {rolled * 1000:.1f} mm with rolling friction, {free * 1000:.0f} free"
  )
  assert free > 20 * rolled > 0
  assert rolled < 0.011
