"""The heuristic backend's inspection and scan programs: a pipe is sought low and inspected along
its length from above (inspect_pipe), a hull is scanned in two rings (orbit_target above the top,
then lower and wider); checked against the hand-written expectations of heuristic.py's constants."""

from __future__ import annotations

import ast

from aquacap_mjx.agent import apiref, prompts
from aquacap_mjx.llm import heuristic
from aquacap_mjx.llm.heuristic import HeuristicClient
from tests.llm.test_heuristic import _obs
from tests.llm.test_heuristic import _plan_and_code as _plan_and_code_for

REFERENCE = apiref.render_reference()
API = frozenset(apiref.api_functions())


def _calls(code):
  """[(function, {kwarg: literal value or the source text of an expression})]."""
  out = []
  for node in ast.walk(ast.parse(code)):
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in API:
      kw = {}
      for k in node.keywords:
        try:
          kw[k.arg] = ast.literal_eval(k.value)
        except ValueError:
          kw[k.arg] = ast.unparse(k.value)
      out.append((node.func.id, kw))
  return out


def _plan_and_code(instruction, obs, time_left=360.0):
  return _plan_and_code_for(instruction, obs, time_left=time_left, time_limit=360.0)


def _landmark_obs(name, visible):
  o = _obs(visible=False)
  lm = {"visible": visible, "range_m": 4.0 if visible else None, "bearing_deg": 0.0 if visible
        else None, "position": [3.0, 0.0, 9.6] if visible else None}  # fmt: skip
  o["landmarks"] = {name: lm}
  o["target"] = {"name": name, "visible": visible, "position": lm["position"]}
  return o


def test_an_unseen_pipe_is_sought_low_then_inspected_along_its_length():
  plan, codes = _plan_and_code("Inspect the pipe", _landmark_obs("sea_pipe_start", False))
  assert [a.name for a in plan.actions] == ["locate_target", "survey_pipe"]
  (fn, kw), *_ = _calls(codes[0])
  assert fn == "search_for_target" and kw["name"] == "sea_pipe_start"
  assert kw["altitude"] == heuristic.PIPE_SEARCH_ALTITUDE_M == 1.5
  (fn, kw), *_ = _calls(codes[1])
  assert fn == "inspect_pipe" and kw["name"] == "sea_pipe_start"
  assert (kw["height"], kw["view_m"]) == (0.6, 1.6)


def test_a_landmark_search_for_navigation_is_not_sent_low():
  o = _landmark_obs("charge_station", False)
  _, codes = _plan_and_code("Go to the charge station", o)
  (fn, kw), *_ = _calls(codes[0])
  assert fn == "search_for_target" and "altitude" not in kw


def test_a_ship_is_scanned_in_two_rings_within_the_action_budget():
  plan, codes = _plan_and_code("Scan the ship", _landmark_obs("wreck", True), time_left=270.0)
  assert [a.name for a in plan.actions] == ["scan_ship"]
  budget = plan.actions[0].time_budget_s
  calls = _calls(codes[0])
  assert [fn for fn, _ in calls] == ["orbit_target", "orbit_target"]
  (_, high), (_, low) = calls
  assert (high["standoff"], high["height"]) == (2.0, 0.5)  # just above the top
  assert (low["standoff"], low["height"]) == (2.5, -1.5)  # lower and wider
  assert high["timeout"] == round(0.45 * budget, 1)
  # The lower ring gets what is left of the action's time (the first ring's elapsed time off).
  assert low["timeout"] == f"max(1.0, {budget - 1.0!r} - r.elapsed_s)"


def test_a_correction_on_the_scan_flies_the_ring_it_names():
  o = _landmark_obs("wreck", True)
  c = HeuristicClient()
  action = {"name": "scan_ship", "goal": "g", "preconditions": [], "postconditions": [],
            "time_budget_s": 100.0}  # fmt: skip
  msgs = prompts.coding(action, o, {"standoff": 3.0, "height": 1.0}, "", instruction="Scan the ship",
                        reference=REFERENCE)  # fmt: skip
  code = c.answer("coding", msgs)[len("```python\n") : -3]
  calls = _calls(code)
  assert len(calls) == 1 and calls[0][1]["standoff"] == 3.0 and calls[0][1]["timeout"] == 100.0
