"""Algorithm 1's control flow, against the FakeRobot test double and a scripted in-process client.

Each test scripts the one LLM answer that steers the loop into the branch under test (the rest
come from the heuristic backend) and checks the branch by the trial log and by what the robot
did: verify-fail -> local repair; repeated failure -> replan; budgets and deadline -> stop; unmet
preconditions -> recovery without running the action; sensor fault -> stop; memory advice and
constraints reaching the next prompts; the env paused around every LLM call.
"""

from __future__ import annotations

import dataclasses
import json

from aquacap_mjx.agent import prompts
from aquacap_mjx.agent.loop import AgentConfig, run_agent
from aquacap_mjx.llm.heuristic import HeuristicClient, sections
from aquacap_mjx.llm.protocol import LLMTimeout
from tests.agent.fake_robot import FakeContext, FakeRobot
from tests.agent.scripted import ScriptedClient, purpose


def _config(variant: str = "full", **budgets) -> AgentConfig:
  return AgentConfig(variant=variant, budgets=dataclasses.replace(prompts.budgets(), **budgets))


def _user(messages: list[dict]) -> dict[str, str]:
  return sections(messages[1]["content"])


def _action_of(messages: list[dict]) -> str:
  return json.loads(_user(messages)["Action"].split("```json\n")[1].split("```")[0])["name"]


def _lazy_approach(role, messages, i):
  """Coding answers for approach_target that do not move the vehicle (verification must fail)."""
  if purpose(messages) == "coding" and _action_of(messages) == "approach_target":
    return "```python\nr = hold_station(1.0)\n```"
  return None


def test_heuristic_full_trial_completes_the_plan():
  robot = FakeRobot()
  ctx = FakeContext(robot)
  log = run_agent(_config(), robot, ctx, HeuristicClient())
  assert log["outcome"]["status"] == "plan_complete"
  assert robot.holding and robot.lifted
  assert [s["action"] for s in log["steps"]] == [
    "approach_target",
    "align_gripper",
    "grasp_target",
    "lift_target",
  ]
  assert all(s["decision"] == "advance" for s in log["steps"])
  assert log["observation_source"] == "privileged"
  assert all(c["model"] == "heuristic" for c in log["llm_calls"])


def test_verify_fail_then_local_repair():
  calls = {"n": 0}

  def once_lazy(role, messages, i):
    if purpose(messages) == "coding" and _action_of(messages) == "approach_target":
      calls["n"] += 1
      if calls["n"] == 1:
        return "```python\nr = hold_station(1.0)\n```"
    return None

  client = ScriptedClient(once_lazy)
  robot = FakeRobot()
  log = run_agent(_config(), robot, FakeContext(robot), client)
  first, second = log["steps"][0], log["steps"][1]
  assert first["result"]["ok"] is True  # the program itself finished normally ...
  assert first["verification"]["passed"] is False  # ... and still failed verification
  assert first["decision"] == "repair (1/2)"
  assert second["action"] == "approach_target" and second["decision"] == "advance"
  assert second["plan_version"] == first["plan_version"] == 1  # repaired, not replanned
  feedback = _user(client.of("coding")[1])["Feedback on the previous program"]
  assert "target.range_m" in feedback and "Diagnosis" in feedback
  assert log["outcome"]["status"] == "plan_complete"


def test_repeated_failure_replans():
  client = ScriptedClient(_lazy_approach)
  robot = FakeRobot()
  log = run_agent(_config(max_recoveries=4), robot, FakeContext(robot), client)
  decisions = [s["decision"] for s in log["steps"]]
  assert decisions[:3] == ["repair (1/2)", "repair (2/2)", "replan"]
  assert log["plans"][1]["reason"] == "revise after approach_target failed"
  revise = client.of("policy")[1]
  assert "Failure evidence" in _user(revise)
  assert "target.range_m" in _user(revise)["Failure evidence"]


def test_a_diagnosis_keeps_scalar_and_short_number_list_constraints_only():
  """A search's centre ([north, east]) is a list; session 15's first runs lost it, as only
  scalars were kept. Hostile or malformed values (objects, nested or long lists, NaN) still go."""
  cons = {
    "centre": [1.5, -2.0], "standoff": 0.6, "flag": True, "note": "x",
    "nested": [1.0, [2.0]], "long": [1.0, 2.0, 3.0, 4.0, 5.0], "empty": [],
    "obj": {"__class__": 1}, "nan": [float("nan"), 1.0], "bools": [True, False],
  }  # fmt: skip

  def answer(role, messages, i):
    if purpose(messages) == "coding" and _action_of(messages) == "approach_target":
      return "```python\nr = hold_station(1.0)\n```"
    if purpose(messages) == "diagnosis":
      corr = {"advice": "a", "constraints": cons}
      return json.dumps({"cause": "c", "diagnosis": "d", "repair": "local", "correction": corr})
    return None

  client = ScriptedClient(answer)
  robot = FakeRobot()
  log = run_agent(_config(max_recoveries=1), robot, FakeContext(robot), client)
  kept = log["steps"][0]["diagnosis"]["correction"]["constraints"]
  assert kept == {"centre": [1.5, -2.0], "standoff": 0.6, "flag": True, "note": "x"}
  # ... and they reach the repair's Coding prompt
  sec = _user(client.of("coding")[1])["Implementation constraints"]
  assert json.loads(sec.split("```json\n")[1].split("```")[0]) == kept


def test_recovery_budget_exhausted_stops():
  client = ScriptedClient(_lazy_approach)
  robot = FakeRobot()
  log = run_agent(_config(max_recoveries=3), robot, FakeContext(robot), client)
  assert log["outcome"]["status"] == "recovery_budget"
  assert len(log["steps"]) == 4  # 3 recoveries, the 4th failure ends the trial
  assert log["steps"][-1]["decision"] == "stop: no recovery left"


def test_deadline_stops():
  robot = FakeRobot(target_ne=(40.0, 0.0), target_visible_range=100.0)  # 40 m at 0.3 m/s: > 60 s
  log = run_agent(_config(), robot, FakeContext(robot, time_limit_s=60.0), HeuristicClient())
  assert log["outcome"]["status"] == "deadline"
  assert log["outcome"]["elapsed_s"] >= 60.0


def test_llm_latency_counts_against_the_deadline():
  client = ScriptedClient()  # 0.5 s per call
  robot = FakeRobot()
  log = run_agent(_config(), robot, FakeContext(robot), client)
  n = len(log["llm_calls"])
  assert log["outcome"]["llm_time_s"] == 0.5 * n
  assert abs(log["outcome"]["elapsed_s"] - (robot.t + 0.5 * n)) < 0.02


def test_unmet_preconditions_enter_recovery_without_running_the_action():
  plan = {
    "actions": [
      {
        "name": "lift_target",
        "goal": "lift what is held",
        "preconditions": [{"field": "gripper.holding", "op": "is_true"}],
        "postconditions": [{"field": "gripper.holding", "op": "is_true"}],
        "time_budget_s": 30,
      }
    ]
  }
  first = {"done": False}

  def answer(role, messages, i):
    if purpose(messages) == "policy" and not first["done"]:
      first["done"] = True
      return json.dumps(plan)
    return None

  client = ScriptedClient(answer)
  robot = FakeRobot()
  log = run_agent(_config(), robot, FakeContext(robot), client)
  step = log["steps"][0]
  assert step["result"]["status"] == "not_executed"
  assert "gripper.holding" in step["result"]["error"]
  assert "code" not in step  # Coding was never asked
  assert len(client.of("coding")) == 0 or _action_of(client.of("coding")[0]) != "lift_target"
  assert step["decision"] == "replan"
  assert step["memory_record"]["outcome"] == "not_executed"
  # the robot did nothing until the revised plan ran
  assert log["steps"][1]["plan_version"] == 2
  assert log["outcome"]["status"] == "plan_complete"


def test_sensor_fault_stops():
  robot = FakeRobot(camera_fault_at=5.0)
  log = run_agent(_config(), robot, FakeContext(robot), HeuristicClient())
  assert log["outcome"]["status"] == "sensor_fault"
  assert "front" in log["outcome"]["detail"]


def test_memory_advice_and_constraints_reach_the_next_prompts():
  client = ScriptedClient()
  robot = FakeRobot(grasp_needs_lower=0.015)
  log = run_agent(_config(), robot, FakeContext(robot), client)
  assert log["outcome"]["status"] == "plan_complete"
  failed = [s for s in log["steps"] if s["action"] == "grasp_target"][0]
  assert failed["diagnosis"]["cause"] == "closed_on_nothing"
  assert failed["memory_record"]["correction"]["constraints"]["align_gripper.depth"] == 0.015
  revise = client.of("policy")[1]
  assert "deeper into the target" in _user(revise)["Memory advice"]
  aligns = [m for m in client.of("coding") if _action_of(m) == "align_gripper"]
  assert '"depth": 0.015' in _user(aligns[1])["Implementation constraints"]
  # and the program really used it: the second alignment went 1.5 cm deeper
  depths = [a.get("depth") for n, a in robot.calls if n == "align_with_target"]
  assert depths[0] == 0.0 and depths[-1] == 0.015, depths


def test_memory_makes_a_difference_where_corrections_must_accumulate():
  """A grasp that needs two successive corrections: full Memory carries the first one to the
  second attempt and escalates; without Memory each attempt starts from the immediate one only."""
  results = {}
  for variant in ("full", "no-memory"):
    robot = FakeRobot(grasp_needs_lower=0.03)
    log = run_agent(_config(variant), robot, FakeContext(robot), HeuristicClient())
    results[variant] = (log["outcome"]["status"], robot.lifted)
    if variant == "no-memory":
      assert log["memory"] == []
  assert results["full"] == ("plan_complete", True)
  assert results["no-memory"][1] is False


def test_llm_failure_on_coding_is_recovered():
  def answer(role, messages, i):
    if purpose(messages) == "coding" and i < 4:
      raise LLMTimeout("no answer within 1s", role=role, model="m", attempts=3)
    return None

  client = ScriptedClient(answer)
  robot = FakeRobot()
  log = run_agent(_config(), robot, FakeContext(robot), client)
  assert log["steps"][0]["result"]["status"] == "invalid"
  assert any("LLMTimeout" in c.get("error", "") for c in log["llm_calls"])
  assert log["outcome"]["status"] == "plan_complete"


def test_env_paused_around_every_llm_call():
  robot = FakeRobot()
  ctx = FakeContext(robot)
  log = run_agent(_config(), robot, ctx, HeuristicClient())
  assert ctx.pauses == len(log["llm_calls"]) > 0
  assert robot.paused == 0


def test_open_loop_runs_one_program_without_verification():
  robot = FakeRobot()
  client = ScriptedClient()
  log = run_agent(_config("open-loop"), robot, FakeContext(robot), client)
  assert len(client.requests) == 1 and purpose(client.requests[0][1]) == "open"
  assert len(log["steps"]) == 1 and "verification" not in log["steps"][0]
  assert log["outcome"]["status"] == "program_finished"


def test_single_agent_plans_and_codes_in_one_role():
  robot = FakeRobot(grasp_needs_lower=0.015)
  client = ScriptedClient()
  log = run_agent(_config("single-agent"), robot, FakeContext(robot), client)
  kinds = {purpose(m) for _, m in client.requests}
  assert "coding" not in kinds and "policy" not in kinds and "single" in kinds
  assert all(p["codes"] for p in log["plans"])
  assert log["outcome"]["status"] == "plan_complete"
