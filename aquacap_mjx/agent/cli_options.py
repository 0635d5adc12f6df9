"""The LLM options of `aquacap trial` for the agent methods, and building a method from them.

This module owns `add_llm_arguments` (--backend heuristic|openai|replay, --base-url, --record FILE,
--replay FILE, --observation perception|privileged, --estimate-bias F,R,D) and `build_method`,
which makes the ChatClient (the heuristic backend; the OpenAI-compatible client configured from
AQUACAP_* variables with --base-url overriding; a ReplayClient that never calls out) and the
method with the estimate source it wants. The trial command (eval/trial_cli.py) calls both; methods that take no LLM
(the expert) get built without these options.
"""

from __future__ import annotations

import argparse
import inspect
from typing import Any

BACKENDS = ("heuristic", "openai", "replay")


def add_llm_arguments(p: argparse.ArgumentParser) -> None:
  g = p.add_argument_group(
    "agent methods (full, single-agent, no-memory, open-loop, vlm-perception)"
  )
  g.add_argument("--backend", choices=BACKENDS, default="heuristic", help="LLM backend")
  g.add_argument("--base-url", default=None, help="OpenAI-compatible base URL (--backend openai)")
  g.add_argument("--record", default=None, metavar="FILE", help="append every LLM call to FILE")
  g.add_argument("--replay", default=None, metavar="FILE", help="answer LLM calls from FILE only")
  g.add_argument(
    "--observation",
    choices=("perception", "privileged"),
    default="perception",
    help="agent observations: AquaCap-Perception, or ground truth (development only; recorded)",
  )
  g.add_argument(
    "--estimate-bias",
    type=_bias_arg,
    default=None,
    metavar="F,R,D",
    help="fault injection: add this error (m; forward, right, down in the vehicle's heading "
    "frame) to every perceived target position, as a miscalibrated camera would (recorded)",
  )


def _bias_arg(text: str) -> list[float]:
  try:
    out = [float(x) for x in text.split(",")]
  except ValueError:
    out = []
  if len(out) != 3:
    raise argparse.ArgumentTypeError(f"--estimate-bias needs three numbers F,R,D; got {text!r}")
  return out


def make_client(args: argparse.Namespace) -> tuple[Any, str]:
  """(ChatClient, backend label) from the options; raises ValueError on a bad combination."""
  from aquacap_mjx.llm import cache

  backend = getattr(args, "backend", "heuristic")
  replay = getattr(args, "replay", None)
  record = getattr(args, "record", None)
  if replay and backend not in ("replay", "heuristic"):
    raise ValueError("--replay goes with --backend replay")
  if replay or backend == "replay":
    if not replay:
      raise ValueError("--backend replay needs --replay FILE")
    if record:
      raise ValueError("--record and --replay exclude each other")
    return cache.ReplayClient(replay), "replay"
  if backend == "openai":
    from aquacap_mjx.llm.openai_client import OpenAIChatClient, OpenAIConfig

    over = {"base_url": args.base_url} if getattr(args, "base_url", None) else {}
    client: Any = OpenAIChatClient(OpenAIConfig.from_env(**over))
  else:
    from aquacap_mjx.llm.heuristic import HeuristicClient

    client = HeuristicClient()
  if record:
    client = cache.RecordingClient(client, record)
  return client, backend


def build_method(name: str, args: argparse.Namespace) -> tuple[Any, Any]:
  """(method, estimates for TrialBatch) for a registered method; LLM options only where the
  method's factory takes a client."""
  from aquacap_mjx.eval import trial as trial_lib

  trial_lib.method_names()  # imports the providers
  factory = trial_lib.METHODS[name]
  params = set(inspect.signature(factory).parameters)
  kw: dict[str, Any] = {}
  if "client" in params:
    kw["client"], kw["backend"] = make_client(args)
    if "observation" in params:
      kw["observation"] = getattr(args, "observation", "perception")
  if getattr(args, "estimate_bias", None) is not None:
    if "estimate_bias" not in params:
      raise ValueError(f"method {name!r} takes no --estimate-bias")
    kw["estimate_bias"] = args.estimate_bias
  method = factory(**kw)
  est = getattr(method, "estimates", None)
  return method, (est if est is not None else "privileged")
