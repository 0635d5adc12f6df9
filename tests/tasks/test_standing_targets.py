"""Standing grasp targets stay standing in their scenes' currents.

A uniform (or bottom-ballasted) cylinder of net weight W, length L and diameter d standing on end in
a current v tips about its downstream edge when the broadside drag 0.5 rho Cd d L v^2, acting at
L/2, beats W acting at d/2 from that edge: v_tip = sqrt(W / (0.5 rho Cd L^2)) (d cancels). The
hand formula is checked against the task data (every standing target of the paper suite tips only
above 1.5x its scene's strongest mean current), and against the simulator for pipe1 (it stands at
0.9 v_tip and tips at 1.1 v_tip in a steady current without the vehicle's wash).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from aquacap_mjx.sim import scene
from aquacap_mjx.tasks import suite

ROOT = Path(__file__).resolve().parents[2]
RHO, G = 1000.0, 9.81  # models/params/water.toml


def _cd_crossflow() -> float:
  with (ROOT / "models/params/objects.toml").open("rb") as f:
    return float(tomllib.load(f)["coefficients"]["cd_crossflow"])


def _v_tip(t: suite.ObjectClass) -> float:
  displaced = RHO * math.pi * (t.diameter / 2.0) ** 2 * t.length
  w = (t.mass - displaced) * G
  assert w > 0, f"{t.key} floats"
  return math.sqrt(w / (0.5 * RHO * _cd_crossflow() * t.length**2))


def _standing_tasks():
  return [t for t in suite.suite("paper") if t.target is not None and t.target.pose == "standing"]


def test_hand_formula_on_the_red_target():
  # objects.toml's own worked numbers: 0.50 kg, 0.15 m x 40 mm, W = 3.06 N, v_tip = 0.47 m/s.
  red = suite.get_task("pick_red_shallow").target
  assert _v_tip(red) == pytest.approx(math.sqrt(3.0597 / (0.5 * 1000 * 1.2 * 0.15**2)), rel=1e-3)
  assert _v_tip(red) == pytest.approx(0.476, abs=0.002)


@pytest.mark.parametrize("task", _standing_tasks(), ids=lambda t: t.id)
def test_standing_targets_tip_only_well_above_the_scene_current(task):
  hi = scene.get_scene(task.scene).water.current_speed[1]
  assert _v_tip(task.target) >= 1.5 * hi, (task.id, _v_tip(task.target), hi)
  for d in task.distractors:
    if d.pose == "standing":
      assert _v_tip(d) >= 1.5 * hi, (task.id, d.key)


def _tilt_after(task_id: str, speeds: list[float], seconds: float) -> np.ndarray:
  """(len(speeds),) degrees from vertical of the task's target after `seconds` in a steady current
  of each speed (north), no wash, no current noise, trial 0's placement."""
  import jax
  import jax.numpy as jp
  import mujoco

  from aquacap_mjx.sim import world as world_lib

  t = suite.get_task(task_id)
  w = world_lib.World(t.scene, world_lib.WorldConfig(wash=False, current_noise=False))
  init = suite.trial_init(t, 0)
  m, hm, qpos = suite.apply_trial(w, init)
  ws0 = suite.reset_trial(w, init, qpos)
  slot = [o.name for o in w.scene.config.objects].index("target")
  body = w.scene.object_bodies[slot]
  n = int(round(seconds / w.config.control_dt))

  def run(v):
    cur = jp.stack([v, 0.0 * v, 0.0 * v]).astype(jp.float32)  # MuJoCo world NWU: north
    ws = ws0.replace(current=cur, current_mean=cur)
    ws = jax.lax.fori_loop(
      0, n, lambda _, s: suite.step_with_model(w, m, hm, s, w.zero_action()), ws
    )
    return ws.data.xquat[body]

  quats = np.asarray(jax.jit(jax.vmap(run))(jp.asarray(speeds, jp.float32)), np.float64)
  out = []
  for q in quats:
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, q)
    out.append(math.degrees(math.acos(min(1.0, abs(r[8])))))
  return np.asarray(out)


@pytest.mark.slow
def test_pipe1_stands_below_and_tips_above_the_hand_computed_speed():
  task = suite.get_task("pick_pipe1_shallow")
  v = _v_tip(task.target)
  tilt = _tilt_after(task.id, [0.3, 0.9 * v, 1.1 * v], 8.0)
  assert tilt[0] < 2.0 and tilt[1] < 2.0, tilt  # the Shallow scene's strongest mean current, 0.9x
  assert tilt[2] > 60.0, tilt  # lying (90 deg) or on its way
