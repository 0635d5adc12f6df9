"""The scripted expert: its coverage plans reach the grader's threshold under the grader's own view
test, it refuses to run without ground truth, and it solves a grasp trial on the real physics."""

from __future__ import annotations

import math

import jax.numpy as jp
import numpy as np
import pytest

from aquacap_mjx.agent import expert
from aquacap_mjx.tasks import grading, suite

COVERAGE_TASKS = ("inspect_pipe_pool", "inspect_pipe_sea", "scan_ship_ancient", "scan_ship_modern")


def _expert_plan(task_id: str):
  """(task, grading config, samples, normals, trial 0's start, the expert's coverage plan)."""
  task = suite.get_task(task_id)
  init = suite.trial_init(task, 0)
  pts, nrm = suite.coverage_samples(task)
  plan = expert.plan_coverage(
    task, np.asarray(init.vehicle_pos_ned), expert.COVER_TARGET, expert.VIEW_MARGIN
  )
  return task, suite.grading_config(task), pts, nrm, init, plan


@pytest.mark.parametrize("task_id", COVERAGE_TASKS)
def test_coverage_plan_reaches_the_threshold_in_time(task_id):
  task, cfg, pts, nrm, init, plan = _expert_plan(task_id)
  # The grader's own view test (grading.points_in_view, JAX) at the viewpoints, level vehicle.
  assert _grader_coverage(cfg, pts, nrm, plan) >= cfg.needed_points(len(pts))
  # Flown at 0.5 m/s, the path fits the time limit with room for turns.
  length = sum(
    float(np.linalg.norm(b[0] - a[0]))
    for a, b in zip([(np.asarray(init.vehicle_pos_ned), 0)] + plan[:-1], plan, strict=True)
  )
  assert length / 0.5 < 0.8 * task.time_limit_s
  # Viewpoints stay in the water, above the floor.
  fam = suite._family_config(task.scene)
  floor = fam.floor_depth
  assert all(0.5 <= p[2] <= floor - 0.5 for p, _ in plan)
  assert expert.obstacle_distance(fam.statics, np.array([p for p, _ in plan])).min() >= 0.9


def _grader_coverage(cfg, pts, nrm, plan, shift=None, turn=None) -> int:
  """How many samples the grader's view test (grading.points_in_view) marks from the viewpoints
  (each moved by shift[k] m and turned by turn[k] rad), level vehicle."""
  covered = np.zeros(len(pts), bool)
  for k, (p, yaw) in enumerate(plan):
    y = math.radians(yaw) + (0.0 if turn is None else float(turn[k]))
    q = np.asarray(p, np.float64) + (0.0 if shift is None else shift[k])
    rot = jp.asarray(
      [[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0], [0, 0, 1.0]]
    )
    covered |= np.asarray(
      grading.points_in_view(cfg, jp.asarray(pts), jp.asarray(nrm), jp.asarray(q), rot)
    )
  return int(covered.sum())


@pytest.mark.parametrize("task_id", COVERAGE_TASKS)
def test_coverage_plan_keeps_the_threshold_off_its_viewpoints(task_id):
  """The viewpoints are pass-through waypoints (move_to settle=False: within 0.3 m, heading
  within 10 deg): with every viewpoint moved by 0.3 m in a random direction and turned by up to
  10 deg (8 seeded draws), the grader still sees its threshold. (The plans to the grader's exact
  edges kept 0.63-0.79 of scan_ship_modern's samples under such draws.)"""
  _, cfg, pts, nrm, _, plan = _expert_plan(task_id)
  rng = np.random.default_rng(0)
  for _ in range(8):
    d = rng.normal(size=(len(plan), 3))
    shift = 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True)
    turn = np.radians(rng.uniform(-10.0, 10.0, len(plan)))
    assert _grader_coverage(cfg, pts, nrm, plan, shift, turn) >= cfg.needed_points(len(pts))


def test_obstacle_distance_against_hand_computed_values():
  fam = suite._family_config("pool")
  # Pool centre at 2 m depth: the nearest obstacles are the pipe runs 3.5 m east and west of it
  # on the floor (axis at 3.92 m depth, radius 0.08 m); the walls are 5 m and 10 m away.
  d = expert.obstacle_distance(fam.statics, np.array([[0.0, 0.0, 2.0], [0.0, -4.6, 1.0]]))
  assert d[0] == pytest.approx(math.hypot(3.5, 1.92) - 0.08, abs=1e-6)
  # 0.4 m from the west wall (east = -5 m), far above the pipe.
  assert d[1] == pytest.approx(0.4, abs=1e-6)


def test_expert_refuses_estimates_that_are_not_ground_truth():
  class Ctx:
    privileged = False

  with pytest.raises(PermissionError):
    expert.Expert()(None, Ctx())


@pytest.mark.slow
def test_expert_picks_up_the_red_cylinder():
  from aquacap_mjx.eval import trial as trial_lib

  (rec,) = trial_lib.TrialBatch([("pick_red_shallow", 0)]).run(expert.Expert())
  assert rec["success"], rec["failure_reason"]
  assert rec["privileged"] and rec["backend"] == "privileged-expert"
  assert rec["grader"]["max_lift_m"] >= 0.05 and rec["duration_s"] < 600
