"""Subprocess driver of the runner tests: registers a small deterministic test method and runs
runner.run_eval with the options given as JSON on the command line.

  python tests/eval/_eval_run.py OUT_DIR '{"tasks": ["goto_charge_station"], "trials": 3}'
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from aquacap_mjx import jaxcfg  # noqa: E402

jaxcfg.setup()

from aquacap_mjx.eval import runner, trial  # noqa: E402


def test_step(api, ctx):
  """Moves 0.3 m forward (so trials' graders see different paths), holds briefly, returns."""
  r = api.move_relative(forward=0.3, timeout=4.0)
  api.hold_station(0.2)
  return {"moved": r.ok}


def test_look(api, ctx):
  """Looks through AquaCap-Perception (rendered, noisy images), moves, looks again; returns what it
  saw, so the record carries values drawn from the trial's sensor-noise stream."""
  ctx.estimates.use_task(ctx.task, ctx.trial_seed)  # what the agent methods do at a trial's start
  seen = [ctx.observe()]
  api.move_relative(forward=0.3, timeout=3.0)
  seen.append(ctx.observe())
  return {"seen": seen}


def test_arm_look(api, ctx):
  """test_look with the arm: looks, reads the gripper, moves the grasp centre (inverse kinematics
  on the env's row), looks again. Also says where the env's row and an array it makes itself live
  (eval/runner.py's agent_device)."""
  import jax.numpy as jp

  ctx.estimates.use_task(ctx.task, ctx.trial_seed)
  seen = [ctx.observe()]
  grip = api.gripper_state()
  r = api.move_end_effector(0.55, 0.0, 0.3, timeout=6.0)
  seen.append(ctx.observe())
  row = ctx.backend.env_data(ctx.env)
  return {
    "seen": seen,
    "gripper": grip,
    "reach": {"ok": r.ok, "reason": r.reason, "data": r.data},
    "devices": {
      "row": sorted(str(d) for d in row.qpos.devices()),
      "made": sorted(str(d) for d in jp.zeros(()).devices()),
    },
  }


def _test_look_factory():
  from aquacap_mjx.agent.method import perception_factory

  test_look.estimates = perception_factory("geometric")
  return test_look


def _test_arm_look_factory():
  from aquacap_mjx.agent.method import perception_factory

  test_arm_look.estimates = perception_factory("geometric")
  return test_arm_look


def register() -> None:
  trial.register_method("test-step", lambda: test_step)
  trial.register_method("test-look", _test_look_factory)
  trial.register_method("test-arm-look", _test_arm_look_factory)


# Short trial clock: the tests check bookkeeping, not the tasks' outcomes. The paper suite, so any
# task can be named (the test methods return long before any time limit).
DEFAULTS = {
  "suite": "paper",
  "method": "test-step",
  "settle_s": 0.2,
  "after_s": 0.2,
  "batch": 2,
}


def options(over: dict) -> runner.EvalOptions:
  kw = dict(DEFAULTS, **over)
  if kw.get("tasks") is not None:
    kw["tasks"] = tuple(kw["tasks"])
  return runner.EvalOptions(**kw)


def main() -> int:
  register()
  out, over = Path(sys.argv[1]), json.loads(sys.argv[2])
  shard = bool(over.pop("shard", False))
  res = runner.run_eval(options(over), out, quiet=True, shard=shard)
  if res.runner_errors:
    print(json.dumps({"runner_errors": res.runner_errors}), file=sys.stderr)
  print(json.dumps({"ran": res.ran, "complete": res.complete, "total": res.total}))
  return 0


if __name__ == "__main__":
  sys.exit(main())
