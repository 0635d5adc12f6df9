"""The task suite against the seed's Table I (typed in here from the paper, not read from the TOML),
the X tasks' distractors, deterministic and distinct trials, initial states that do what the
protocol says (facing the target, outside the goal, behind the boat), and clear load errors."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import jax
import jax.numpy as jp
import numpy as np
import pytest

from aquacap_mjx.sim import scene
from aquacap_mjx.tasks import grading, suite

# AquaCap Table I (trials, time limit s); the 12 grasp tasks share 480 trials at 600 s.
TABLE_I = {
  "goto_charge_station": (40, 180.0),
  "goto_water_tower": (40, 180.0),
  "inspect_pipe_pool": (20, 450.0),
  "inspect_pipe_sea": (20, 360.0),
  "scan_ship_ancient": (20, 270.0),
  "scan_ship_modern": (20, 270.0),
  **{
    f"pick_{o}_{s}": (40, 600.0)
    for s in ("shallow", "factory")
    for o in ("red", "blue", "pipe0", "pipe1", "redx", "bluex")
  },
  "transfer_red_shallow": (40, 900.0),
  "follow_boat": (20, 270.0),
}
FAMILY_COUNTS = {"navigation": 6, "grasping": 12, "transporting": 1, "tracking": 1}


def test_twenty_tasks_seven_hundred_trials_and_table_i_limits():
  tasks = suite.suite("paper")
  assert len(tasks) == 20 == len(suite.TASKS)
  assert sum(t.trials for t in tasks) == 700
  assert {t.id: (t.trials, t.time_limit_s) for t in tasks} == TABLE_I
  assert sum(t.trials for t in tasks if t.family == "grasping") == 480
  counts = {f: sum(t.family == f for t in tasks) for f in FAMILY_COUNTS}
  assert counts == FAMILY_COUNTS
  for t in tasks:
    assert t.scene in scene.FAMILIES and t.instruction


def test_grasp_tasks_and_their_objects():
  g = {t.id: t for t in suite.TASKS.values() if t.family == "grasping"}
  for s in ("shallow", "factory"):
    assert g[f"pick_red_{s}"].target.color == "red" and g[f"pick_blue_{s}"].target.color == "blue"
    assert g[f"pick_pipe0_{s}"].target.category == g[f"pick_pipe1_{s}"].target.category == "pipe"
    assert g[f"pick_pipe0_{s}"].instruction == "Pick up the pipe"
    assert (
      g[f"pick_redx_{s}"].instruction == g[f"pick_red_{s}"].instruction == "Pick up the red object"
    )
    p0, p1 = g[f"pick_pipe0_{s}"].target, g[f"pick_pipe1_{s}"].target
    assert (p0.pose, p0.length, p0.diameter) != (p1.pose, p1.length, p1.diameter)
    for o in (p0, p1):  # the Hand-E opens 50 mm
      assert o.diameter < 0.05
  for tid, t in g.items():
    if tid.startswith(("pick_redx", "pick_bluex")):
      assert len(t.distractors) >= 1
      for d in t.distractors:  # same category, other colours
        assert d.category == t.target.category and d.object == t.target.object
        assert d.color != t.target.color
      assert len({d.color for d in t.distractors}) == len(t.distractors)
    else:
      assert t.distractors == ()


def test_trials_are_deterministic_and_distinct():
  seeds = set()
  for t in suite.TASKS.values():
    inits = [suite.trial_init(t, i) for i in range(t.trials)]
    assert suite.trial_init(t.id, 1) == inits[1]  # by id or spec, same result
    seeds |= {x.seed for x in inits}
    starts = {x.vehicle_pos_ned + (x.vehicle_yaw_deg,) + x.current_mean_ned for x in inits}
    assert len(starts) == t.trials  # every trial differs (grasp: same pose, other current)
  assert len(seeds) == 700
  with pytest.raises(IndexError):
    suite.trial_init("follow_boat", 20)


def _bearing_deg(init: suite.TrialInit, p_ned) -> float:
  d = np.asarray(p_ned)[:2] - np.asarray(init.vehicle_pos_ned)[:2]
  b = math.degrees(math.atan2(d[1], d[0])) - init.vehicle_yaw_deg
  return (b + 180.0) % 360.0 - 180.0


@pytest.mark.parametrize(
  "tid", ["pick_red_shallow", "pick_pipe0_factory", "pick_bluex_factory", "transfer_red_shallow"]
)
def test_grasp_starts_face_the_target_on_the_floor(tid):
  t = suite.get_task(tid)
  floor = scene.scene_family(t.scene).floor_depth
  poses = set()
  for i in range(t.trials):
    x = suite.trial_init(t, i)
    tgt = x.objects[0]
    assert tgt.name == scene.TARGET_SLOT and tgt.active and tgt.color == t.target.color
    assert abs(_bearing_deg(x, tgt.pos_ned)) <= 10.0 + 1e-9  # facing the target
    rest = (t.target.length if t.target.pose == "standing" else t.target.diameter) / 2
    assert floor - tgt.pos_ned[2] == pytest.approx(rest, abs=1e-3)  # resting on the floor
    alt = floor - x.vehicle_pos_ned[2]
    rng = float(np.linalg.norm(np.asarray(tgt.pos_ned[:2]) - np.asarray(x.vehicle_pos_ned[:2])))
    assert 0.5 <= alt <= 0.8 and 1.2 - 1e-9 <= rng <= 1.8 + 1e-9
    # In the front camera's view: below the axis by less than the half fovy (32 deg).
    assert math.degrees(math.atan2(tgt.pos_ned[2] - x.vehicle_pos_ned[2], rng - 0.18)) < 30.0
    active = [o for o in x.objects if o.active]
    assert len(active) == 1 + len(t.distractors)
    for d in active[1:]:
      assert d.color != tgt.color and d.kind == tgt.kind
      assert np.linalg.norm(np.subtract(d.pos_ned, tgt.pos_ned)) >= 0.3
      assert abs(_bearing_deg(x, d.pos_ned)) < 30.0
    poses.add(x.pose_index)
    if t.family == "transporting":
      assert np.linalg.norm(np.subtract(tgt.pos_ned[:2], x.destination_ned[:2])) >= 3.0
  if t.family == "grasping":
    assert poses == set(range(len(t.init["poses"])))  # predefined poses, picked by trial index


def test_navigation_starts_and_goals():
  walls = scene.scene_data()["scenes"]["pool"]["walls"]
  for tid in ("goto_charge_station", "goto_water_tower"):
    t = suite.get_task(tid)
    r = t.criterion["goal_radius_m"]
    for i in range(t.trials):
      x = suite.trial_init(t, i)
      assert np.linalg.norm(np.subtract(x.vehicle_pos_ned, x.goal_ned)) > r + 2.0
      if t.scene == "pool":
        assert abs(x.vehicle_pos_ned[0]) < walls["length"] / 2 - 0.5
        assert abs(x.vehicle_pos_ned[1]) < walls["width"] / 2 - 0.5
  # The tower's goal is in free water 1 m off the tank, on the side the vehicle comes from.
  lm = {x.name: x for x in scene.scene_family("sea").landmarks}["water_tower"]
  x = suite.trial_init("goto_water_tower", 5)
  off = np.subtract(x.goal_ned[:2], lm.pos_ned[:2])
  assert np.linalg.norm(off) == pytest.approx(lm.radius + 1.0)
  to_start = np.subtract(x.vehicle_pos_ned[:2], lm.pos_ned[:2])
  assert np.dot(off, to_start) / np.linalg.norm(to_start) == pytest.approx(lm.radius + 1.0)


def test_tracking_trials_follow_two_path_shapes():
  t = suite.get_task("follow_boat")
  pose = jax.jit(jax.vmap(scene.boat_pose, in_axes=(0, None)))
  for i in range(t.trials):
    x = suite.trial_init(t, i)
    bp = x.boat_path
    ratio = bp["omega_ne"][1] / bp["omega_ne"][0]
    assert ratio == pytest.approx(1.0 if i % 2 == 0 else 2.0)  # ellipse, figure eight
    # Mean speed over one period: the init.follow range [0.2, 0.35] m/s (chords: 0.1 % short).
    period = 2 * math.pi / abs(bp["omega_ne"][0])
    ts = np.linspace(0.0, period, 2001)
    pos = np.asarray(pose(jp.asarray(ts, jp.float32), x.boat())[0])
    speed = np.sum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)) / period
    assert 0.2 * 0.99 <= speed <= 0.35 * 1.001


def test_every_task_has_a_grading_config():
  for t in suite.TASKS.values():
    cfg = suite.grading_config(t)
    assert cfg.time_limit_s == t.time_limit_s
  assert isinstance(suite.grading_config(suite.get_task("follow_boat")), grading.TrackingConfig)
  c = suite.grading_config(suite.get_task("scan_ship_modern"))
  assert c.half_angle_rad == pytest.approx(math.radians(30.0)) and c.threshold == 0.8
  g = suite.grading_config(suite.get_task("transfer_red_shallow"))
  assert (g.lift_m, g.hold_s, g.place_radius_m, g.place_hold_s) == (
    0.05,
    5.0,
    0.3,
    5.0,
  )  # seed IV-A


def test_smoke_suite_covers_every_task_family_in_two_scenes():
  smoke = suite.suite("smoke")
  assert {t.family for t in smoke} == set(suite.TASK_FAMILIES)
  # Two scene families (each compiles its own tick, renderer and perception: on 2 cores the
  # compiles set the smoke run's floor), one with a same-category distractor of another colour.
  assert {t.scene for t in smoke} == {"sea", "shallow"} and {"sea", "shallow"} <= set(
    scene.FAMILIES
  )
  assert any(t.id.startswith(("pick_redx", "pick_bluex")) for t in smoke)
  assert all(t.trials == 1 for t in smoke)
  for t in smoke:
    # The smoke suite's own shorter limits (paper.toml [suites.smoke.time_limit_s]; their values
    # are pinned in tests/eval/test_schedule.py); never longer than the seed's.
    assert 0 < t.time_limit_s <= suite.get_task(t.id).time_limit_s
    assert suite.trial_init(t, 0) == suite.trial_init(t.id, 0)
  with pytest.raises(KeyError, match="unknown suite"):
    suite.suite("nope")


def test_task_json_lists_what_the_cli_prints():
  rows = suite.task_json()
  json.dumps(rows)
  assert [r["id"] for r in rows] == list(TABLE_I)
  for r in rows:
    assert {"id", "family", "scene", "instruction", "trials", "time_limit_s"} <= set(r)


def _broken(tmp_path: Path, pattern: str, repl: str) -> Path:
  text = suite.PAPER_TOML.read_text()
  new, n = re.subn(pattern, repl, text, count=1, flags=re.S)
  assert n == 1, pattern
  p = tmp_path / "paper.toml"
  p.write_text(new)
  return p


@pytest.mark.parametrize(
  "pattern, repl, message",
  [
    (
      r'scene = "pool"',
      'scene = "moon"',
      r"task goto_charge_station: scene 'moon' is not a scene family",
    ),
    (
      r'distractors = \["blue", "yellow"\]',
      'distractors = ["red", "yellow"]',
      r"task pick_redx_shallow: distractor colours",
    ),
    (r"trials = 20\n", "trials = 21\n", r"\[suite\]: trials sum to 701"),
    (
      r'criterion = "grasp"',
      'criterion = "follow"',
      r"task pick_red_shallow: criterion kind 'tracking' does not fit",
    ),
    (r"time_limit_s = 180.0", 'time_limit_s = "3 min"', r"'time_limit_s' must be float"),
    (
      r"goal_radius_m = 1.0",
      "goal_radius_m = 1.0\nbogus_key = 3",
      r"\[criteria.goto_station\]: does not make a grading config",
    ),
    (
      r'id = "goto_water_tower"',
      'id = "goto_charge_station"',
      r"task goto_charge_station: duplicate id",
    ),
  ],
)
def test_load_errors_name_the_file_and_entry(tmp_path, pattern, repl, message):
  with pytest.raises(suite.SuiteError, match=r"paper\.toml: .*" + message):
    suite.load(_broken(tmp_path, pattern, repl))
