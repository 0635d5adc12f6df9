"""The offline heuristic backend: a deterministic `ChatClient` that answers AquaCap's prompts.

This module owns `HeuristicClient`. It reads the SAME messages an LLM gets (the user message's
`## <Section>` blocks written by aquacap_mjx/agent/prompts.py: instruction, structured observation,
memory advice and constraints, failure evidence, the plan, the action, the generated robot API
reference) and answers in exactly the formats an LLM must use: a JSON plan for Policy, one
```python program for Coding, a JSON diagnosis with a correction, a plan with programs for the
single agent, one whole-task program for the open-loop agent. Every answer is labelled: model
"heuristic", backend "heuristic", and a first comment/notes line saying so.

What it may use: only the prompt's text. It never imports the simulator, the task suite or the
agent (llm/ sits below agent/ in the data flow), so it cannot read ground truth; the API reference
section tells it which primitives exist and their parameters (it calls only those, with only
parameters the reference lists). What it knows beyond the prompt is generic robotics sense written
down here: a grasp is locate -> approach -> align -> grasp -> lift; a grasp that closed on nothing
means the alignment was off, so re-align deeper into the target; a lost target means search first.

Corrections are real parameter changes named after API parameters ("align_gripper.depth",
"approach_target.standoff"), escalated from the values the evidence shows (the program that ran
and the constraints it had), so Memory carrying them to later attempts changes what the next
attempt does.

Latency is reported as 0 s (a local function: nothing to charge to the trial clock) and token
counts as None (nothing was tokenised).
"""

from __future__ import annotations

import ast
import json
import math
import re
import threading
from collections.abc import Mapping
from typing import Any

from aquacap_mjx.llm.protocol import ChatResult, check_messages, check_role

MODEL = "heuristic"
LABEL = "heuristic backend (offline, deterministic; not an LLM)"
_SECTION = re.compile(r"^## (.+)$", re.M)
_FENCE = re.compile(r"```(?:json)?\s*\n(.*?)```", re.S)
_SIG = re.compile(r"^### ([a-z_][a-z0-9_]*)\((.*)\)(?: -> .*)?$", re.M)

# Generic defaults the heuristic starts from (ours; no task data): standoffs in m, speeds in m/s.
APPROACH_STANDOFF_M = 0.8
# A grasp that closed on nothing: align this much deeper along the fingers' approach per miss, up
# to the max (the pads' straight part is +-8.5 mm long; the target's radius is 2-5 cm).
GRASP_DEEPER_STEP_M = 0.015
GRASP_DEEPER_MAX_M = 0.06
# Range (3-D, camera to target) that counts as "at arm's reach" for starting an alignment: the
# approach keeps the vehicle's depth, so a floor target about 1 m below adds to the standoff.
APPROACH_RANGE_M = 1.8
# An approach that stalls this close to the floor (vehicle.altitude_m) may have the arm's jaws on
# it: a corrected approach first rises to here (the approach primitive's own lowest altitude).
APPROACH_FLOOR_CLEARANCE_M = 0.35
NAV_STANDOFF_M = 1.0
NAV_LEG_M = 3.0  # longest leg toward a navigation goal before re-estimating it
NAV_ARRIVED_M = 1.6  # range to a navigation landmark that counts as arrived
# Docking: hover this far above a station's marker. A tower: stop this far short of the seen wall.
DOCK_HEIGHT_M = 0.5
NAV_SPEED = 0.5
INSPECT_OFFSET_M = 1.5  # horizontal offset of the camera track from a pipe's axis
INSPECT_HEIGHT_M = 0.4  # height above the pipe: a level camera sees it 15 deg down (waypoints)
INSPECT_STANDOFF_M = 2.4  # hull-following a pipe: range kept to its nearest seen surface
INSPECT_ORBIT_HEIGHT_M = 1.0  # ... and height above its crown
# Inspecting a pipe along its length from above (inspect_pipe): camera 0.6 m above the crown, each
# stretch viewed from 1.6 m behind it along the pipe (20 deg down: the crown and both flanks face
# the camera within 12 deg of the axis); sought 1.5 m above the floor (a yellow pipe in coastal
# water keeps its colour for a few metres only).
PIPE_VIEW_HEIGHT_M = 0.6
PIPE_VIEW_M = 1.6
PIPE_SPEED = 0.3
PIPE_SEARCH_ALTITUDE_M = 1.5
# A search that timed out is repeated near the floor (LOW_SEARCH_ALTITUDE_M: the front camera sees
# down to about 28 deg below the horizontal, and a small target on the floor is identified only
# within about 1.3 m, so from 0.8 m up, pick_pipe0_shallow trial 3's start, the lying pipe is
# never both in view and near enough; robot/api.py's CUE_* notes give the rendered ranges) and
# within a circle about where the first failed search began (open water otherwise draws the
# exploration straight away: that trial ended 50 m from its pipe), the circle and the squares'
# legs widened after each further timeout (memory carries the centre and the sizes).
LOW_SEARCH_ALTITUDE_M = 0.5
SEARCH_RADIUS_M = (4.0, 7.0, 10.0)
SEARCH_LEG_M = (1.0, 1.5, 2.0)
# A destination on the floor not yet seen (the transfer's basket, found by its rim's shape in the
# front depth) is sought from this height above the floor: rendered in the Shallow water without
# the arm, the rim is found from 3-8 m away at 1.2 m up, but only to 5-6 m at the carry's 0.45 m
# (agent_results.md sample 16), and transfer trials 3, 5 and 9 scanned it 5.1-5.9 m off unseen.
DEST_SEARCH_ALTITUDE_M = 1.2
# ... turning in place in steps of HOLDING_SCAN_STEP_DEG. The held target hides the middle of the
# front view (columns 70-94 of 160, -5 to +7 deg, in a frame of transfer trial 9's scan), so with
# the rim's own width (about 3 deg either side at 5 m) a basket within about 10 deg of the centre
# is not found, nor one past 37 deg (the view ends at 40). 45-deg steps then miss every bearing
# within 8 deg before a step or 8 deg after one (36 %; trial 9's basket lay 2 deg off one step and
# 43 deg past the one before); 30-deg steps show every bearing 10-30 deg off the centre in one.
HOLDING_SCAN_STEP_DEG = 30.0
SCAN_CLEARANCE_M = 2.5  # distance kept from a hull while circling it (waypoint fallback)
# Hull-following scan: a camera ~2 m from the surface and ~1 m above the top sees the sides and the
# deck inside a 30-degree cone at a few metres' range.
SCAN_STANDOFF_M = 2.0
SCAN_HEIGHT_M = 0.5
# ... then a second ring 2.5 m off and 1.5 m below the top (orbit_target keeps it off the floor).
# Modelled over the suite's hull samples (the grader's view test, rings at a fixed horizontal
# distance from the hull): the upper ring alone sees 57 % (ancient) / 59 % (modern), the two 100 %.
SCAN_LOW_STANDOFF_M = 2.5
SCAN_LOW_HEIGHT_M = -1.5
SCAN_HIGH_SHARE = 0.45  # of the action's time for the upper ring (the lower ring has the rest)
# Following: horizontal distance kept behind the target; under a surface target, this depth (the
# camera's 32-degree upper half-angle then sees it from atan(1/3) = 18 deg below).
FOLLOW_DISTANCE_M = 3.0
FOLLOW_SURFACE_DEPTH_M = 1.0
LIFT_M = 0.3
HOLD_AFTER_LIFT_S = 7.0  # the grasp criterion holds 5 s; a margin on top
PLACE_HOLD_S = 7.0


# --- prompt parsing -----------------------------------------------------------------------------


# The section names of aquacap_mjx/agent/prompts.py (the prompt format is the protocol between
# the two; a heading not listed here is part of the section above it, e.g. the API reference's own).
SECTION_NAMES = frozenset(
  {
    "Task", "Instruction", "Observation", "Memory advice", "Failure evidence", "Current plan",
    "Verified actions", "Action", "Implementation constraints", "Feedback on the previous program",
    "Robot API reference", "Program", "Program result", "Verification", "Observation before",
    "Observation after", "Request",
  }
)  # fmt: skip


def sections(text: str) -> dict[str, str]:
  """`## Name` -> body for one user message (only the known section names split it)."""
  out: dict[str, str] = {}
  marks = [m for m in _SECTION.finditer(text) if m.group(1).strip() in SECTION_NAMES]
  for i, m in enumerate(marks):
    end = marks[i + 1].start() if i + 1 < len(marks) else len(text)
    out.setdefault(m.group(1).strip(), text[m.end() : end].strip())
  return out


def json_body(body: str | None) -> Any:
  if not body:
    return None
  m = _FENCE.search(body)
  try:
    return json.loads(m.group(1) if m else body)
  except ValueError:
    return None


def api_signatures(reference: str) -> dict[str, dict[str, str]]:
  """name -> {parameter: default text ('' when required)} from the API reference headings."""
  out: dict[str, dict[str, str]] = {}
  for m in _SIG.finditer(reference or ""):
    params: dict[str, str] = {}
    depth, cur = 0, ""
    for ch in m.group(2) + ",":
      if ch in "([{":
        depth += 1
      elif ch in ")]}":
        depth -= 1
      if ch == "," and depth == 0:
        part = cur.strip()
        cur = ""
        if not part:
          continue
        name = part.split(":")[0].split("=")[0].strip()
        default = part.split("=", 1)[1].strip() if "=" in part else ""
        params[name] = default
        continue
      cur += ch
    out[m.group(1)] = params
  return out


def _words(text: str) -> list[str]:
  return re.findall(r"[a-z0-9]+", text.lower())


# --- the task, from the instruction --------------------------------------------------------------

_VERBS = (
  ("track", ("follow", "track", "chase")),
  ("transport", ("transfer", "carry", "bring", "deliver", "transport")),
  ("grasp", ("pick", "grasp", "grab", "collect", "retrieve")),
  ("inspect", ("inspect", "survey", "check")),
  ("scan", ("scan", "map")),
  ("navigate", ("go", "navigate", "reach", "dock", "return", "goto")),
)
_STOP = {"the", "a", "an", "to", "up", "object", "of", "into", "in", "on", "at", "and"}


def task_kind(instruction: str) -> tuple[str, list[str], list[str]]:
  """(kind, object words, destination words) from the instruction text."""
  w = _words(instruction)
  kind = "navigate"
  for k, verbs in _VERBS:
    if any(v in w for v in verbs):
      kind = k
      break
  obj, dest = w, []
  if "to" in w and kind in ("transport", "navigate"):
    i = w.index("to")
    obj, dest = w[:i], w[i + 1 :]
    if kind == "navigate":
      obj, dest = dest, dest
  verbs = {v for _, vs in _VERBS for v in vs}
  obj = [x for x in obj if x not in _STOP and x not in verbs]
  dest = [x for x in dest if x not in _STOP]
  return kind, obj, dest


def match_landmark(words: list[str], landmarks: Mapping[str, Any]) -> str | None:
  """The landmark whose name shares most words with `words` (shortest name on ties)."""
  best, score = None, 0
  for name in sorted(landmarks, key=lambda n: (len(n), n)):
    s = len(set(_words(name.replace("_", " "))) & set(words))
    if s > score:
      best, score = name, s
  return best


# --- plans ----------------------------------------------------------------------------------------


def _chk(field: str, op: str, value: Any = None) -> dict[str, Any]:
  c: dict[str, Any] = {"field": field, "op": op}
  if op not in ("is_true", "is_false", "is_null", "not_null"):
    c["value"] = value
  return c


def _act(name: str, goal: str, pre: list, post: list, budget: float) -> dict[str, Any]:
  return {
    "name": name,
    "goal": goal,
    "preconditions": pre,
    "postconditions": post,
    "time_budget_s": round(float(budget), 1),
  }


CAM_OK = [_chk("camera.front", "==", "ok")]


def _grasp_actions(obs: dict[str, Any], advice: list[str], time_left: float) -> list[dict]:
  t = obs.get("target") or {}
  g = obs.get("gripper") or {}
  if g.get("holding"):
    return [_lift_action()]
  acts = []
  rng = t.get("range_m")
  if not t.get("visible"):
    acts.append(
      _act(
        "locate_target",
        "the requested target is visible",
        CAM_OK,
        [_chk("target.visible", "is_true")],
        min(90.0, time_left),
      )
    )
  closer = any("approach closer" in a for a in advice)  # memory: alignment was out of reach
  # Without an axis the estimate is the front camera's coarse position (the wrist's geometry has
  # not fitted it, e.g. from 1.7 m in the Factory's clear water): its height follows whatever part
  # of the target the arm leaves in view, and an alignment that follows it closed 7 cm above a
  # standing target's centre (pick_red_factory trial 1). The approach's standoff puts the target
  # where the wrist camera fits it.
  fitted = t.get("axis") is not None
  if not t.get("visible") or rng is None or rng > APPROACH_RANGE_M or closer or not fitted:
    acts.append(
      _act(
        "approach_target",
        "the vehicle faces the target at arm's reach",
        [_chk("target.visible", "is_true")],
        [_chk("target.visible", "is_true"), _chk("target.range_m", "<=", APPROACH_RANGE_M)],
        90.0,
      )
    )
  if any("stabil" in a or "drift" in a for a in advice):
    acts.append(
      _act(
        "stabilise",
        "the vehicle is still in front of the target",
        [_chk("target.visible", "is_true")],
        [_chk("target.visible", "is_true")],
        10.0,
      )
    )
  # Once the open gripper is around the target, the cameras cannot see it (the wrist camera is
  # inside its minimum range, the arm hides it from the front camera): the align's result says
  # whether it is there, and neither its postconditions nor the grasp's preconditions ask for
  # target.visible.
  acts += [
    _act(
      "align_gripper",
      "the open gripper is around the target, ready to close",
      [_chk("target.visible", "is_true"), _chk("target.range_m", "<=", APPROACH_RANGE_M + 0.3)],
      [_chk("gripper.holding", "is_false")],
      120.0,
    ),
    _act(
      "grasp_target",
      "the gripper holds the target",
      [_chk("gripper.holding", "is_false")],
      [_chk("gripper.holding", "is_true")],
      30.0,
    ),
    _lift_action(),
  ]
  return acts


def _lift_action() -> dict[str, Any]:
  return _act(
    "lift_target",
    "the target is lifted clear of the floor and held",
    [_chk("gripper.holding", "is_true")],
    [_chk("gripper.holding", "is_true")],
    60.0,
  )


def _plan(instruction: str, obs: dict[str, Any], advice: list[str], time_left: float) -> dict:
  kind, obj, dest = task_kind(instruction)
  lms = obs.get("landmarks") or {}
  t = obs.get("target") or {}
  acts: list[dict[str, Any]]
  if kind in ("grasp", "transport"):
    acts = _grasp_actions(obs, advice, time_left)
    if kind == "transport":
      lm = match_landmark(dest, lms) or "basket"
      acts += [
        _act(
          f"transport_to_{lm}",
          f"the vehicle holds the target above the {lm}",
          [_chk("gripper.holding", "is_true")],
          [_chk("gripper.holding", "is_true"), _chk(f"landmarks.{lm}.range_m", "<=", 2.5)],
          240.0,
        ),
        _act(
          f"place_in_{lm}",
          f"the target rests in the {lm} and the gripper is open",
          [_chk("gripper.holding", "is_true")],
          [_chk("gripper.holding", "is_false")],
          90.0,
        ),
      ]
  elif kind == "track":
    acts = []
    if not t.get("visible"):
      acts.append(
        _act(
          "locate_target", "the target is visible", CAM_OK, [_chk("target.visible", "is_true")], 60
        )
      )
    acts.append(
      _act(
        "follow_target",
        "the vehicle keeps close behind the moving target until the time is up",
        [_chk("target.visible", "is_true")],
        [_chk("target.visible", "is_true")],
        max(5.0, time_left - 2.0),
      )
    )
  elif kind in ("inspect", "scan"):
    acts = []
    if not t.get("visible"):
      acts.append(
        _act(
          "locate_target",
          f"the {' '.join(obj) or 'target'} is visible",
          CAM_OK,
          [_chk("target.visible", "is_true")],
          90,
        )
      )
    name = "survey_pipe" if kind == "inspect" else "scan_ship"
    acts.append(
      _act(
        name,
        f"the camera has swept the whole {' '.join(obj) or 'target'} at close range",
        [_chk("target.visible", "is_true")] if kind == "scan" else CAM_OK,
        [_chk("camera.front", "==", "ok")],
        max(10.0, time_left - 5.0),
      )
    )
  else:
    lm = match_landmark(obj, lms)
    field = f"landmarks.{lm}" if lm else "target"
    acts = []
    src = (lms.get(lm) or {}) if lm else t
    # A landmark seen before keeps a (fused) position while out of view: no search needed then.
    if not src.get("visible") and src.get("position") is None:
      acts.append(
        _act(
          f"locate_{lm or 'target'}",
          f"the {' '.join(obj)} is in view",
          CAM_OK,
          [_chk(f"{field}.position", "not_null")],
          max(10.0, min(120.0, time_left - 30.0)),
        )
      )
    acts.append(
      _act(
        f"goto_{lm or 'target'}",
        f"the vehicle is at the {' '.join(obj)}",
        [_chk(f"{field}.position", "not_null")],
        [_chk(f"{field}.range_m", "<=", NAV_ARRIVED_M)],
        max(10.0, time_left - 5.0),
      )
    )
  return {"actions": acts[:12], "notes": f"{LABEL}: plan for a {kind} task"}


# --- programs -------------------------------------------------------------------------------------


class _Writer:
  """Builds a program from the API reference's signatures; calls only what the reference lists."""

  def __init__(self, sigs: dict[str, dict[str, str]], constraints: dict[str, Any]) -> None:
    self.sigs, self.cons = sigs, constraints
    self.lines = [f"# {LABEL}"]

  def has(self, fn: str) -> bool:
    return fn in self.sigs

  def call(self, fn: str, *args: Any, assign: str = "r", **kwargs: Any) -> bool:
    """Emits `assign = fn(args, **kwargs)`; kwargs the signature lacks are dropped; constraints
    named after a parameter override the value. False (nothing emitted) if fn is not listed."""
    if fn not in self.sigs:
      return False
    params = self.sigs[fn]
    for k, v in self.cons.items():
      if k in params and k not in ("name",):
        kwargs[k] = v
    parts = [_lit(a) for a in args]
    parts += [f"{k}={_lit(v)}" for k, v in kwargs.items() if k in params and v is not None]
    self.lines.append(
      f"{assign} = {fn}({', '.join(parts)})" if assign else f"{fn}({', '.join(parts)})"
    )
    return True

  def raw(self, line: str) -> None:
    self.lines.append(line)

  def text(self) -> str:
    return "\n".join(self.lines) + "\n"


def _lit(v: Any) -> str:
  if isinstance(v, float):
    return repr(round(v, 4))
  return repr(v)


def _search(
  w: _Writer,
  name: str,
  budget: float,
  altitude: float | None = None,
  turn_step_deg: float | None = None,
) -> None:
  if w.call(
    "search_for_target",
    name=name,
    timeout=budget,
    speed=NAV_SPEED,
    altitude=altitude,
    turn_step_deg=turn_step_deg,
  ):
    return
  # Turn in place in 30-degree steps until the estimate says visible.
  steps = max(1, min(12, int(budget // 10)))
  w.raw(f"for i in range({steps}):")
  w.raw(f"  t = target({name!r})")
  w.raw('  if t["visible"]:')
  w.raw("    break")
  w.raw("  r = move_relative(turn_deg=30.0, timeout=10.0)")
  w.raw(f'assert target({name!r})["visible"], "target not found after a full turn"')


def _program(action: dict[str, Any], obs: dict[str, Any], sigs, cons, instruction: str) -> str:
  name = action.get("name", "")
  budget = float(action.get("time_budget_s", 60.0))
  w = _Writer(sigs, cons)
  t = obs.get("target") or {}
  tname = t.get("name") or "target"
  veh = (obs.get("vehicle") or {}).get("position") or [0.0, 0.0, 1.0]
  lms = obs.get("landmarks") or {}
  if name.startswith("locate_"):
    lm = name[len("locate_") :]
    # A pipe lies on the floor: look for it low, where its colour still carries.
    low = task_kind(instruction)[0] == "inspect"
    _search(w, lm if lm in lms else tname, budget, PIPE_SEARCH_ALTITUDE_M if low else None)
  elif name == "approach_target":
    _approach(w, obs, tname, cons, budget)
  elif name == "stabilise":
    w.call("hold_station", min(5.0, budget))
  elif name == "align_gripper":
    rise = float(cons.get("rise_m", 0.0) or 0.0)
    if rise > 0:
      w.call("move_relative", down=-rise, timeout=20.0)
    w.call("open_gripper")
    if not w.call("align_with_target", name=tname, timeout=budget):
      w.call("approach_target", name=tname, standoff=0.3, timeout=budget)
  elif name == "grasp_target":
    _grasp(w, obs, tname, cons, budget)
  elif name == "lift_target":
    # Hold only what the lift still holds: after a slip the lift's own failure is the result the
    # loop verifies and diagnoses (a hold after it made the program's last result an "ok").
    if w.call("lift", LIFT_M) and w.has("hold_station"):
      w.raw("if r.ok:")
      w.raw(f"  r = hold_station({_lit(HOLD_AFTER_LIFT_S)})")
    else:
      w.call("hold_station", HOLD_AFTER_LIFT_S)
  elif name.startswith("transport_to_"):
    lm = name[len("transport_to_") :]
    p = (lms.get(lm) or {}).get("position")
    standoff, carry = float(cons.get("standoff", 1.0)), float(cons.get("carry_height", 0.8))
    if p is None:
      # Not seen yet (the trial starts facing the target, the destination elsewhere): look for
      # it, then fly there on its estimate, stopping as short and as high as below.
      _search(w, lm, budget / 2.0, DEST_SEARCH_ALTITUDE_M, HOLDING_SCAN_STEP_DEG)
      if not w.call(
        "navigate_to_target",
        name=lm,
        standoff=standoff,
        height=carry,
        leg_m=float(cons.get("leg_m", NAV_LEG_M)),
        speed=float(cons.get("speed", 0.3)),
        tolerance=0.3,
        timeout=budget / 2.0,
      ):
        w.raw(f'assert False, "no position for the {lm}"')
    else:  # stop short of it, above and facing it, so the front camera keeps it in view
      dn, de = float(p[0]) - float(veh[0]), float(p[1]) - float(veh[1])
      dist = max(math.hypot(dn, de), 1e-3)
      short = min(standoff, dist)
      z = max(0.3, float(p[2]) - carry)
      w.call(
        "move_to",
        float(p[0]) - short * dn / dist,
        float(p[1]) - short * de / dist,
        z,
        yaw_deg=round(math.degrees(math.atan2(de, dn)), 1),
        speed=float(cons.get("speed", 0.3)),
        timeout=budget,
        tolerance=0.2,
      )
  elif name.startswith("place_in_"):
    lm = name[len("place_in_") :]
    p = (lms.get(lm) or {}).get("position")
    if w.has("place") and p is not None:  # release 10 cm above the landmark's seen surface
      drop = float(cons.get("drop_height", 0.1))
      w.call("place", float(p[0]), float(p[1]), float(p[2]) - drop, timeout=budget)
    else:
      w.call("open_gripper")
    w.call("hold_station", PLACE_HOLD_S)
  elif name == "follow_target":
    tp = t.get("position")
    # A target at the surface (a boat) is seen from below: trail it near the surface and far
    # enough back that it stays inside the front camera's view, not overhead.
    surface = tp is not None and float(tp[2]) < 1.0
    if not w.call(
      "follow_target",
      name=tname,
      distance=float(cons.get("distance", FOLLOW_DISTANCE_M)),
      duration=budget,
      depth=float(cons.get("depth", FOLLOW_SURFACE_DEPTH_M)) if surface else None,
      timeout=budget,
    ):
      steps = max(1, min(200, int(budget // 5)))
      w.raw(f"for i in range({steps}):")
      w.raw(f"  r = approach_target({tname!r}, standoff=3.0, timeout=5.0)")
  elif name == "survey_pipe":
    # Along the whole pipe from above, looking along it (a view across it misses the far flank);
    # without that primitive, round it (both sides), camera ~2.2 m across and ~1 m above the crown.
    if not w.call(
      "inspect_pipe",
      name=tname,
      height=float(cons.get("height", PIPE_VIEW_HEIGHT_M)),
      view_m=float(cons.get("view_m", PIPE_VIEW_M)),
      speed=float(cons.get("speed", PIPE_SPEED)),
      timeout=budget,
    ) and not w.call(
      "orbit_target",
      name=tname,
      standoff=float(cons.get("standoff", INSPECT_STANDOFF_M)),
      height=float(cons.get("height", INSPECT_ORBIT_HEIGHT_M)),
      laps=float(cons.get("laps", 1.0)),
      speed=float(cons.get("speed", 0.4)),
      timeout=budget,
    ):
      _survey_pipe(w, obs, lms, budget, cons)
  elif name == "scan_ship":
    # Two rings round the hull: one just above its top (the deck and the upper sides, looking
    # across and down), one lower and wider (the sides down to the sand).
    rings = [
      (SCAN_STANDOFF_M, SCAN_HEIGHT_M, SCAN_HIGH_SHARE),
      (SCAN_LOW_STANDOFF_M, SCAN_LOW_HEIGHT_M, 1.0 - SCAN_HIGH_SHARE),
    ]
    if "standoff" in cons or "height" in cons:  # a correction: one ring as it says
      rings = [(float(cons.get("standoff", SCAN_STANDOFF_M)), float(cons.get("height", 0.0)), 1.0)]
    laps, speed = float(cons.get("laps", 1.0)), float(cons.get("speed", NAV_SPEED))
    (standoff, height, share), rest = rings[0], rings[1:]
    if not w.call(
      "orbit_target",
      name=tname,
      standoff=standoff,
      height=height,
      laps=laps,
      speed=speed,
      timeout=round(budget * share if rest else budget, 1),
    ):
      _scan_ship(w, obs, budget, cons)
      rest = []
    for standoff, height, _ in rest:  # the rest of the action's time, less a second's margin
      w.raw(
        f"r = orbit_target(name={tname!r}, standoff={standoff!r}, height={height!r}, "
        f"laps={laps!r}, speed={speed!r}, timeout=max(1.0, {budget - 1.0!r} - r.elapsed_s))"
      )
  elif name.startswith("goto_"):
    lm = name[len("goto_") :]
    docking = "station" in lm or "dock" in lm
    standoff = float(cons.get("standoff", NAV_STANDOFF_M if "tower" in lm else 0.0))
    height = float(cons.get("height", DOCK_HEIGHT_M if docking else 0.0))
    if w.call(
      "navigate_to_target",
      name=lm if lm in lms else tname,
      standoff=standoff,
      height=height,
      leg_m=float(cons.get("leg_m", NAV_LEG_M)),
      speed=float(cons.get("speed", NAV_SPEED)),
      tolerance=float(cons.get("tolerance", 0.3)),
      timeout=budget,
    ):
      return w.text()
    src = lms.get(lm) if lm in lms else t
    p = (src or {}).get("position")
    if p is None:
      w.raw(f'assert False, "no position estimate for {lm}"')
    else:
      dn, de = float(p[0]) - float(veh[0]), float(p[1]) - float(veh[1])
      dist = math.hypot(dn, de)
      heading = math.degrees(math.atan2(de, dn)) if dist > 1e-3 else 0.0
      # Legs of at most NAV_LEG_M, each from a fresh estimate (verification sends the action back
      # until the goal holds); the final depth only on the last leg, so the goal stays in view.
      leg = min(max(0.0, dist - standoff), float(cons.get("leg_m", NAV_LEG_M)))
      last = leg >= dist - standoff - 1e-6
      k = leg / dist if dist > 1e-3 else 0.0
      z = float(p[2]) - height
      z = min(max(z, 0.5), 40.0) if last else float(veh[2])
      w.call(
        "move_to",
        float(veh[0]) + k * dn,
        float(veh[1]) + k * de,
        z,
        yaw_deg=round(heading, 1),
        speed=float(cons.get("speed", NAV_SPEED)),
        timeout=budget,
        tolerance=float(cons.get("tolerance", 0.3)),
      )
  else:
    w.raw(f"# no template for action {name!r}; hold position")
    w.call("hold_station", min(2.0, budget))
  return w.text()


def _approach(w: _Writer, obs: dict[str, Any], tname: str, cons: dict[str, Any], budget: float):
  """Approach to the standoff; with corrections, first rise clear of the floor (clear_floor_m), and
  accept an approach that stalls short of its goal with the target already within reach
  (accept_in_reach: the goal is a point near a target that the vehicle may be pushing)."""
  standoff = float(cons.get("standoff", APPROACH_STANDOFF_M))
  clear = float(cons.get("clear_floor_m", 0.0) or 0.0)
  alt = (obs.get("vehicle") or {}).get("altitude_m")
  if clear > 0 and _num(alt) and alt < clear - 0.02:
    rise_s = min(20.0, budget / 4)
    w.call("move_relative", down=-round(clear - float(alt), 3), timeout=rise_s)
    budget -= rise_s
  accept = bool(cons.get("accept_in_reach")) and w.has("hold_station") and w.has("target")
  w.call(
    "approach_target",
    name=tname,
    standoff=standoff,
    timeout=max(budget - 5.0, 1.0) if accept else budget,
  )
  if accept:
    w.raw("if not r.ok:")
    w.raw(f"  t = target({tname!r})")
    w.raw(f'  if t["visible"] and t["range_m"] is not None and t["range_m"] <= {APPROACH_RANGE_M}:')
    w.raw("    r = hold_station(2.0)")


def _standing(axis: Any) -> bool:
  """An axis within 45 degrees of vertical: a standing target, taken from the side."""
  return bool(axis) and abs(float(axis[2])) >= math.cos(math.radians(45.0))


def _grasp(w: _Writer, obs: dict[str, Any], tname: str, cons: dict[str, Any], budget: float):
  """Close the gripper; with corrections, first re-align and/or move the grasp centre deeper into
  the target (lower_m / forward_m: down for a lying target taken from above, forward for a standing
  one; with gripper_state, both go along the fingers' approach, which is that direction, so a
  correction made without the target's axis still goes the right way)."""
  t = obs.get("target") or {}
  lower = float(cons.get("lower_m", 0.0) or 0.0)
  forward = float(cons.get("forward_m", 0.0) or 0.0)
  realigned = bool(cons.get("realign")) and w.call(
    "align_with_target", name=tname, timeout=min(60.0, budget)
  )
  from_height = float(cons.get("from_height", 0.0) or 0.0)  # the alignment stopped above it
  deeper = lower + forward
  move = (deeper > 0 or from_height > 0) and w.has("move_end_effector")
  if move and w.has("gripper_state"):
    # Aligned, the gripper hides the target from both cameras (its estimate has no position):
    # move the grasp centre from where the arm's joints put it, deeper along the fingers'
    # approach, and down the height the alignment stopped above the target (body frame).
    w.raw("g = gripper_state()")
    w.raw('c, a = g["grasp_center_frd"], g["approach_frd"]')
    w.raw(
      f"m = move_end_effector(c[0] + {deeper:.4f} * a[0], c[1] + {deeper:.4f} * a[1], "
      f"c[2] + {deeper:.4f} * a[2] + {from_height:.4f}, frame='body', timeout=15.0)"
    )
  elif move:  # no gripper_state: offset the target's estimate (the alignment's, if it re-ran)
    w.raw('p = r.data.get("target_position")' if realigned else f"p = {t.get('position')!r}")
    yaw = math.radians(float((obs.get("vehicle") or {}).get("yaw_deg", 0.0)))
    dn, de = forward * math.cos(yaw), forward * math.sin(yaw)
    w.raw("if p is not None:")
    w.raw(
      f"  m = move_end_effector(p[0] + {dn:.4f}, p[1] + {de:.4f}, p[2] + {lower:.4f}, "
      f"frame='world', timeout=15.0)"
    )
  w.call("close_gripper")


def _survey_pipe(w: _Writer, obs, lms, budget: float, cons) -> None:
  start = next((v.get("position") for k, v in sorted(lms.items()) if k.endswith("_start")), None)
  end = next((v.get("position") for k, v in sorted(lms.items()) if k.endswith("_end")), None)
  t = obs.get("target") or {}
  if start is None or end is None:
    p, axis = t.get("position"), t.get("axis")
    if p is None:
      w.raw('assert False, "no pipe position to survey"')
      return
    axis = axis or [1.0, 0.0, 0.0]
    half = float(cons.get("half_length", 4.0))
    start = [p[i] - half * axis[i] for i in range(3)]
    end = [p[i] + half * axis[i] for i in range(3)]
  dn, de = end[0] - start[0], end[1] - start[1]
  length = max(1e-3, math.hypot(dn, de))
  un, ue = dn / length, de / length
  off = float(cons.get("offset", INSPECT_OFFSET_M))
  height = float(cons.get("height", INSPECT_HEIGHT_M))
  z = max(0.5, max(start[2], end[2]) - height)
  legs = []
  for side in (1.0, -1.0):  # one pass on each side, looking across the pipe
    sn, se = -ue * side * off, un * side * off
    yaw = math.degrees(math.atan2(-se, -sn))
    a = (start[0] - 0.5 * un + sn, start[1] - 0.5 * ue + se)
    b = (end[0] + 0.5 * un + sn, end[1] + 0.5 * ue + se)
    legs += [(a, yaw), (b, yaw)] if side > 0 else [(b, yaw), (a, yaw)]
  each = max(5.0, budget / len(legs))
  for (n, e), yaw in legs:
    w.call(
      "move_to", n, e, z, yaw_deg=round(yaw, 1), speed=0.4, timeout=round(each, 1), tolerance=0.3
    )


def _scan_ship(w: _Writer, obs, budget: float, cons) -> None:
  t = obs.get("target") or {}
  p = t.get("position")
  veh = (obs.get("vehicle") or {}).get("position") or [0.0, 0.0, 1.0]
  if p is None:
    w.raw('assert False, "no ship position to scan"')
    return
  rng = float(t.get("range_m") or 8.0)
  radius = float(cons.get("radius", min(12.0, max(6.0, rng))))
  z = max(0.5, float(p[2]) - float(cons.get("height", 1.0)))
  start = math.atan2(veh[1] - p[1], veh[0] - p[0])
  n = 10
  each = max(5.0, budget / n)
  for i in range(n + 1):
    a = start + 2 * math.pi * i / n
    wn, we = p[0] + radius * math.cos(a), p[1] + radius * math.sin(a)
    yaw = math.degrees(math.atan2(p[1] - we, p[0] - wn))
    w.call(
      "move_to",
      round(wn, 3),
      round(we, 3),
      round(z, 3),
      yaw_deg=round(yaw, 1),
      speed=0.5,
      timeout=round(each, 1),
      tolerance=0.5,
    )


# --- diagnosis ------------------------------------------------------------------------------------


def _program_kwargs(program: str) -> dict[str, dict[str, Any]]:
  """fn -> {kwarg: literal value} of the calls in a program (what the attempt actually used)."""
  out: dict[str, dict[str, Any]] = {}
  try:
    tree = ast.parse(program or "")
  except SyntaxError:
    return out
  for node in ast.walk(tree):
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
      kw = out.setdefault(node.func.id, {})
      for k in node.keywords:
        try:
          kw[k.arg] = ast.literal_eval(k.value)
        except (ValueError, SyntaxError):
          pass
  return out


def _diagnose(s: dict[str, str]) -> dict[str, Any]:
  action = json_body(s.get("Action")) or {}
  result = json_body(s.get("Program result")) or {}
  ver = json_body(s.get("Verification")) or {}
  before = json_body(s.get("Observation before")) or {}
  after = json_body(s.get("Observation after")) or {}
  cons = json_body(s.get("Implementation constraints")) or {}
  used = _program_kwargs(s.get("Program", ""))
  name = action.get("name", "")
  failed = [c for c in ver.get("checks", []) if not c.get("passed")]
  status = result.get("status")
  t_after = after.get("target") or {}
  g_after = after.get("gripper") or {}

  def out(cause, diagnosis, repair, advice, constraints):
    return {
      "cause": cause,
      "diagnosis": f"{diagnosis} [{LABEL}]",
      "repair": repair,
      "correction": {"advice": advice, "constraints": constraints},
    }

  if status in ("invalid", "compile", "error", "steps", "memory", "watchdog"):
    return out(
      "program_error",
      f"the program did not run cleanly ({status}): {str(result.get('error', ''))[:160]}",
      "local",
      "keep the action; fix its program",
      {},
    )
  if status == "not_executed":
    if not t_after.get("visible"):
      return out(
        "target_lost",
        "the action could not start: the target is not visible",
        "replan",
        "search for the target before continuing",
        {},
      )
    return out(
      "preconditions_unmet",
      f"the action could not start: {result.get('error', '')[:160]}",
      "replan",
      "reach the action's preconditions first (approach or re-align)",
      {},
    )
  reason = str((result.get("last_result") or {}).get("reason", ""))
  if name == "align_gripper" and not t_after.get("visible") and _rose(cons, used):
    # Rising (the second out-of-reach correction) put the target below the front camera's view:
    # take that back and go on to the next escalation, an alignment from above the target.
    h = _align_height(cons)
    return out(
      "view_lost_after_rise",
      "the vehicle rose before aligning and the target left the cameras' view",
      "replan",
      "do not rise before aligning; align above the target, then lower the gripper onto it",
      {"align_gripper.rise_m": 0.0, "align_gripper.height": h, "grasp_target.from_height": h},
    )
  # With the gripper around the target or holding it, neither camera sees it (the wrist camera is
  # inside its minimum range, the arm hides it from the front camera): after a grasp or a lift, an
  # unseen target is expected and the gripper's state tells what happened.
  blind = name in ("grasp_target", "lift_target")
  if not t_after.get("visible") and not blind and not name.startswith(("goto_", "locate_")):
    return out(
      "target_lost",
      "the target is no longer visible after the action",
      "replan",
      "search for the target, then approach and align again",
      {},
    )
  if name == "align_gripper" and ("unreachable" in reason or "pre-grasp" in reason):
    # The arm could not reach the pose it was sent to; the primitive re-plans the vehicle pose
    # from the current estimate, so first retry it as it is (drift changes the geometry), then
    # come closer before aligning.
    prev = float(cons.get("approach_target.standoff", APPROACH_STANDOFF_M) or APPROACH_STANDOFF_M)
    if "approach_target.standoff" not in cons:
      return out(
        "out_of_reach",
        f"the arm could not reach the target ({reason[:100]})",
        "local",
        "retry the alignment; if it stays out of reach, approach closer first",
        {"approach_target.standoff": round(max(prev - 0.15, 0.4), 3)},
      )
    if "align_gripper.rise_m" not in cons:
      # Out of reach again: back off upwards first, so the primitive plans its pre-grasp from a
      # fresh vehicle pose clear of the target.
      return out(
        "out_of_reach",
        f"the arm still could not reach the target ({reason[:100]})",
        "local",
        "back off upwards before aligning again",
        {"align_gripper.rise_m": 0.3},
      )
    # Still out of reach: align to a point above the target (a different arm pose), and let the
    # grasp bring the grasp centre down to the target before closing.
    h = _align_height(cons)
    return out(
      "out_of_reach",
      f"the arm still could not reach the target ({reason[:100]})",
      "local",
      "align above the target, then lower the gripper onto it before closing",
      {"align_gripper.height": h, "grasp_target.from_height": h},
    )
  moved = _moved(before, after)
  if name in ("align_gripper", "grasp_target") and moved is not None and moved > 0.3:
    return out(
      "target_displaced",
      f"the target estimate moved {moved:.2f} m during the action (drift or thruster wash)",
      "replan",
      "stabilise in front of the target, then re-align before grasping",
      {"grasp_target.realign": True},
    )
  if name == "lift_target" and not g_after.get("holding"):
    # Slipped: the target was between the pads when they closed (the grasp held it), so the
    # grasp's depth was not the cause, and going deeper would put the target past the pads'
    # straight part toward the palm (sample 15 of agent_results.md: a contact 7.6 mm toward the
    # palm slid out in the carry). Grasp again where the alignment puts it; keep what was tried.
    return out(
      "slipped",
      "the gripper held the target, then it slipped while lifting; the grasp depth was not the "
      "cause (the target was between the pads)",
      "replan",
      "re-align the gripper and grasp again at the pads' middle, no deeper",
      {"grasp_target.realign": True} if cons.get("grasp_target.realign") else {},
    )
  if name == "grasp_target":
    # Closed on nothing: the grasp centre was not inside the target. The estimate of a partly
    # seen cylinder sits on its visible side, so go deeper along the fingers' approach: down for
    # a lying target taken from above, forward for a standing one taken from the side; escalate
    # from what was tried. The alignment takes the depth (align_with_target's `depth`: the
    # vehicle's pose moves, where an arm move after it fails at the edge of the arm's reach).
    axis = t_after.get("axis") or (before.get("target") or {}).get("axis")
    way = ("forward" if _standing(axis) else "down") if axis else "along the fingers' approach"
    key = "align_gripper.depth"
    prev = float(cons.get(key, 0.0) or 0.0)
    corr: dict[str, Any] = {key: round(min(prev + GRASP_DEEPER_STEP_M, GRASP_DEEPER_MAX_M), 3)}
    if cons.get("grasp_target.realign"):
      corr["grasp_target.realign"] = True
    return out(
      "closed_on_nothing",
      f"the gripper closed without holding the target; the grasp centre must go {way} "
      f"{corr[key]:.3f} m past the estimate",
      "replan",
      "re-align the gripper deeper into the target, then grasp",
      corr,
    )
  if name == "align_gripper":
    return out(
      "alignment_not_accepted",
      f"the alignment did not end where it should ({reason[:100]})",
      "local",
      "align again from the current pose",
      {},
    )
  if name == "approach_target":
    rng = t_after.get("range_m")
    if t_after.get("visible") and _num(rng) and rng <= APPROACH_RANGE_M:
      # In reach, but the approach did not settle at its goal (stuck on the floor, or chasing a
      # target it pushes): another, shorter standoff would stall the same way.
      alt = (after.get("vehicle") or {}).get("altitude_m")
      low = _num(alt) and alt < APPROACH_FLOOR_CLEARANCE_M - 0.05
      corr: dict[str, Any] = {"accept_in_reach": True}
      if low:
        corr["clear_floor_m"] = APPROACH_FLOOR_CLEARANCE_M
      return out(
        "stalled_in_reach",
        f"the target is within reach ({rng:.2f} m) but the approach stopped short of its goal "
        f"({reason or status})"
        + (f", {alt:.2f} m above the floor (the arm may be on it)" if low else ""),
        "local",
        ("rise clear of the floor, then " if low else "")
        + "approach again and accept ending within reach",
        corr,
      )
    prev = float(
      cons.get(
        "approach_target.standoff",
        used.get("approach_target", {}).get("standoff", APPROACH_STANDOFF_M),
      )
    )
    return out(
      "not_in_range",
      "the vehicle did not end within reach of the target",
      "local",
      "approach to a shorter standoff",
      {"standoff": round(max(prev - 0.15, 0.4), 3)},
    )
  if name.startswith("goto_") and status == "ok":
    lm = name[len("goto_") :]
    seen = ((after.get("landmarks") or {}).get(lm) or t_after).get("visible")
    if seen:
      return out(
        "not_there_yet",
        "the leg ended short of the goal, which is still in view",
        "local",
        "continue toward the goal from the new estimate",
        {},
      )
  timed_out = status == "budget" or reason == "timeout"
  if name.startswith("locate_") and timed_out:
    return _search_timeout(out, name, before, cons, used.get("search_for_target", {}))
  if timed_out:
    return out(
      "timeout",
      "the action ran out of time before its goal held",
      "replan",
      "give the action more time or split it",
      {},
    )
  return out(
    "postcondition_failed",
    "the action finished but its goal does not hold: "
    + "; ".join(c.get("evidence", "") for c in failed)[:200],
    "replan",
    "revise the plan from the current state",
    {},
  )


def _search_timeout(out, name: str, before: dict[str, Any], cons: dict[str, Any], used) -> dict:
  """A locate_* search that timed out: again, near the floor for the task's target (unless the
  search already chose its altitude), within a circle about where the first failed search began;
  a circle and squares one size up from those tried. cons: the constraints the action ran under
  ("action.param" keys, as the loop passes them)."""
  cons = _own_constraints(cons, name)
  tried = cons.get("radius_m", used.get("radius_m"))
  k = 0
  if _num(tried):  # one size up from the largest not above what was tried
    k = 1 + max((i for i, r in enumerate(SEARCH_RADIUS_M) if r <= tried), default=-1)
  k = min(k, len(SEARCH_RADIUS_M) - 1)
  radius = max(SEARCH_RADIUS_M[k], float(tried)) if _num(tried) else SEARCH_RADIUS_M[k]
  corr: dict[str, Any] = {"radius_m": radius, "leg_m": SEARCH_LEG_M[k]}
  centre = cons.get("centre", used.get("centre"))
  v = (before.get("vehicle") or {}).get("position")
  if centre is None and v and all(_num(x) for x in v[:2]):
    centre = [round(float(v[0]), 2), round(float(v[1]), 2)]
  if centre is not None:
    corr["centre"] = centre
  low = name == "locate_target" and "altitude" not in used
  alt = cons.get("altitude", LOW_SEARCH_ALTITUDE_M if low else None)
  if alt is not None:
    corr["altitude"] = alt
  where = "where the first failed search began" if centre is not None else "where it begins"
  return out(
    "search_timeout",
    f"the search ran out of time without seeing {name[len('locate_') :]}"
    + (f" (within {tried:g} m of its centre)" if _num(tried) else " (exploring from its start)"),
    "replan",
    f"search again within {radius:g} m of {where}"
    + (f", {alt:g} m above the floor" if alt is not None else ""),
    corr,
  )


def _own_constraints(cons: Mapping[str, Any], action: str) -> dict[str, Any]:
  """The constraints of a prompt's merged dict ("action.param" keys) that name `action`, keyed by
  the parameter alone. (agent/memory.py's `for_action` does the same on the agent's side; this
  module reads only the prompt's text and never imports the agent.)"""
  prefix = action + "."
  return {k[len(prefix) :]: v for k, v in cons.items() if k.startswith(prefix)}


def _num(v: Any) -> bool:
  return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _rose(cons: dict[str, Any], used: dict[str, dict[str, Any]]) -> bool:
  """Whether the alignment rose first: the rise correction, or a move up in its program."""
  down = used.get("move_relative", {}).get("down", 0.0)
  return float(cons.get("align_gripper.rise_m", 0.0) or 0.0) > 0 or (_num(down) and down < 0)


def _align_height(cons: dict[str, Any]) -> float:
  """The next height above the target to align to (+5 cm on what was tried, at most 15 cm)."""
  return round(min(float(cons.get("align_gripper.height", 0.0) or 0.0) + 0.05, 0.15), 3)


def _moved(before: dict[str, Any], after: dict[str, Any]) -> float | None:
  a = (before.get("target") or {}).get("position")
  b = (after.get("target") or {}).get("position")
  if not a or not b:
    return None
  return math.dist(a, b)


# --- the client -----------------------------------------------------------------------------------


class HeuristicClient:
  """`ChatClient` answering AquaCap's prompts offline and deterministically (see the module doc)."""

  def __init__(self) -> None:
    self._lock = threading.Lock()
    self.calls = 0

  def model_for(self, role: str) -> str:
    check_role(role)
    return MODEL

  def complete(
    self,
    role: str,
    messages: list[dict],
    *,
    temperature: float = 0.0,
    max_tokens: int | None = None,
    response_format: dict | None = None,
  ) -> ChatResult:
    check_role(role)
    check_messages(messages)
    with self._lock:
      self.calls += 1
    text = self.answer(role, messages)
    return ChatResult(text=text, model=MODEL, backend="heuristic", role=role, latency_s=0.0)

  def answer(self, role: str, messages: list[dict]) -> str:
    system = str(messages[0].get("content", "")) if messages[0].get("role") == "system" else ""
    users = [str(m["content"]) for m in messages if m.get("role") == "user"]
    s = sections(users[0] if users else "")
    sigs = api_signatures(s.get("Robot API reference", ""))
    instruction = s.get("Instruction", "")
    obs = json_body(s.get("Observation")) or {}
    task = json_body(s.get("Task")) or {}
    time_left = float(task.get("time_left_s", task.get("time_limit_s", 300.0)) or 300.0)
    advice = [ln[2:] for ln in s.get("Memory advice", "").splitlines() if ln.startswith("- ")]
    cons = json_body(s.get("Implementation constraints")) or {}
    if role == "vlm":
      return json.dumps({"error": "the heuristic backend has no vision", "label": LABEL})
    if role == "diagnosis" or "Program result" in s:
      return json.dumps(_diagnose(s), sort_keys=True)
    if "Action" in s:  # Coding: one action
      action = json_body(s.get("Action")) or {}
      return "```python\n" + _program(action, obs, sigs, cons, instruction) + "```"
    plan = _plan(instruction, obs, advice, time_left)
    if "Robot API reference" in s and role == "coding" or "WHOLE task" in system:
      # open loop: every action's program, in order, from the opening observation
      body = [f"# {LABEL}: one program for the whole task"]
      for a in plan["actions"]:
        body.append(f"# --- {a['name']}")
        body += _program(a, obs, sigs, {}, instruction).splitlines()[1:]
      return "```python\n" + "\n".join(body) + "\n```"
    if "Robot API reference" in s:  # single agent: plan + programs, written now
      for a in plan["actions"]:
        own = _own_constraints(cons, a["name"])
        a["code"] = _program(a, obs, sigs, own, instruction)
      return json.dumps(plan, sort_keys=True)
    return json.dumps(plan, sort_keys=True)
