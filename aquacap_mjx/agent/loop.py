"""Algorithm 1 of the seed paper, literally: AquaCap's closed loop over Policy, Coding and Memory.

This module owns `AgentConfig` (variant and budgets), `AgentContext` (what the loop needs from the
trial: instruction, observation source, clock, pause/resume), `TrialLog` and `run_agent`, which
runs one trial of one variant against one robot API and returns the log and outcome. Line numbers
in comments are those of Algorithm 1. Variants:
  full            Policy + Coding + Memory + verification + recovery.
  single-agent    one role plans and writes every action's program in one answer; a failure means
                  a new answer for the rest of the task (no separate code repair).
  no-memory       as full, but Memory stores and retrieves nothing; the latest diagnosis still goes
                  straight to the immediate retry (the seed's "immediate recovery kept").
  open-loop       CaP-Agent0-like: one program for the whole task written up front and run once;
                  no verification, no revision.
  vlm-perception  as full; the trial supplies observations from VLM-only perception.

Every LLM call pauses the env (ctx.pause/resume) and its latency is added to the trial clock
(`llm_time_s`), which the deadline counts. Nothing here raises for what an LLM or a program does:
bad plans, bad code and failed calls are retried within budgets, else the trial ends cleanly with
its log (a `ReplayMiss` is the exception: a replay that stopped repeating must not pass silently).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import threading
from collections.abc import Callable
from typing import Any, Protocol

from aquacap_mjx.agent import apiref, prompts
from aquacap_mjx.agent.memory import Memory, for_action, scene_descriptor
from aquacap_mjx.agent.plan import (
  Action,
  Plan,
  PlanError,
  evaluate_checks,
  extract_json,
  parse_plan,
)
from aquacap_mjx.agent.sandbox import run_program
from aquacap_mjx.agent.validate import validate_program
from aquacap_mjx.agent.verify import Verification, sensor_fault, verify
from aquacap_mjx.llm.cache import ReplayMiss
from aquacap_mjx.llm.protocol import ChatClient, LLMError

VARIANTS = ("full", "single-agent", "no-memory", "open-loop", "vlm-perception")
MAX_CONSTRAINT_LIST = 4  # numbers in a list-valued constraint (a point: a search's centre)
_CODE_FENCE = re.compile(r"```(?:python|py)?\s*\n(.*?)```", re.S)


@dataclasses.dataclass(frozen=True)
class AgentConfig:
  """One agent variant and its budgets (defaults from agents/roles.toml)."""

  variant: str = "full"
  budgets: prompts.Budgets = dataclasses.field(default_factory=prompts.budgets)

  def __post_init__(self) -> None:
    if self.variant not in VARIANTS:
      raise ValueError(f"unknown agent variant {self.variant!r}; expected one of {VARIANTS}")

  @property
  def memory(self) -> bool:
    return self.variant != "no-memory"


class AgentContext(Protocol):
  """What the loop needs from a trial (aquacap_mjx/agent/method.py adapts the trial runner's ctx).

  task_id, instruction, time_limit_s; observe() -> the structured observation dict; sim_time()
  -> sim seconds since the trial started; pause()/resume() the env around LLM calls.
  """

  task_id: str
  instruction: str
  time_limit_s: float

  def observe(self) -> dict[str, Any]: ...

  def sim_time(self) -> float: ...

  def pause(self) -> None: ...

  def resume(self) -> None: ...


@dataclasses.dataclass
class TrialLog:
  """Everything one trial did, JSON-able. Wall-clock quantities are kept out (see `timing`), so a
  replayed trial gives an identical log."""

  variant: str
  task: str
  instruction: str
  plans: list[dict[str, Any]] = dataclasses.field(default_factory=list)
  steps: list[dict[str, Any]] = dataclasses.field(default_factory=list)
  llm_calls: list[dict[str, Any]] = dataclasses.field(default_factory=list)
  memory: list[dict[str, Any]] = dataclasses.field(default_factory=list)
  observation_source: str | None = None
  scene: dict[str, Any] = dataclasses.field(default_factory=dict)
  outcome: dict[str, Any] = dataclasses.field(default_factory=dict)

  def to_json(self) -> dict[str, Any]:
    return dataclasses.asdict(self)


class _Stop(Exception):
  """Ends the loop with a status (sensor fault, deadline, budgets)."""

  def __init__(self, status: str, detail: str = "") -> None:
    super().__init__(status)
    self.status, self.detail = status, detail


class _Agent:
  """One trial's run of Algorithm 1 (state shared by the helpers below)."""

  def __init__(
    self,
    config: AgentConfig,
    api: Any,
    ctx: AgentContext,
    client: ChatClient,
    functions: dict[str, Callable[..., Any]] | None = None,
  ) -> None:
    self.cfg, self.b = config, config.budgets
    self.api, self.ctx, self.client = api, ctx, client
    self.functions = functions if functions is not None else apiref.bind(api)
    self.allowed = frozenset(self.functions)
    self.reference = _reference(type(api))  # generated from the API object's own docstrings
    self.log = TrialLog(config.variant, ctx.task_id, ctx.instruction)
    self.memory = Memory(enabled=config.memory)
    self.llm_time_s = 0.0
    self.stop_event = threading.Event()
    self.plan_version = 0
    self.scene: dict[str, Any] = {}
    self._code_by_name: dict[str, str] = {}
    self._trial_over: str | None = None

  # --- clock, perception, LLM -------------------------------------------------------------------

  def elapsed(self) -> float:
    return float(self.ctx.sim_time()) + self.llm_time_s

  def time_left(self) -> float:
    return float(self.ctx.time_limit_s) - self.elapsed()

  def perceive(self) -> dict[str, Any]:
    obs = dict(self.ctx.observe())
    obs["time_s"] = round(self.elapsed(), 2)  # the trial clock, LLM latency included
    return obs

  def task_info(self) -> dict[str, Any]:
    return {
      "time_limit_s": float(self.ctx.time_limit_s),
      "time_left_s": round(self.time_left(), 1),
    }

  def llm(self, role_name: str, messages: list[dict]) -> str | None:
    """One chat call with the env paused; logged; None (and logged) on an LLMError."""
    rc = prompts.role(role_name)
    entry: dict[str, Any] = {"role": rc.llm_role, "purpose": role_name}
    self.ctx.pause()
    try:
      res = self.client.complete(
        rc.llm_role, messages, temperature=rc.temperature, max_tokens=rc.max_tokens
      )
    except LLMError as err:
      entry.update(
        model=err.model,
        error=f"{type(err).__name__}: {err.args[0]}",
        attempts=err.attempts,
        history=list(err.history),
      )
      self.log.llm_calls.append(entry)
      return None
    finally:
      self.ctx.resume()
    self.llm_time_s += res.latency_s
    entry.update(
      model=res.model,
      latency_s=round(res.latency_s, 4),
      prompt_tokens=res.prompt_tokens,
      completion_tokens=res.completion_tokens,
      attempts=res.attempts,
      retry_errors=list(res.retry_errors),
    )
    self.log.llm_calls.append(entry)
    return res.text

  def check_deadline(self) -> None:
    if self.time_left() <= 0:
      raise _Stop("deadline", f"trial time limit {self.ctx.time_limit_s:g} s reached")

  # --- Policy -----------------------------------------------------------------------------------

  def request_plan(self, messages: list[dict], reason: str, role_name: str = "policy") -> Plan:
    """Asks until a plan validates (bounded); records it as a new plan version."""
    problems = []
    for _ in range(self.b.max_plan_attempts):
      self.check_deadline()
      text = self.llm(role_name, messages)
      if text is None:
        problems.append(self.log.llm_calls[-1].get("error", "LLM call failed"))
        continue
      try:
        plan = parse_plan(text)
      except PlanError as err:
        problems.append(str(err))
        messages = prompts.plan_feedback(messages, text, str(err))
        continue
      self.plan_version += 1
      self.log.plans.append(
        {
          "version": self.plan_version,
          "reason": reason,
          "llm_call": len(self.log.llm_calls) - 1,
          "rejected": problems,
          "plan": plan.model_dump(mode="json"),
        }
      )
      return plan
    self.log.plans.append({"version": None, "reason": reason, "rejected": problems, "plan": None})
    raise _Stop("no_plan", f"no valid plan after {self.b.max_plan_attempts} attempt(s)")

  # --- Coding -----------------------------------------------------------------------------------

  def write_program(
    self, messages: list[dict], role_name: str, attempts: list[dict[str, Any]]
  ) -> str | None:
    """Coding answer -> validated program, with bounded rewrites on violations; None if none."""
    for _ in range(1 + self.b.max_validation_rewrites):
      text = self.llm(role_name, messages)
      if text is None:
        attempts.append({"llm_call": len(self.log.llm_calls) - 1, "code": None, "validation": []})
        continue
      code = extract_program(text)
      problems = validate_program(code, allowed_calls=self.allowed)
      attempts.append(
        {"llm_call": len(self.log.llm_calls) - 1, "code": code, "validation": problems}
      )
      if not problems:
        return code
      messages = prompts.coding_feedback(messages, text, problems)
    return None

  def execute(self, code: str, budget_s: float) -> dict[str, Any]:
    """Runs a validated program in the sandbox under the action's sim-time budget."""
    budget = max(0.0, min(float(budget_s), self.time_left()))
    set_budget = getattr(self.api, "set_budget", None)
    if callable(set_budget):
      set_budget(budget)
    try:
      r = run_program(
        code,
        self.functions,
        # runaway Python is caught by the step budget; the wall clock only backs up blocking
        # calls, so it grows with the sim-time budget (a batch may run slower than real time)
        wall_s=self.b.program_wall_s + 20.0 * budget,
        max_steps=self.b.program_max_steps,
        max_items=self.b.program_max_items,
        stop=self.stop_event,
      )
    finally:
      if callable(set_budget):
        set_budget(None)
    out = r.to_json()
    out.pop("wall_s", None)  # wall time differs between runs; it stays out of the log
    if out["status"] == "trial_over":
      self._trial_over = out["error"]
    return out

  def code_and_run(
    self, action: Action, obs: dict[str, Any], constraints: dict[str, Any], feedback: str
  ) -> tuple[dict[str, Any], list[dict[str, Any]], str]:
    """CodeAndRun(A, o, h): Coding -> validation (bounded rewrites) -> sandboxed run -> r."""
    messages = prompts.coding(
      action.model_dump(mode="json"),
      obs,
      constraints,
      feedback,
      instruction=self.ctx.instruction,
      reference=self.reference,
    )
    attempts: list[dict[str, Any]] = []
    code = self.write_program(messages, "coding", attempts)
    if code is None:
      last = attempts[-1] if attempts else {}
      why = "; ".join(last.get("validation") or []) or "the Coding call failed"
      return {"status": "invalid", "ok": False, "error": f"no valid program: {why}"}, attempts, ""
    return self.execute(code, action.time_budget_s), attempts, code

  # --- diagnosis --------------------------------------------------------------------------------

  def diagnose(
    self,
    action: Action,
    code: str,
    result: dict[str, Any],
    ver: Verification,
    obs_before: dict[str, Any] | None,
    obs_after: dict[str, Any],
    constraints: dict[str, Any],
    advice: list[str],
  ) -> dict[str, Any]:
    messages = prompts.diagnosis(
      action.model_dump(mode="json"),
      code,
      result,
      ver.to_json(),
      obs_before,
      obs_after,
      constraints,
      advice,
    )
    text = self.llm("diagnosis", messages)
    fallback = {
      "cause": "unknown",
      "diagnosis": "; ".join(ver.failures())[:300],
      "repair": "local" if result.get("status") in ("error", "invalid", "compile") else "replan",
      "correction": {},
    }
    if text is None:
      return {**fallback, "error": "diagnosis call failed"}
    try:
      data = extract_json(text)
    except PlanError as err:
      return {**fallback, "error": f"diagnosis answer unusable: {err}"}
    if not isinstance(data, dict):
      return {**fallback, "error": "diagnosis answer is not an object"}
    corr = data.get("correction") if isinstance(data.get("correction"), dict) else {}
    cons = corr.get("constraints") if isinstance(corr.get("constraints"), dict) else {}
    return {
      "cause": str(data.get("cause", "unknown"))[:64],
      "diagnosis": str(data.get("diagnosis", ""))[:500],
      "repair": "local" if data.get("repair") == "local" else "replan",
      "correction": {
        "advice": str(corr.get("advice", ""))[:300],
        "constraints": {str(k)[:64]: v for k, v in cons.items() if _constraint_value(v)},
      },
    }

  # --- the loop ---------------------------------------------------------------------------------

  def run(self) -> dict[str, Any]:
    try:
      if self.cfg.variant == "open-loop":
        self.run_open_loop()
      else:
        self.run_closed_loop()
    except _Stop as stop:
      self.log.outcome = {"status": stop.status, "detail": stop.detail}
    except BaseException as err:  # the trial runner's TrialOver from a perceive or a budget call
      if type(err).__name__ != "TrialOver":
        raise
      self.log.outcome = {"status": "trial_over", "detail": f"{err}"}
    self.log.memory = self.memory.to_json()
    self.log.outcome.update(
      llm_time_s=round(self.llm_time_s, 4),
      elapsed_s=round(self.elapsed(), 2),
      llm_calls=len(self.log.llm_calls),
      plan_versions=self.plan_version,
    )
    return self.log.to_json()

  def run_closed_loop(self) -> None:
    b, ctx = self.b, self.ctx
    o = self.perceive()  # line 1: M <- {}, o <- Perceive()
    self.log.observation_source = (o.get("target") or {}).get("source")
    self.scene = scene_descriptor(o, ctx.task_id)  # line 2
    self.log.scene = self.scene
    fault = sensor_fault(o)
    if fault:
      raise _Stop("sensor_fault", fault)
    plan = self.new_plan(o, evidence=None, remaining=None, done=[])  # line 3
    idx, recoveries, repairs, feedback, done = 0, 0, 0, "", []
    immediate: dict[str, Any] = {}  # raw constraints of the latest diagnosis (no-memory variant)
    for iteration in range(b.max_iterations):
      if idx >= len(plan.actions):  # line 4: pending actions
        self.log.outcome = {"status": "plan_complete", "detail": f"{len(done)} action(s) verified"}
        return
      self.check_deadline()  # line 4: time remains
      action = plan.actions[idx]  # line 5
      nxt = plan.actions[idx + 1] if idx + 1 < len(plan.actions) else None
      o_before = self.perceive()
      step: dict[str, Any] = {
        "iteration": iteration,
        "plan_version": self.plan_version,
        "action_index": idx,
        "action": action.name,
        "obs_before": o_before,
      }
      self.log.steps.append(step)
      result: dict[str, Any] = {"status": "not_executed", "ok": False}  # line 6
      fault = sensor_fault(o_before)
      if fault:  # line 7
        step["decision"] = "stop: sensor fault"
        raise _Stop("sensor_fault", fault)
      pre = evaluate_checks(action.preconditions, o_before)
      step["preconditions"] = pre
      code = ""
      records = self.memory.retrieve(ctx.task_id, action.name, self.scene)
      raw = self.memory.raw_constraints(records) if self.memory.enabled else dict(immediate)
      constraints = for_action(raw, action.name)
      step["retrieved"] = [r.index for r in records]
      o_after = o_before
      if all(c["passed"] for c in pre):  # line 8
        step["constraints"] = constraints  # line 9: h <- Retrieve(M, A)
        if self.cfg.variant == "single-agent":
          result = self.run_single_agent_action(action, step)
          code = step["code"]
        else:  # line 10: r <- CodeAndRun(A, o, h)
          result, attempts, code = self.code_and_run(action, o_before, constraints, feedback)
          step["code_attempts"] = attempts
          step["code"] = code
        o_after = self.perceive()  # line 11
      else:
        failed = [c["evidence"] for c in pre if not c["passed"]]
        result["error"] = "preconditions failed: " + "; ".join(failed)
      step["result"] = result
      step["obs_after"] = o_after
      step["rewrites"] = max(len(step.get("code_attempts") or [None]) - 1, 0)
      if self._trial_over:  # the trial ended while the program ran (e.g. success latched)
        step["decision"] = "stop: trial over"
        raise _Stop("trial_over", self._trial_over)
      ver = verify(action, result, o_after, nxt, o_before)  # line 12
      step["verification"] = ver.to_json()
      diag: dict[str, Any] = {}
      if not ver.passed:
        advice = self.memory.advice(records)
        diag = self.diagnose(action, code, result, ver, o_before, o_after, raw, advice)
        step["diagnosis"] = diag
        immediate = {  # the latest correction, kept for the immediate retry even without memory
          (k if "." in k else f"{action.name}.{k}"): v
          for k, v in ((diag.get("correction") or {}).get("constraints") or {}).items()
        }
      rec = self.memory.store(  # line 13
        task=ctx.task_id,
        action=action.name,
        scene=self.scene,
        outcome="success"
        if ver.passed
        else ("not_executed" if result["status"] == "not_executed" else "failure"),
        evidence=ver.failures() or ["all checks passed"],
        diagnosis=diag.get("diagnosis", ""),
        correction=diag.get("correction"),
        attempt=iteration,
      )
      step["memory_record"] = None if rec is None else rec.to_json()
      if ver.unrecoverable:  # line 14
        step["decision"] = "stop: unrecoverable"
        raise _Stop("sensor_fault", ver.unrecoverable)
      if ver.passed:  # lines 15-16
        step["decision"] = "advance"
        done.append(action.name)
        idx, repairs, feedback, immediate = idx + 1, 0, "", {}
        continue
      if recoveries >= b.max_recoveries:  # line 18
        step["decision"] = "stop: no recovery left"
        raise _Stop("recovery_budget", f"{recoveries} recoveries used")
      recoveries += 1
      records = self.memory.retrieve(ctx.task_id, action.name, self.scene)  # line 19
      executed = result["status"] != "not_executed"
      local = (
        executed
        and diag.get("repair") == "local"
        and repairs < b.max_local_repairs
        and self.cfg.variant != "single-agent"
      )
      if local:  # lines 20-21: keep A, feed the evidence back to Coding
        repairs += 1
        feedback = _feedback(result, ver, diag)
        step["decision"] = f"repair ({repairs}/{b.max_local_repairs})"
        continue
      step["decision"] = "replan"  # line 23
      evidence = {
        "action": action.name,
        "result": {k: result.get(k) for k in ("status", "ok", "error", "last_result")},
        "failed_checks": ver.failures(),
        "diagnosis": diag,
      }
      remaining = [a.model_dump(mode="json") for a in plan.actions[idx:]]
      plan = self.new_plan(self.perceive(), evidence=evidence, remaining=remaining, done=done)
      idx, repairs, feedback = 0, 0, ""
    raise _Stop("iteration_budget", f"{b.max_iterations} loop iterations")

  def new_plan(
    self,
    o: dict[str, Any],
    *,
    evidence: dict[str, Any] | None,
    remaining: list[dict[str, Any]] | None,
    done: list[str],
  ) -> Plan:
    records = self.memory.retrieve(self.ctx.task_id, None, self.scene)
    advice = self.memory.advice(records)
    if not self.memory.enabled and evidence is not None and evidence.get("diagnosis"):
      d = evidence["diagnosis"]
      advice = [f"[{evidence['action']}] {d.get('diagnosis', '')}"]  # immediate recovery only
    reason = "initial" if evidence is None else f"revise after {evidence['action']} failed"
    if self.cfg.variant == "single-agent":
      return self.single_agent_plan(o, advice, evidence, reason)
    if evidence is None:
      messages = prompts.policy_plan(self.task_info(), self.ctx.instruction, o, advice)
    else:
      messages = prompts.policy_revise(
        self.task_info(), self.ctx.instruction, o, advice, evidence, remaining or [], done
      )
    return self.request_plan(messages, reason)

  # --- single agent -----------------------------------------------------------------------------

  def single_agent_plan(
    self, o: dict[str, Any], advice: list[str], evidence: dict[str, Any] | None, reason: str
  ) -> Plan:
    records = self.memory.retrieve(self.ctx.task_id, None, self.scene)
    constraints = self.memory.raw_constraints(records)
    messages = prompts.single_agent(
      self.task_info(), self.ctx.instruction, o, advice, constraints, evidence, self.reference
    )
    for _ in range(self.b.max_plan_attempts):
      self.check_deadline()
      text = self.llm("single", messages)
      if text is None:
        continue
      try:
        data = extract_json(text)
        codes = [str(a.pop("code", "") or "") for a in data.get("actions", [])]
        plan = Plan.model_validate(data)
      except (PlanError, AttributeError, TypeError) as err:
        messages = prompts.plan_feedback(messages, text, str(err))
        continue
      except Exception as err:  # noqa: BLE001 - pydantic.ValidationError and kin
        messages = prompts.plan_feedback(messages, text, f"the plan does not match: {err}")
        continue
      self.plan_version += 1
      self._code_by_name = {a.name: c for a, c in zip(plan.actions, codes, strict=False)}
      self.log.plans.append(
        {
          "version": self.plan_version,
          "reason": reason,
          "llm_call": len(self.log.llm_calls) - 1,
          "plan": plan.model_dump(mode="json"),
          "codes": codes,
        }
      )
      return plan
    raise _Stop("no_plan", "the single agent gave no valid plan")

  def run_single_agent_action(self, action: Action, step: dict[str, Any]) -> dict[str, Any]:
    code = self._code_by_name.get(action.name, "")
    problems = validate_program(code, allowed_calls=self.allowed) if code else ["no program"]
    step["code_attempts"] = [{"llm_call": None, "code": code, "validation": problems}]
    step["code"] = code
    if problems:
      return {"status": "invalid", "ok": False, "error": "invalid program: " + "; ".join(problems)}
    return self.execute(code, action.time_budget_s)

  # --- open loop --------------------------------------------------------------------------------

  def run_open_loop(self) -> None:
    o = self.perceive()
    self.log.observation_source = (o.get("target") or {}).get("source")
    self.scene = scene_descriptor(o, self.ctx.task_id)
    self.log.scene = self.scene
    messages = prompts.open_loop(self.task_info(), self.ctx.instruction, o, self.reference)
    attempts: list[dict[str, Any]] = []
    step: dict[str, Any] = {"iteration": 0, "action": "whole_task", "obs_before": o}
    self.log.steps.append(step)
    code = self.write_program(messages, "open_loop", attempts)
    step["code_attempts"] = attempts
    step["code"] = code or ""
    if code is None:
      step["result"] = {"status": "invalid", "ok": False, "error": "no valid program"}
      raise _Stop("no_program", "the open-loop agent gave no valid program")
    step["result"] = self.execute(code, self.time_left())
    step["obs_after"] = self.perceive()
    self.log.outcome = {"status": "program_finished", "detail": step["result"]["status"]}


@functools.cache
def _reference(cls: type) -> str:
  return apiref.render_reference(cls).strip()


def extract_program(text: str) -> str:
  """The program in a Coding answer: the first ```python block, else the whole text."""
  m = _CODE_FENCE.search(text)
  return (m.group(1) if m else text).strip() + "\n"


def _constraint_value(v: Any) -> bool:
  """A constraint value a diagnosis may set: a scalar, or a list of at most MAX_CONSTRAINT_LIST
  finite numbers (a point such as a search's centre); anything else is dropped."""
  if isinstance(v, int | float | str | bool):
    return True
  return (
    isinstance(v, list)
    and 0 < len(v) <= MAX_CONSTRAINT_LIST
    and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)
  )


def _feedback(result: dict[str, Any], ver: Verification, diag: dict[str, Any]) -> str:
  lines = [f"The previous program ended with status {result.get('status')!r}."]
  if result.get("error"):
    lines.append(f"Error: {result['error']}")
  lines += [f"Failed check: {f}" for f in ver.failures()]
  if diag.get("diagnosis"):
    lines.append(f"Diagnosis: {diag['diagnosis']}")
  cons = (diag.get("correction") or {}).get("constraints")
  if cons:
    lines.append(f"Apply these constraints: {prompts.dumps(cons)}")
  return "\n".join(lines)


def run_agent(
  config: AgentConfig,
  api: Any,
  ctx: AgentContext,
  client: ChatClient,
  *,
  functions: dict[str, Callable[..., Any]] | None = None,
) -> dict[str, Any]:
  """Runs one trial of Algorithm 1; returns the trial log (JSON-able dict).

  functions: name -> callable exposed to programs (default: the robot API's public primitives
  bound to `api`). Raises only `ReplayMiss` (a replay that stopped repeating its recording).
  """
  agent = _Agent(config, api, ctx, client, functions)
  try:
    return agent.run()
  except ReplayMiss:
    raise
  finally:
    agent.stop_event.set()
