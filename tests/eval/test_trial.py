"""The trial runner: records carry the trial.json fields, the grader decides, a raising method and a
faulted env fail their own trial only, and a trial run inside a mixed batch matches the same trial
run alone (through `aquacap trial`)."""

from __future__ import annotations

import json
import math

import jax.numpy as jp
import pytest

from aquacap_mjx.eval import trial as trial_lib
from aquacap_mjx.tasks import suite

FIELDS = (
  "task",
  "trial",
  "seed",
  "method",
  "backend",
  "privileged",
  "success",
  "stage_success",
  "duration_s",
  "spl",
  "mtd",
  "failure_reason",
  "log",
)


def _mixed(api, ctx):
  """Per env: the expert (goto trial 1), a raising program (inspect), a physics fault (goto 2)."""
  if ctx.task.id == "inspect_pipe_pool":
    raise ValueError("boom")
  if ctx.trial == 2:
    b, env = ctx.backend, ctx.env
    with b.exclusive(), b._lock:
      qvel = b.wstate.data.qvel.at[env, 0].set(jp.nan)
      b.wstate = b.wstate.replace(data=b.wstate.data.replace(qvel=qvel))
    r = api.move_to(*api.observe()["vehicle"]["position"], timeout=5.0)
    return {"move": r.reason}
  return trial_lib.get_method("expert")(api, ctx)


# A method's record backend comes from its `backend` attribute when the trial ends it (TrialOver).
_mixed.backend = "privileged-expert"


@pytest.fixture(scope="module")
def mixed_records():
  tb = trial_lib.TrialBatch(
    [("goto_charge_station", 1), ("inspect_pipe_pool", 0), ("goto_charge_station", 2)]
  )
  return tb.run(_mixed, method_name="mixed")


def test_method_registry():
  assert "expert" in trial_lib.method_names()
  with pytest.raises(KeyError, match="unknown method"):
    trial_lib.get_method("no-such-method")


def test_bad_trials_are_refused():
  with pytest.raises(ValueError, match="one scene family"):
    trial_lib.TrialBatch([("goto_charge_station", 0), ("pick_red_shallow", 0)])
  with pytest.raises(IndexError):
    trial_lib.TrialBatch([("goto_charge_station", 40)])  # 40 trials: 0..39
  with pytest.raises(KeyError):
    trial_lib.TrialBatch([("no_such_task", 0)])


@pytest.mark.slow
def test_a_raising_method_and_a_fault_fail_only_their_trial(mixed_records):
  ok, raised, faulted = mixed_records
  for r in mixed_records:
    assert set(FIELDS) <= set(r)
    json.dumps(r)
  assert ok["task"] == "goto_charge_station" and ok["trial"] == 1 and ok["seed"] == 1
  assert ok["success"] and ok["failure_reason"] is None and ok["backend"] == "privileged-expert"
  assert ok["privileged"] is True and ok["estimate_source"] == "privileged"
  # SPL from the grader against the independent straight-line bound: l / max(p, l) with l from the
  # trial's start and goal (goal radius 1 m).
  init = suite.trial_init("goto_charge_station", 1)
  l_ref = math.dist(init.vehicle_pos_ned, init.goal_ned) - 1.0
  assert ok["grader"]["shortest_path_m"] == pytest.approx(l_ref, abs=0.01)
  assert ok["spl"] == pytest.approx(l_ref / ok["grader"]["path_length_m"], abs=1e-3)
  assert 0.9 < ok["spl"] <= 1.0 and 0 < ok["duration_s"] < 180
  assert not raised["success"] and "method raised ValueError: boom" in raised["failure_reason"]
  assert raised["spl"] is None and raised["mtd"] is None  # coverage: SPL sits out
  assert not faulted["success"] and faulted["failure_reason"].startswith("physics fault")
  assert faulted["ended_by"] == "fault" and faulted["spl"] == 0.0


@pytest.mark.slow
def test_trial_cli_writes_trial_json_matching_the_batched_run(mixed_records, tmp_path):
  from aquacap_mjx import cli

  out = tmp_path / "t"
  assert (
    cli.main(
      [
        "trial",
        "--task",
        "goto_charge_station",
        "--seed",
        "1",
        "--method",
        "expert",
        "--out",
        str(out),
      ]
    )
    == 0
  )
  rec = json.loads((out / "trial.json").read_text())
  assert set(FIELDS) <= set(rec)
  assert rec["task"] == "goto_charge_station" and rec["seed"] == 1 and rec["method"] == "expert"
  assert rec["trial_seed"] == suite.trial_seed("goto_charge_station", 1)
  # The same trial alone (B=1) and beside other tasks in a batch of 3: same outcome.
  batched = mixed_records[0]
  assert rec["success"] == batched["success"]
  assert rec["duration_s"] == pytest.approx(batched["duration_s"], abs=0.05)
  assert rec["grader"]["path_length_m"] == pytest.approx(
    batched["grader"]["path_length_m"], rel=1e-3
  )


def test_trial_cli_refuses_bad_arguments(tmp_path, capsys):
  from aquacap_mjx import cli

  assert cli.main(["trial", "--task", "nope", "--seed", "0", "--out", str(tmp_path)]) == 2
  assert (
    cli.main(["trial", "--task", "goto_charge_station", "--seed", "99", "--out", str(tmp_path)])
    == 2
  )
  assert (
    cli.main(
      [
        "trial",
        "--task",
        "goto_charge_station",
        "--seed",
        "0",
        "--method",
        "nope",
        "--out",
        str(tmp_path),
      ]
    )
    == 2
  )
  assert "unknown" in capsys.readouterr().err


def test_a_first_load_skips_the_row_rewrite_and_leaves_the_rows_a_full_load_writes():
  """The first trial of each env is built into the backend's rows, so its load rewrites nothing;
  those rows must be what a full load (the refill path) would write, leaf for leaf, and a refill
  of a different trial must still rewrite them."""
  import jax
  import numpy as np

  trials = [("goto_charge_station", 1), ("goto_charge_station", 3), ("goto_charge_station", 4)]
  tb = trial_lib.TrialBatch(trials, batch_size=2)
  b = tb.backend
  fields = ("wstate", "env_task", "setpoints", "cstate", "mstate")

  def rows():
    return {f: jax.tree_util.tree_map(lambda x: np.asarray(x[1]), getattr(b, f)) for f in fields}

  prep = tb._prepared[("goto_charge_station", 3)]
  tb._load(1, prep, ("goto_charge_station", 3))  # the pristine path
  assert b.closed(1) is None and not b._armed[1]
  fast = rows()
  tb._load(1, prep, ("goto_charge_station", 3))  # no longer pristine: the full rewrite
  full = rows()
  for f in fields:
    leaves = jax.tree_util.tree_leaves_with_path(full[f])
    for (path, want), got in zip(leaves, jax.tree_util.tree_leaves(fast[f]), strict=True):
      np.testing.assert_allclose(got, want, rtol=0, atol=1e-6, err_msg=f"{f}{path}")
  other = tb._prepare(suite.get_task("goto_charge_station"), 4)
  tb._load(1, other, ("goto_charge_station", 4))
  moved = np.asarray(b.wstate.data.qpos[1]) - np.asarray(full["wstate"].data.qpos)
  assert np.abs(moved).max() > 1e-3  # a different start pose was written
