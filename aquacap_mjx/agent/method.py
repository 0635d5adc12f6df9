"""AquaCap-Agent as trial methods: full, single-agent, no-memory, open-loop, vlm-perception.

This module owns the factories registered in the trial runner's METHODS registry (eval/trial.py,
which imports this module as a method provider) and the perception estimate source the agent
methods ask the trial batch for (`method.estimates`, a factory(batch, env)). A factory takes
`client` (the ChatClient for every role; default: the offline heuristic backend), `backend` (the
label the trial record carries: "heuristic" | "openai" | "replay") and `observation`:
  "perception"  AquaCap-Perception (geometric mode; VLM-only for the vlm-perception variant),
  "privileged"  ground-truth observations, for development only (every record says so: the trial
                runner records estimate_source="privileged" and privileged=True).
`estimate_bias` [forward, right, down] (m, each within +-ESTIMATE_BIAS_MAX_M) injects a fault: a
constant error on every perceived target position, in the vehicle's heading frame, as a
miscalibrated camera mount would give (perception only; the record's log.result says it).
The agent's trial log (plan versions, steps with code, validation, results, observations,
verification and memory records, LLM calls with role, model, latency and tokens) goes into the
record's log under "agent".
"""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

from aquacap_mjx.agent import prompts
from aquacap_mjx.agent.loop import VARIANTS, AgentConfig, run_agent

OBSERVATIONS = ("perception", "privileged")


class TaskPerception:
  """The estimate source of one env of a TrialBatch: AquaCap-Perception for the env's current
  task (envs are refilled with other tasks of the family), rendering with the env's own model
  leaves (object sizes and colours vary per trial). `use_task(task)` is called by the method at
  the start of each trial; before that, observations are refused."""

  name = "perception"

  def __init__(
    self, batch: Any, env: int, *, mode: str, vlm_client: Any = None, bias_frd: Any = None
  ) -> None:
    self.batch, self.env, self.mode, self.vlm_client = batch, env, mode, vlm_client
    self.bias_frd = bias_frd
    self._inner: Any = None
    self._task_id: str | None = None
    self._lock = threading.Lock()

  def set_target(self, env: int, description: Any) -> None:  # the trial runner's hook
    pass  # the task (with its configured sizes) arrives through use_task

  def use_task(self, task: Any, seed: int = 0) -> None:
    """Starts a trial of `task`; `seed` (the trial's seed) restarts the sensor-noise stream, so a
    trial's images do not depend on which trials ran in this env before it."""
    with self._lock:
      if self._task_id == task.id and self._inner is not None:
        self._inner.perception.reset_track(self.env)  # a new trial: no track from the last one
      else:
        self._inner = _EnvPerception(
          self.batch.backend,
          _renderer(self.batch),
          task,
          mode=self.mode,
          vlm_client=self.vlm_client,
          bias_frd=self.bias_frd,
        )
        self._task_id = task.id
      self._inner.reset_noise(seed)

  def _src(self) -> Any:
    if self._inner is None:
      raise RuntimeError("TaskPerception: no task set (the agent method calls use_task first)")
    return self._inner

  def observation(self, env: int) -> dict[str, Any]:
    return self._src().observation(env)

  def estimate(self, env: int, target: str = "target") -> Any:
    return self._src().estimate(env, target)


_RENDERER_LOCK = threading.Lock()  # guards the per-batch locks below


def _renderer(batch: Any) -> Any:
  """One Renderer per batch (its jitted casts compile once per world). Built under the batch's
  own lock: every env's worker asks at the start of each trial, and without it each built (and
  compiled) its own. One lock per batch, not one for all: with every scene family at once
  (`--jobs 0`), a global lock made each family's workers wait while another family built its
  renderer (the GPU whole-suite run's stack samples: 274 thread-s in this function)."""
  r = getattr(batch, "_aquacap_renderer", None)
  if r is not None:
    return r
  with _RENDERER_LOCK:
    lock = batch.__dict__.setdefault("_aquacap_renderer_lock", threading.Lock())
  with lock:
    r = getattr(batch, "_aquacap_renderer", None)
    if r is None:
      from aquacap_mjx.render.renderer import Renderer

      r = Renderer(batch.world)
      batch._aquacap_renderer = r
    return r


def _env_perception_class() -> type:
  from aquacap_mjx.perception.estimates import PerceptionEstimates

  class EnvPerception(PerceptionEstimates):
    """PerceptionEstimates rendering with the env's own geom sizes and colours."""

    def frames(self, env: int):
      import jax

      with self._lock:
        self._count += 1
        key = jax.random.fold_in(self._key, self._count)
      model = _EnvModel(self.backend, env)
      return jax.device_get(self.renderer.render(self._data(env), key, model))

  return EnvPerception


class _EnvModel:
  """The two model leaves the renderer reads, for one env, read when rendering."""

  def __init__(self, backend: Any, env: int) -> None:
    if hasattr(backend, "env_model"):  # the backend's own copy (host_device's, when it has one)
      m = backend.env_model(env)
      self.geom_size, self.geom_rgba = m.geom_size, m.geom_rgba
      return
    task = getattr(backend, "env_task", None)
    model = getattr(task, "model", None)
    if model is None:
      self.geom_size = backend.world.mjx_model.geom_size
      self.geom_rgba = backend.world.mjx_model.geom_rgba
    else:
      from aquacap_mjx.robot.stepper import take_row

      self.geom_size, self.geom_rgba = take_row((model["geom_size"], model["geom_rgba"]), env)


def _EnvPerception(*args: Any, **kw: Any) -> Any:  # noqa: N802 - a class built on first use
  return _env_perception_class()(*args, **kw)


def perception_factory(mode: str = "geometric", vlm_client: Any = None, bias_frd: Any = None):
  """factory(batch, env) -> TaskPerception, for TrialBatch(estimates=...)."""

  def factory(batch: Any, env: int) -> TaskPerception:
    return TaskPerception(batch, env, mode=mode, vlm_client=vlm_client, bias_frd=bias_frd)

  return factory


ESTIMATE_BIAS_MAX_M = 0.2


def _bias(value: Any) -> list[float] | None:
  """estimate_bias checked: None, or three finite numbers within +-ESTIMATE_BIAS_MAX_M."""
  if value is None:
    return None
  try:
    out = [] if isinstance(value, str | bytes) else [float(x) for x in value]
  except (TypeError, ValueError):
    out = []
  if len(out) != 3 or not all(math.isfinite(x) and abs(x) <= ESTIMATE_BIAS_MAX_M for x in out):
    raise ValueError(
      f"estimate_bias must be [forward, right, down] in m, each within "
      f"+-{ESTIMATE_BIAS_MAX_M}; got {value!r}"
    )
  return out


def agent_method(
  variant: str = "full",
  *,
  client: Any = None,
  backend: str | None = None,
  observation: str = "perception",
  estimate_bias: Any = None,
  **budgets: Any,
):
  """The method(api, ctx) of one agent variant (see the module docstring)."""
  if observation not in OBSERVATIONS:
    raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
  bias = _bias(estimate_bias)
  if bias is not None and observation != "perception":
    raise ValueError("estimate_bias applies to perception observations only")
  config = AgentConfig(variant, dataclasses.replace(prompts.budgets(), **budgets))
  if client is None:
    from aquacap_mjx.llm.heuristic import HeuristicClient

    client = HeuristicClient()
    backend = backend or "heuristic"
  label = backend or "openai"

  def method(api: Any, ctx: Any) -> dict[str, Any]:
    est = getattr(ctx, "estimates", None)
    if hasattr(est, "use_task") and hasattr(ctx, "task"):
      est.use_task(ctx.task, getattr(ctx, "trial_seed", 0))
    log = run_agent(config, api, ctx, client)
    log["backend"] = label
    if hasattr(ctx, "log"):
      ctx.log["agent"] = log
    out = {
      "backend": label,
      "agent_status": log["outcome"].get("status"),
      "observation_source": log.get("observation_source"),
    }
    if bias is not None:
      out["estimate_bias_frd"] = bias
    return out

  method.backend = label  # type: ignore[attr-defined]
  method.name = variant  # type: ignore[attr-defined]
  method.privileged = observation == "privileged"  # type: ignore[attr-defined]
  if observation == "perception":
    mode = "vlm_only" if variant == "vlm-perception" else "geometric"
    vlm = client if variant == "vlm-perception" and backend not in (None, "heuristic") else None
    method.estimates = perception_factory(mode, vlm, bias)  # type: ignore[attr-defined]
  else:
    method.estimates = None  # type: ignore[attr-defined]
  return method


def _factory(variant: str):
  def factory(
    client: Any = None,
    backend: str | None = None,
    observation: str = "perception",
    estimate_bias: Any = None,
    **budgets,
  ):
    return agent_method(
      variant,
      client=client,
      backend=backend,
      observation=observation,
      estimate_bias=estimate_bias,
      **budgets,
    )

  factory.__name__ = f"aquacap_{variant.replace('-', '_')}"
  return factory


def register() -> None:
  """Registers every variant in the trial runner's METHODS."""
  from aquacap_mjx.eval import trial

  for v in VARIANTS:
    trial.register_method(v, _factory(v))


try:  # eval/ imports this module as a method provider; without eval/ there is nothing to register
  register()
except ImportError:  # pragma: no cover - eval/ not present
  pass
