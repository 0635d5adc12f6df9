"""The runner's scheduling without physics: the smoke suite's own time limits against the values
written in models/tasks/paper.toml's comment and the seed's Table I (paper suite untouched), family
order, and run_families (how many families at once, a failing family does not stop the others)."""

from __future__ import annotations

import threading
import time

import pytest

from aquacap_mjx.eval import runner
from aquacap_mjx.tasks import suite

# The seed's Table I time limits (AquaCap IV-A), by task id prefix.
SEED_LIMITS = {
  "goto_": 180.0,
  "inspect_pipe_pool": 450.0,
  "inspect_pipe_sea": 360.0,
  "scan_ship_": 270.0,
  "pick_": 600.0,
  "transfer_red_shallow": 900.0,
  "follow_boat": 270.0,
}
# The smoke suite's own limits (its documented choice, [suites.smoke.time_limit_s]).
SMOKE_LIMITS = {
  "goto_water_tower": 120.0,
  "inspect_pipe_sea": 120.0,
  "follow_boat": 120.0,
  "pick_bluex_shallow": 180.0,
  "transfer_red_shallow": 240.0,
}


def _seed_limit(task_id: str) -> float:
  (v,) = [v for k, v in SEED_LIMITS.items() if task_id.startswith(k)]
  return v


def test_paper_suite_keeps_the_seed_limits():
  tasks = suite.suite("paper")
  assert len(tasks) == 20 and sum(t.trials for t in tasks) == 700
  for t in tasks:
    assert t.time_limit_s == _seed_limit(t.id), t.id


def test_smoke_suite_has_its_own_shorter_limits_and_same_trials():
  tasks = suite.suite("smoke")
  assert {t.id: t.time_limit_s for t in tasks} == SMOKE_LIMITS
  for t in tasks:
    assert t.trials == 1 and t.time_limit_s < _seed_limit(t.id)
    paper = suite.get_task(t.id)
    assert paper.time_limit_s == _seed_limit(t.id)  # the registry is the paper's
    assert suite.trial_seed(t, 0) == suite.trial_seed(paper, 0)  # same trial 0
    assert suite.grading_config(t).time_limit_s == t.time_limit_s  # the grader takes the limit
  # every task family, in two scene families
  assert {t.family for t in tasks} == {t.family for t in suite.suite("paper")}
  assert {t.scene for t in tasks} == {"sea", "shallow"}


def test_families_with_most_sim_time_first():
  fams = runner.schedule(runner.plan_trials(runner.EvalOptions(suite="smoke")))
  # shallow 240 + 180 s before sea 3 x 120 s; within a family the longest trial first
  assert [f for f, _ in fams] == ["shallow", "sea"]
  shallow = dict(fams)["shallow"]
  assert [t.id for t, _ in shallow] == ["transfer_red_shallow", "pick_bluex_shallow"]
  # Equal totals keep the suite's order: ancient and modern wreck 270 s each, then pool 180 s.
  opts = runner.EvalOptions(
    suite="paper", tasks=("goto_charge_station", "scan_ship_ancient", "scan_ship_modern"), trials=1
  )
  fams = runner.schedule(runner.plan_trials(opts))
  assert [f for f, _ in fams] == ["ancient_wreck", "modern_wreck", "pool"]


def _families(n: int) -> list[tuple[str, list[int]]]:
  return [(f"f{i}", [i]) for i in range(n)]


@pytest.mark.parametrize(("jobs", "expect"), [(1, 1), (2, 2), (4, 4), (9, 5)])
def test_run_families_runs_every_family_at_most_jobs_at_once(jobs, expect):
  lock = threading.Lock()
  now = peak = 0
  ran = []

  def run_family(name, items):
    nonlocal now, peak
    with lock:
      now += 1
      peak = max(peak, now)
    time.sleep(0.05)
    with lock:
      now -= 1
      ran.append(name)

  runner.run_families(_families(5), run_family, jobs=jobs)
  assert sorted(ran) == [f"f{i}" for i in range(5)]
  assert peak == expect
  if jobs == 1:
    assert ran == [f"f{i}" for i in range(5)]  # one after another, in the order given


def test_a_failing_family_does_not_stop_the_others():
  ran = []

  def run_family(name, items):
    if name == "f1":
      raise RuntimeError("family f1 broke")
    time.sleep(0.02)
    ran.append(name)

  with pytest.raises(RuntimeError, match="f1 broke"):
    runner.run_families(_families(4), run_family, jobs=0)
  assert sorted(ran) == ["f0", "f2", "f3"]


def test_automatic_jobs_is_cpu_count_plus_one_at_most_the_families(monkeypatch):
  monkeypatch.setattr(runner.os, "cpu_count", lambda: 2)
  assert runner.family_jobs(0, 6) == 3
  assert runner.family_jobs(0, 2) == 2
  monkeypatch.setattr(runner.os, "cpu_count", lambda: 16)
  assert runner.family_jobs(0, 6) == 6


def test_negative_jobs_is_refused():
  with pytest.raises(runner.EvalError, match="--jobs"):
    runner.family_jobs(-1, 3)


def test_parts_of_a_run_partition_its_trials_and_share_its_config():
  # Parts of a run whose tasks fall in different parts (two tasks, one trial each): each part
  # records the whole run's tasks and trial counts, so `aquacap compare --merge` can join them.
  whole = runner.EvalOptions(suite="smoke", tasks=("goto_water_tower", "inspect_pipe_sea"))
  parts = [runner.dataclasses.replace(whole, part=(i, 2)) for i in range(2)]
  got = [[(t.id, i) for t, i in runner.plan_trials(p)] for p in parts]
  assert got == [[("goto_water_tower", 0)], [("inspect_pipe_sea", 0)]]
  configs = [runner.run_config(p, {}) for p in parts]
  assert [c.pop("part") for c in configs] == [[0, 2], [1, 2]]
  assert configs[0] == configs[1] == runner.run_config(whole, {})
  assert configs[0]["trials_per_task"] == {"goto_water_tower": 1, "inspect_pipe_sea": 1}
  with pytest.raises(runner.EvalError, match="selects no trials"):
    runner.plan_trials(runner.dataclasses.replace(whole, part=(2, 3)))


def test_ticks_per_call_is_config_only_when_not_one():
  # One tick per call is the clock every earlier run used: its config (and hash) stay as they
  # were; more ticks per call move the trajectory samples, so they are recorded.
  base = runner.run_config(runner.EvalOptions(suite="smoke"), {})
  assert "ticks_per_call" not in base["trial_clock"]
  more = runner.run_config(runner.EvalOptions(suite="smoke", ticks_per_call=8), {})
  assert more["trial_clock"] == dict(base["trial_clock"], ticks_per_call=8)


def test_agent_device_choices():
  import jax

  assert runner.agent_device("sim") is None
  assert runner.agent_device("auto") is None  # the batch's device, on a GPU too (session 10)
  assert runner.agent_device("host") == jax.devices("cpu")[-1]
  with pytest.raises(runner.EvalError, match="--agent-device"):
    runner.agent_device("gpu")
