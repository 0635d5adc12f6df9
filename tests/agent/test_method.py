"""The agent methods in the trial runner's registry, and the trial command's LLM options."""

from __future__ import annotations

import argparse

import pytest

from aquacap_mjx.agent import cli_options, method
from aquacap_mjx.eval import trial as trial_lib
from aquacap_mjx.llm.cache import RecordingClient, ReplayClient
from aquacap_mjx.llm.heuristic import HeuristicClient


def _args(**kw) -> argparse.Namespace:
  p = argparse.ArgumentParser()
  cli_options.add_llm_arguments(p)
  a = p.parse_args([])
  for k, v in kw.items():
    setattr(a, k, v)
  return a


def test_every_variant_is_registered():
  names = trial_lib.method_names()
  for v in ("full", "single-agent", "no-memory", "open-loop", "vlm-perception"):
    assert v in names
    m = trial_lib.get_method(v)
    assert m.backend == "heuristic" and m.privileged is False
    assert callable(m.estimates)  # perception, asked of the trial batch


def test_perception_modes_and_privileged_development_mode():
  full = method.agent_method("full")
  vlm = method.agent_method("vlm-perception")
  tp_full = full.estimates(object(), 0)
  tp_vlm = vlm.estimates(object(), 0)
  assert (tp_full.mode, tp_vlm.mode) == ("geometric", "vlm_only")
  dev = method.agent_method("full", observation="privileged")
  assert dev.estimates is None and dev.privileged is True
  with pytest.raises(ValueError, match="observation"):
    method.agent_method("full", observation="ground-truth")
  with pytest.raises(ValueError, match="variant"):
    method.agent_method("fully")


def test_an_estimate_bias_is_checked_and_reaches_the_estimate_source():
  m = method.agent_method("no-memory", estimate_bias=[-0.03, 0, -0.03])
  assert m.estimates(object(), 0).bias_frd == [-0.03, 0.0, -0.03]
  assert method.agent_method("full").estimates(object(), 0).bias_frd is None
  for bad in ([0.1, 0.0], [0.3, 0.0, 0.0], [float("nan"), 0, 0], "0.1,0,0", "123", 5):
    with pytest.raises(ValueError, match="estimate_bias must be"):
      method.agent_method("full", estimate_bias=bad)
  with pytest.raises(ValueError, match="perception observations only"):
    method.agent_method("full", observation="privileged", estimate_bias=[0.01, 0, 0])
  # The trial command's option: three numbers, and only for methods that take it.
  p = argparse.ArgumentParser()
  cli_options.add_llm_arguments(p)
  assert p.parse_args(["--estimate-bias=-0.03,0,0.01"]).estimate_bias == [-0.03, 0.0, 0.01]
  with pytest.raises(SystemExit):
    p.parse_args(["--estimate-bias", "0.1,0"])
  m, est = cli_options.build_method("full", _args(estimate_bias=[0.02, 0.0, 0.0]))
  assert est(object(), 0).bias_frd == [0.02, 0.0, 0.0]
  with pytest.raises(ValueError, match="takes no --estimate-bias"):
    cli_options.build_method("expert", _args(estimate_bias=[0.02, 0.0, 0.0]))


def test_client_options(tmp_path):
  c, label = cli_options.make_client(_args())
  assert isinstance(c, HeuristicClient) and label == "heuristic"
  rec = tmp_path / "r.jsonl"
  c, label = cli_options.make_client(_args(record=str(rec)))
  assert isinstance(c, RecordingClient) and label == "heuristic"
  c.complete("policy", [{"role": "user", "content": "## Instruction\nGo to the tower"}])
  c, label = cli_options.make_client(_args(backend="replay", replay=str(rec)))
  assert isinstance(c, ReplayClient) and label == "replay"
  with pytest.raises(ValueError, match="needs --replay"):
    cli_options.make_client(_args(backend="replay"))
  with pytest.raises(ValueError, match="exclude"):
    cli_options.make_client(_args(backend="replay", replay=str(rec), record=str(rec)))


def test_build_method_passes_llm_options_only_to_agent_methods():
  m, est = cli_options.build_method("full", _args(observation="privileged"))
  assert m.backend == "heuristic" and est == "privileged"
  m, est = cli_options.build_method("full", _args())
  assert callable(est)
  expert, est = cli_options.build_method("expert", _args())
  assert est == "privileged"


def test_one_renderer_per_batch_and_batches_do_not_wait_for_each_other(monkeypatch):
  """Every worker of a batch gets the same Renderer, built once; a batch whose renderer is slow to
  build does not hold up another batch's workers (--jobs 0 runs every scene family at once)."""
  import threading
  import time
  import types

  from aquacap_mjx.render import renderer as renderer_lib

  built, release = [], threading.Event()

  class SlowRenderer:
    def __init__(self, world):
      built.append(world)
      if world == "slow":
        release.wait(10.0)

  monkeypatch.setattr(renderer_lib, "Renderer", SlowRenderer)
  slow, fast = types.SimpleNamespace(world="slow"), types.SimpleNamespace(world="fast")
  got: dict[str, list] = {"slow": [], "fast": []}

  def ask(batch):
    got[batch.world].append(method._renderer(batch))

  slow_threads = [threading.Thread(target=ask, args=(slow,)) for _ in range(4)]
  for t in slow_threads:
    t.start()
  time.sleep(0.2)  # the slow batch is building now
  fast_threads = [threading.Thread(target=ask, args=(fast,)) for _ in range(4)]
  for t in fast_threads:
    t.start()
  for t in fast_threads:
    t.join(5.0)
  assert len(got["fast"]) == 4 and not got["slow"]  # served while the slow build still runs
  release.set()
  for t in slow_threads:
    t.join(5.0)
  assert len(got["slow"]) == 4
  assert built.count("slow") == 1 and built.count("fast") == 1
  assert len({id(r) for r in got["slow"]}) == 1 and len({id(r) for r in got["fast"]}) == 1
