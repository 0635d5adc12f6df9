"""The offline heuristic backend: answers the agent's real prompts in the LLM formats (plans that
validate against the schema, programs that pass the validator and call only what the reference
lists, diagnoses with corrections), labelled as heuristic, deterministic, and built on nothing but
the prompt (it imports no simulator, task or agent module)."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from aquacap_mjx.agent import apiref, prompts
from aquacap_mjx.agent.plan import parse_plan
from aquacap_mjx.agent.sandbox import run_program
from aquacap_mjx.agent.validate import validate_program
from aquacap_mjx.llm import heuristic
from aquacap_mjx.llm.heuristic import HeuristicClient, api_signatures, task_kind
from aquacap_mjx.llm.protocol import ChatClient
from aquacap_mjx.robot.api import Result
from aquacap_mjx.tasks import suite

REFERENCE = apiref.render_reference()
API = frozenset(apiref.api_functions())


def _obs(visible=True, landmarks=None, axis=(1.0, 0.0, 0.0), holding=False):
  return {
    "time_s": 0.0,
    "vehicle": {"position": [0.0, 0.0, 2.0], "yaw_deg": 0.0, "depth_m": 2.0, "velocity": [0, 0, 0]},
    "gripper": {"opening_m": 0.05, "holding": holding},
    "camera": {"front": "ok", "wrist": "ok"},
    "target": {
      "name": "target", "class": "cylinder", "colour": "red", "visible": visible,
      "confidence": 0.8 if visible else 0.0, "range_m": 3.0 if visible else None,
      "bearing_deg": 5.0 if visible else None,
      "position": [3.0, 0.2, 2.5] if visible else None, "axis": list(axis) if visible else None,
      "quality": {"accepted": False, "reason": "far", "fitness": None, "rmse_m": None, "points": 0},
      "source": "perception",
    },
    "landmarks": landmarks or {},
  }  # fmt: skip


TRANSFER = "Transfer the red object to the basket"
LANDMARKS = {
  "charge_station": {"visible": True, "range_m": 8.0, "bearing_deg": 0, "position": [8, 0, 9.8]},
  "water_tower": {"visible": True, "range_m": 9.0, "bearing_deg": 0, "position": [9, 1, 6.0]},
  "basket": {"visible": True, "range_m": 4.0, "bearing_deg": 10, "position": [4, 1, 2.9]},
  "pipe_start": {"visible": True, "range_m": 3.0, "bearing_deg": -10, "position": [3, -2, 4]},
  "pipe_end": {"visible": True, "range_m": 5.0, "bearing_deg": 20, "position": [3, 4, 4]},
}


def test_is_a_chat_client_labelled_heuristic():
  c = HeuristicClient()
  assert isinstance(c, ChatClient)
  r = c.complete("policy", prompts.policy_plan({"time_limit_s": 600}, "Pick up the red object",
                                               _obs(), []))  # fmt: skip
  assert (r.model, r.backend, r.latency_s) == ("heuristic", "heuristic", 0.0)
  assert heuristic.LABEL in json.loads(r.text)["notes"]


@pytest.mark.parametrize("task_id", [t.id for t in suite.suite("paper")])
def test_every_paper_instruction_gets_a_valid_plan_and_valid_programs(task_id):
  task = suite.get_task(task_id)
  obs = _obs(landmarks=LANDMARKS)
  c = HeuristicClient()
  plan = parse_plan(
    c.answer("policy", prompts.policy_plan({"time_limit_s": task.time_limit_s},
                                           task.instruction, obs, []))
  )  # fmt: skip
  total = sum(a.time_budget_s for a in plan.actions)
  assert total <= task.time_limit_s + 1e-6 or task.family != "grasping"
  for action in plan.actions:
    msgs = prompts.coding(action.model_dump(mode="json"), obs, {}, "", instruction=task.instruction,
                          reference=REFERENCE)  # fmt: skip
    text = c.answer("coding", msgs)
    assert text.startswith("```python\n") and text.endswith("```")
    code = text[len("```python\n") : -3]
    assert heuristic.LABEL in code
    assert validate_program(code, allowed_calls=API) == [], (action.name, code)


def test_plans_follow_the_observation():
  c = HeuristicClient()
  unseen = parse_plan(c.answer("policy", prompts.policy_plan({}, "Pick up the red object",
                                                             _obs(visible=False), [])))  # fmt: skip
  assert unseen.actions[0].name == "locate_target"
  held = parse_plan(c.answer("policy", prompts.policy_plan({}, "Pick up the red object",
                                                           _obs(holding=True), [])))  # fmt: skip
  assert [a.name for a in held.actions] == ["lift_target"]
  transfer = parse_plan(c.answer("policy", prompts.policy_plan(
    {}, "Transfer the red object to the basket", _obs(landmarks=LANDMARKS), [])))  # fmt: skip
  assert [a.name for a in transfer.actions][-2:] == ["transport_to_basket", "place_in_basket"]


def test_a_coarse_estimate_in_reach_is_approached_before_the_alignment():
  """In reach (1.2 m) but without an axis (the front camera's coarse position, no wrist fit: the
  Factory's clear water shows the target from the start) the plan approaches first, to where the
  wrist camera fits it; with a fitted axis it aligns straight away."""

  def names(axis):
    obs = _obs()
    obs["target"]["range_m"] = 1.2
    obs["target"]["axis"] = axis
    plan = parse_plan(HeuristicClient().answer(
      "policy", prompts.policy_plan({}, "Pick up the red object", obs, [])))  # fmt: skip
    return [a.name for a in plan.actions]

  assert names(None)[:2] == ["approach_target", "align_gripper"]
  assert names([0.0, 0.0, 1.0])[0] == "align_gripper"


def test_transport_looks_for_a_destination_not_seen_yet():
  # The basket not in the observation (never seen): the program searches for it and flies there on
  # its estimate, 1 m short and 0.8 m above (as with a known position), within the action's budget.
  action = {"name": "transport_to_basket", "goal": "g", "time_budget_s": 240.0}
  msgs = prompts.coding(action, _obs(holding=True), {}, "", instruction=TRANSFER,
                        reference=REFERENCE)  # fmt: skip
  code = HeuristicClient().answer("coding", msgs)[len("```python\n") : -3]
  assert validate_program(code, allowed_calls=API) == [], code
  # Sought from 1.2 m above the floor (DEST_SEARCH_ALTITUDE_M), where the rim shows from 8 m, in
  # 30-deg turns (HOLDING_SCAN_STEP_DEG: the held target hides the middle of the view).
  assert (
    "search_for_target(name='basket', timeout=120.0, speed=0.5, altitude=1.2, turn_step_deg=30.0)"
    in code
  ), code
  assert "navigate_to_target(name='basket', standoff=1.0, height=0.8" in code
  assert "timeout=120.0)" in code.split("navigate_to_target")[1]
  # Seen: straight there (a move_to), no search.
  msgs = prompts.coding(action, _obs(holding=True, landmarks=LANDMARKS), {}, "",
                        instruction=TRANSFER, reference=REFERENCE)  # fmt: skip
  code = HeuristicClient().answer("coding", msgs)
  assert "move_to(" in code and "search_for_target" not in code


def test_programs_call_only_what_the_reference_lists():
  """Without align_with_target in the reference, alignment falls back to approach_target."""
  lines = REFERENCE.split("\n### ")
  trimmed = "\n### ".join(x for x in lines if not x.startswith("align_with_target("))
  assert "align_with_target(" not in trimmed
  action = {"name": "align_gripper", "goal": "g", "time_budget_s": 60.0}
  msgs = prompts.coding(action, _obs(), {}, "", instruction="Pick up the red object",
                        reference=trimmed)  # fmt: skip
  code = HeuristicClient().answer("coding", msgs)
  assert "align_with_target" not in code and "approach_target(" in code


def test_constraints_change_the_program():
  action = {"name": "grasp_target", "goal": "g", "time_budget_s": 30.0}
  c = HeuristicClient()
  plain = c.answer("coding", prompts.coding(action, _obs(), {}, "", instruction="x",
                                            reference=REFERENCE))  # fmt: skip
  deeper = c.answer("coding", prompts.coding(action, _obs(), {"lower_m": 0.03}, "",
                                             instruction="x", reference=REFERENCE))  # fmt: skip
  assert "move_end_effector" not in plain
  assert "0.0300 * a[2]" in deeper and "frame='body'" in deeper
  # An API without gripper_state: the offset goes on the target's estimate, in the world frame.
  ref = "\n".join(ln for ln in REFERENCE.splitlines() if not ln.startswith("### gripper_state("))
  world = c.answer("coding", prompts.coding(action, _obs(), {"lower_m": 0.03}, "",
                                            instruction="x", reference=ref))  # fmt: skip
  assert "p[2] + 0.0300" in world and "frame='world'" in world and "gripper_state" not in world


def _diagnosis(action_name, obs_after, constraints, status="ok", reason=None, program=None,
               obs_before=None):  # fmt: skip
  action = {"name": action_name, "goal": "g", "time_budget_s": 30.0}
  ver = {"passed": False, "checks": [{"name": "post: gripper.holding is_true", "passed": False,
                                      "evidence": "gripper.holding = False (want true)"}]}  # fmt: skip
  result = {"status": status, "ok": False}
  if reason is not None:
    result["last_result"] = {"ok": False, "reason": reason}
  msgs = prompts.diagnosis(action, program or "r = close_gripper()\n", result, ver,
                           obs_before or _obs(), obs_after, constraints, [])  # fmt: skip
  return json.loads(HeuristicClient().answer("diagnosis", msgs))


def test_diagnosis_escalates_from_the_evidence():
  d = _diagnosis("grasp_target", _obs(axis=(1.0, 0.0, 0.0)), {})
  assert set(d) == {"cause", "diagnosis", "repair", "correction"}
  assert d["cause"] == "closed_on_nothing" and d["repair"] == "replan"
  # The alignment takes the depth (along the fingers' approach), escalated from what was tried,
  # up to GRASP_DEEPER_MAX_M.
  assert d["correction"]["constraints"] == {"align_gripper.depth": 0.015}
  d2 = _diagnosis("grasp_target", _obs(axis=(1.0, 0.0, 0.0)), {"align_gripper.depth": 0.015})
  assert d2["correction"]["constraints"] == {"align_gripper.depth": 0.03}
  top = _diagnosis("grasp_target", _obs(axis=(1.0, 0.0, 0.0)), {"align_gripper.depth": 0.06})
  assert top["correction"]["constraints"] == {"align_gripper.depth": 0.06}
  standing = _diagnosis("grasp_target", _obs(axis=(0.0, 0.0, 1.0)), {})
  assert standing["correction"]["constraints"] == {"align_gripper.depth": 0.015}
  lost = _diagnosis("align_gripper", _obs(visible=False), {})
  assert lost["cause"] == "target_lost" and lost["repair"] == "replan"
  crash = _diagnosis("approach_target", _obs(), {}, status="error")
  assert crash["repair"] == "local"


def test_an_unseen_target_after_a_grasp_or_a_lift_is_not_a_lost_target():
  """The gripper around the target hides it from both cameras (sample 5 of agent_results.md: a
  grasp on nothing and slips were diagnosed target_lost, so the grasp was never corrected)."""
  nothing = _diagnosis("grasp_target", _obs(visible=False), {},
                       reason="closed on nothing: no object between the jaws")  # fmt: skip
  assert nothing["cause"] == "closed_on_nothing"
  # (the axis of the estimate before the grasp: a lying target, corrected downwards)
  assert nothing["correction"]["constraints"] == {"align_gripper.depth": 0.015}
  # A slip: the target was between the pads, so no deeper grasp (it would put the target past
  # the pads' straight part); a re-align asked for before is kept.
  slip = _diagnosis("lift_target", _obs(visible=False, holding=False),
                    {"grasp_target.lower_m": 0.015})  # fmt: skip
  assert slip["cause"] == "slipped" and slip["repair"] == "replan"
  assert slip["correction"]["constraints"] == {}
  slip = _diagnosis("lift_target", _obs(visible=False, holding=False),
                    {"grasp_target.realign": True})  # fmt: skip
  assert slip["correction"]["constraints"] == {"grasp_target.realign": True}
  # Any other action that ends with the target out of view has lost it.
  assert _diagnosis("approach_target", _obs(visible=False), {})["cause"] == "target_lost"


def test_a_grasp_on_nothing_says_which_way_its_correction_moves():
  """The words follow the program: down for a lying target, forward for a standing one, and along
  the fingers' approach where no estimate had an axis (the program moves the grasp centre along
  it, which is forward in a side grasp: it used to say "down" there)."""
  lying = _diagnosis("grasp_target", _obs(axis=(1.0, 0.0, 0.0)), {})
  standing = _diagnosis("grasp_target", _obs(axis=(0.0, 0.0, 1.0)), {})
  unseen = _obs()
  unseen["target"]["axis"] = None
  blind = _diagnosis("grasp_target", _obs(visible=False), {}, obs_before=unseen)
  assert "must go down 0.015 m" in lying["diagnosis"]
  assert "must go forward 0.015 m" in standing["diagnosis"]
  assert "must go along the fingers' approach 0.015 m" in blind["diagnosis"]
  assert blind["correction"]["constraints"] == {"align_gripper.depth": 0.015}


def test_a_rise_that_loses_the_target_is_taken_back():
  """Rising before the alignment (the second out-of-reach correction) can put a floor target
  below the front camera's view: the next correction drops the rise and aligns from above."""
  rise = "r = move_relative(down=-0.3, timeout=20.0)\nr = open_gripper()\n"
  cons = {"align_gripper.rise_m": 0.3, "approach_target.standoff": 0.65}
  d = _diagnosis("align_gripper", _obs(visible=False), cons, reason="target not visible",
                 program=rise)  # fmt: skip
  assert d["cause"] == "view_lost_after_rise" and d["repair"] == "replan"
  assert d["correction"]["constraints"] == {
    "align_gripper.rise_m": 0.0, "align_gripper.height": 0.05, "grasp_target.from_height": 0.05,
  }  # fmt: skip
  # Without a rise, an alignment that loses the target has lost it.
  lost = _diagnosis("align_gripper", _obs(visible=False), {}, reason="target not visible")
  assert lost["cause"] == "target_lost"


def _search_timeout(constraints, program, start):
  """The diagnosis of a locate_target search that timed out, begun at `start`; the vehicle ended
  elsewhere (5 m north-east of it)."""
  action = {"name": "locate_target", "goal": "g", "time_budget_s": 90.0}
  before, after = _obs(visible=False), _obs(visible=False)
  before["vehicle"]["position"] = list(start)
  after["vehicle"]["position"] = [start[0] + 5.0, start[1] + 5.0, start[2]]
  ver = {"passed": False, "checks": [{"name": "post: target.visible is_true", "passed": False,
                                      "evidence": "target.visible = False (want true)"}]}  # fmt: skip
  result = {"status": "ok", "ok": False, "last_result": {"ok": False, "reason": "timeout"}}
  msgs = prompts.diagnosis(action, program, result, ver, before, after, constraints, [])
  return json.loads(HeuristicClient().answer("diagnosis", msgs))


def test_a_search_timeout_escalates_near_the_floor_and_about_where_it_began():
  """pick_pipe0_shallow trial 3 (session 14): seven searches timed out, each diagnosed with the
  correction speed=0.5, the speed the search already flew at; open water drew the exploration
  50 m away from the pipe. Now: near the floor, within a circle about the first failed search's
  start, one size up after each further timeout, the centre kept."""
  first = _search_timeout({}, "r = search_for_target(name='target', timeout=90.0, speed=0.5)\n",
                          (2.244, -0.774, 2.2))  # fmt: skip
  assert first["cause"] == "search_timeout" and first["repair"] == "replan"
  cons = {"radius_m": 4.0, "leg_m": 1.0, "centre": [2.24, -0.77], "altitude": 0.5}
  assert first["correction"]["constraints"] == cons
  # The next search is written with them (Coding gets them without the action's prefix), and may
  # run.
  action = {"name": "locate_target", "goal": "g", "time_budget_s": 90.0}
  msgs = prompts.coding(action, _obs(visible=False), cons, "", instruction="Pick up the pipe",
                        reference=REFERENCE)  # fmt: skip
  code = HeuristicClient().answer("coding", msgs)[len("```python\n") : -3]
  assert validate_program(code, allowed_calls=API) == [], code
  assert "radius_m=4.0" in code and "centre=[2.24, -0.77]" in code and "altitude=0.5" in code

  def ran_under(c):  # the diagnosis gets them as the loop keeps them: "action.param"
    return {f"locate_target.{k}": v for k, v in c.items()}

  second = _search_timeout(ran_under(cons), code, (-4.0, 6.0, 2.2))  # begun elsewhere: same centre
  assert second["correction"]["constraints"] == dict(cons, radius_m=7.0, leg_m=1.5)
  third = _search_timeout(ran_under(dict(cons, radius_m=7.0, leg_m=1.5)), code, (0.0, 0.0, 2.2))
  assert third["correction"]["constraints"] == dict(cons, radius_m=10.0, leg_m=2.0)
  last = _search_timeout(ran_under(dict(cons, radius_m=10.0, leg_m=2.0)), code, (0.0, 0.0, 2.2))
  assert last["correction"]["constraints"] == dict(cons, radius_m=10.0, leg_m=2.0)
  # Session 15's no-memory rerun lost the altitude on every second search: the diagnosis looked
  # for unprefixed keys, so it read the program alone (the second case above). A program that
  # shows none of them (another Coding answer) gets them from the constraints too.
  plain = "r = search_for_target(name='target', timeout=90.0)\n"
  kept = _search_timeout(ran_under(cons), plain, (0.0, 0.0, 2.2))["correction"]["constraints"]
  assert kept["altitude"] == 0.5 and kept["centre"] == [2.24, -0.77] and kept["radius_m"] == 7.0
  # A radius of the program's own: the next size up (under the smallest, between two); beyond the
  # largest, kept.
  for own_r, want in ((2.0, 4.0), (5.0, 7.0), (40.0, 40.0)):
    r = _search_timeout({}, f"r = search_for_target(name='target', radius_m={own_r})\n", (0, 0, 2))
    assert r["correction"]["constraints"]["radius_m"] == want
  # Another action's constraints are not this search's.
  other = _search_timeout({"locate_basket.radius_m": 10.0}, plain, (0.0, 0.0, 2.2))
  assert other["correction"]["constraints"]["radius_m"] == 4.0
  # A search that chose its own altitude (a pipe inspection's, 1.5 m up) keeps it.
  own = _search_timeout({}, "r = search_for_target(name='target', timeout=90.0, altitude=1.5)\n",
                        (0.0, 1.0, 2.0))  # fmt: skip
  assert own["correction"]["constraints"] == {"radius_m": 4.0, "leg_m": 1.0, "centre": [0.0, 1.0]}


def _stalled_obs(altitude):
  o = _obs()
  o["target"].update(range_m=0.6, position=[0.6, 0.0, 2.1])
  o["vehicle"]["altitude_m"] = altitude
  return o


def test_an_approach_that_stalls_in_reach_is_accepted_not_shortened():
  """Sample 5's pick_red_shallow: the approach timed out 12 cm from its goal, 0.16 m above the
  floor with the target 0.6 m away, five times, each corrected to a shorter standoff (floored at
  0.4 m) until the time limit. In reach, the correction is to accept the reach, rising first."""
  d = _diagnosis("approach_target", _stalled_obs(0.16), {"approach_target.standoff": 0.4},
                 reason="timeout")  # fmt: skip
  assert d["cause"] == "stalled_in_reach" and d["repair"] == "local"
  assert d["correction"]["constraints"] == {"accept_in_reach": True, "clear_floor_m": 0.35}
  high = _diagnosis("approach_target", _stalled_obs(0.6), {}, reason="timeout")
  assert high["correction"]["constraints"] == {"accept_in_reach": True}
  far = _obs()  # range 3.0 m: still out of reach, a shorter standoff
  assert _diagnosis("approach_target", far, {}, reason="timeout")["cause"] == "not_in_range"


class _LiftRobot:
  """A lift that keeps or loses the object (the robot API's names)."""

  def __init__(self, holds):
    self.holds, self.calls = holds, []

  def lift(self, height=0.1, timeout=30.0):
    self.calls.append("lift")
    return Result(self.holds, "ok" if self.holds else "the object is no longer held", {}, 6.0)

  def hold_station(self, seconds):
    self.calls.append("hold_station")
    return Result(True, "ok", {}, seconds)


@pytest.mark.parametrize("holds", [True, False])
def test_the_lift_holds_only_what_it_still_holds(holds):
  """A slip during the lift is the program's result (its last result is the lift's failure, not
  the "ok" of a hold after it), and it wastes no hold."""
  action = {"name": "lift_target", "goal": "g", "time_budget_s": 60.0}
  code = HeuristicClient().answer(
    "coding", prompts.coding(action, _obs(holding=True), {}, "", instruction="Pick up the red "
                             "object", reference=REFERENCE))  # fmt: skip
  src = code.split("```python\n", 1)[1].rsplit("```", 1)[0]
  assert validate_program(src, allowed_calls=API) == [], src
  robot = _LiftRobot(holds)
  res = run_program(src, {"lift": robot.lift, "hold_station": robot.hold_station})
  assert res.status == "ok" and res.ok == holds, res
  assert robot.calls == (["lift", "hold_station"] if holds else ["lift"])


class _StallingRobot:
  """An approach that always times out with the target 0.6 m away (the robot API's names)."""

  def __init__(self):
    self.calls = []

  def move_relative(self, forward=0.0, right=0.0, down=0.0, turn_deg=0.0, speed=0.3, timeout=60.0):
    self.calls.append(("move_relative", down))
    return Result(True, "ok", {}, 1.0)

  def approach_target(self, name="target", standoff=0.6, timeout=90.0):
    self.calls.append(("approach_target", timeout))
    return Result(False, "timeout", {}, timeout)

  def target(self, name="target"):
    return {"visible": True, "range_m": 0.6, "position": [0.6, 0.0, 2.1]}

  def hold_station(self, seconds):
    self.calls.append(("hold_station", seconds))
    return Result(True, "ok", {}, seconds)


@pytest.mark.parametrize("altitude", [0.16, None])
def test_the_corrected_approach_program_rises_and_accepts_the_reach(altitude):
  action = {"name": "approach_target", "goal": "g", "time_budget_s": 90.0}
  cons = {"accept_in_reach": True, "clear_floor_m": 0.35, "standoff": 0.4}
  code = HeuristicClient().answer(
    "coding", prompts.coding(action, _stalled_obs(altitude), cons, "", instruction="Pick up the "
                             "red object", reference=REFERENCE))  # fmt: skip
  src = code.split("```python\n", 1)[1].rsplit("```", 1)[0]
  assert validate_program(src, allowed_calls=API) == [], src
  robot = _StallingRobot()
  fns = {
    n: getattr(robot, n) for n in ("move_relative", "approach_target", "target", "hold_station")
  }
  res = run_program(src, fns)
  assert res.status == "ok" and res.ok, res
  names = [c[0] for c in robot.calls]
  assert names == (["move_relative"] if altitude else []) + ["approach_target", "hold_station"]
  if altitude:
    assert robot.calls[0][1] == pytest.approx(-(0.35 - 0.16))
  # Uncorrected, the same stall fails the program (the loop then diagnoses it).
  plain = HeuristicClient().answer(
    "coding", prompts.coding(action, _stalled_obs(altitude), {}, "", instruction="Pick up the "
                             "red object", reference=REFERENCE))  # fmt: skip
  src = plain.split("```python\n", 1)[1].rsplit("```", 1)[0]
  assert not run_program(src, fns).ok


class _AlignedRobot:
  """After an alignment: the gripper around a standing target that neither camera sees."""

  CENTRE = [0.58, 0.01, 0.12]

  def __init__(self, approach):
    self.calls = []
    self.approach = approach

  def gripper_state(self):
    return {
      "opening_m": 0.05,
      "holding": False,
      "grasp_center_frd": list(self.CENTRE),
      "approach_frd": list(self.approach),
    }

  def move_end_effector(self, x, y, z, frame="body", approach=None, timeout=20.0):
    self.calls.append(("move_end_effector", (x, y, z), frame))
    return Result(True, "ok", {}, 2.0)

  def close_gripper(self, force=None, timeout=5.0):
    self.calls.append(("close_gripper",))
    return Result(True, "ok", {}, 1.0)


@pytest.mark.parametrize(
  "cons,approach,offset",
  [
    ({"forward_m": 0.03}, (1.0, 0.0, 0.0), (0.03, 0.0, 0.0)),  # side grasp: forward
    ({"lower_m": 0.015, "from_height": 0.1}, (0.0, 0.0, 1.0), (0.0, 0.0, 0.115)),  # from above
    # "lower" asked of a side grasp (no axis seen, so the diagnosis could not tell): still deeper
    ({"lower_m": 0.02}, (1.0, 0.0, 0.0), (0.02, 0.0, 0.0)),
  ],
)
def test_a_deeper_grasp_moves_the_gripper_even_with_the_target_hidden(cons, approach, offset):
  """Sample 6: the deeper-grasp correction offset the target's estimate, which the aligned gripper
  hides (position None), so it was a no-op. It now moves the grasp centre from where the arm's
  joints put it, along the fingers' approach in the body frame."""
  action = {"name": "grasp_target", "goal": "g", "time_budget_s": 30.0}
  obs = _obs(visible=False)
  code = HeuristicClient().answer(
    "coding", prompts.coding(action, obs, cons, "", instruction="Pick up the red object",
                             reference=REFERENCE))  # fmt: skip
  src = code.split("```python\n", 1)[1].rsplit("```", 1)[0]
  assert validate_program(src, allowed_calls=API) == [], src
  robot = _AlignedRobot(approach)
  fns = {n: getattr(robot, n) for n in ("gripper_state", "move_end_effector", "close_gripper")}
  res = run_program(src, fns)
  assert res.status == "ok" and res.ok, (res, src)
  (name, goal, frame), close = robot.calls
  want = [c + o for c, o in zip(_AlignedRobot.CENTRE, offset, strict=True)]
  assert name == "move_end_effector" and frame == "body" and close == ("close_gripper",)
  assert goal == pytest.approx(want, abs=1e-4)


def test_deterministic():
  msgs = prompts.policy_plan({"time_limit_s": 600}, "Pick up the pipe", _obs(), ["x"])
  assert HeuristicClient().answer("policy", msgs) == HeuristicClient().answer("policy", msgs)


def test_instruction_parsing():
  assert task_kind("Transfer the red object to the basket") == ("transport", ["red"], ["basket"])
  assert task_kind("Go to the water tower")[0] == "navigate"
  assert task_kind("Follow the boat")[0] == "track"
  sigs = api_signatures("### move_to(x: float, y: float, speed: float = 0.3) -> Result\n")
  assert sigs == {"move_to": {"x": "", "y": "", "speed": "0.3"}}


def test_imports_nothing_but_the_llm_layer():
  """No ground truth can reach it: it imports no simulator, task, robot or agent module."""
  src = Path(heuristic.__file__).read_text()
  mods = set()
  for node in ast.walk(ast.parse(src)):
    if isinstance(node, ast.ImportFrom) and node.module:
      mods.add(node.module)
    elif isinstance(node, ast.Import):
      mods.update(a.name for a in node.names)
  ours = {m for m in mods if m.startswith("aquacap_mjx")}
  assert ours <= {"aquacap_mjx.llm.protocol"}, ours


@pytest.mark.parametrize("task_id", [t.id for t in suite.suite("smoke")])
def test_open_loop_and_single_agent_answers_validate(task_id):
  task = suite.get_task(task_id)
  obs = _obs(landmarks=LANDMARKS)
  c = HeuristicClient()
  text = c.answer("coding", prompts.open_loop({"time_limit_s": task.time_limit_s},
                                               task.instruction, obs, REFERENCE))  # fmt: skip
  code = text[len("```python\n") : -3]
  assert "one program for the whole task" in code
  assert validate_program(code, allowed_calls=API) == []
  plan = json.loads(c.answer("policy", prompts.single_agent({"time_limit_s": task.time_limit_s},
                                                            task.instruction, obs, [], {}, None,
                                                            REFERENCE)))  # fmt: skip
  assert plan["actions"] and all(validate_program(a["code"], allowed_calls=API) == []
                                 for a in plan["actions"])  # fmt: skip


# --- navigation: plans and programs against hand-written expectations ----------------------------


def _nav_obs(lm_name, lm):
  o = _obs(visible=False)
  o["landmarks"] = {lm_name: lm, "pool_pipe_start": LANDMARKS["pipe_start"]}
  o["target"] = {"name": lm_name, "visible": lm["visible"], "position": lm["position"]}
  return o


def _calls(code):
  """[(function, {kwarg: value})] of a program's top-level calls."""
  out = []
  for node in ast.walk(ast.parse(code)):
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
      out.append((node.func.id, {k.arg: ast.literal_eval(k.value) for k in node.keywords}))
  return out


def _plan_and_code(instruction, obs, time_left=180.0, time_limit=180.0):
  """The heuristic's plan for a fresh task and each action's program (checked valid)."""
  c = HeuristicClient()
  task = {"time_limit_s": time_limit, "time_left_s": time_left}
  plan = parse_plan(c.answer("policy", prompts.policy_plan(task, instruction, obs, [])))
  codes = []
  for a in plan.actions:
    msgs = prompts.coding(a.model_dump(mode="json"), obs, {}, "", instruction=instruction,
                          reference=REFERENCE)  # fmt: skip
    code = c.answer("coding", msgs)[len("```python\n") : -3]
    assert validate_program(code, allowed_calls=API) == [], code
    codes.append(code)
  return plan, codes


def test_a_tracked_landmark_is_flown_to_without_a_search():
  # Out of view but seen before (perception keeps its fused position): one closed-loop flight to
  # 0.5 m above the docking marker, not a search and not a blind leg.
  tracked = {"visible": False, "range_m": 9.0, "bearing_deg": 140.0, "position": [8.3, 0.0, 3.8],
             "tracked": True, "seen_s_ago": 4.0}  # fmt: skip
  plan, codes = _plan_and_code("Go to the charge station", _nav_obs("charge_station", tracked))
  assert [a.name for a in plan.actions] == ["goto_charge_station"]
  assert plan.actions[0].time_budget_s == pytest.approx(175.0)
  (fn, kw), *_ = _calls(codes[0])
  assert fn == "navigate_to_target"
  assert kw["name"] == "charge_station" and kw["height"] == 0.5 and kw["standoff"] == 0.0


def test_an_unseen_landmark_is_searched_for_first():
  unseen = {"visible": False, "range_m": None, "bearing_deg": None, "position": None}
  plan, codes = _plan_and_code("Go to the charge station", _nav_obs("charge_station", unseen))
  assert [a.name for a in plan.actions] == ["locate_charge_station", "goto_charge_station"]
  assert plan.actions[0].postconditions[0].field == "landmarks.charge_station.position"
  assert [fn for fn, _ in _calls(codes[0])] == ["search_for_target"]
  assert _calls(codes[0])[0][1]["name"] == "charge_station"


def test_the_tower_is_approached_to_a_standoff_at_its_seen_height():
  seen = {"visible": True, "range_m": 14.0, "bearing_deg": 10.0, "position": [12.0, -6.5, 4.5]}
  plan, codes = _plan_and_code("Go to the water tower", _nav_obs("water_tower", seen))
  assert [a.name for a in plan.actions] == ["goto_water_tower"]
  (fn, kw), *_ = _calls(codes[0])
  assert fn == "navigate_to_target" and kw["standoff"] == 1.0 and kw["height"] == 0.0
