"""The sensor-noise key stream restarts per trial (PerceptionEstimates.reset_noise): a trial's
images must not depend on which trials ran in the same env before it (eval determinism)."""

from __future__ import annotations

import threading

import jax
import numpy as np

from aquacap_mjx.perception.estimates import PerceptionEstimates


class _KeyRecorder:
  """Stands in for the Renderer: records the noise key of every render call."""

  def __init__(self):
    self.keys = []

  def render(self, data, key, model=None):
    self.keys.append(np.asarray(jax.random.key_data(key)).tolist())
    return {}


def _estimates(renderer) -> PerceptionEstimates:
  # Only the attributes frames() reads; the full constructor needs a compiled scene.
  est = object.__new__(PerceptionEstimates)
  est.renderer, est.models, est._lock = renderer, None, threading.Lock()
  est._data = lambda env: {}
  est._last = {}
  est.reset_noise(0)
  return est


def test_reset_noise_restarts_the_key_stream():
  r = _KeyRecorder()
  est = _estimates(r)
  est.reset_noise(1234)
  for _ in range(3):
    est.frames(0)
  first = list(r.keys)
  # Another trial ran in between: more renders with another seed.
  est.reset_noise(99)
  est.frames(0)
  est.reset_noise(1234)
  r.keys.clear()
  for _ in range(3):
    est.frames(0)
  assert r.keys == first
  assert len({tuple(k) for k in first}) == 3  # and the keys within a trial differ


class _Rendered(Exception):
  pass


class _Backend:
  def state(self, env):
    return {"time": 0.5, "vehicle": [0.0] * 12}


def test_a_new_trial_does_not_reuse_the_last_trials_observation_at_the_same_time():
  """Observations are cached per env by sim time, which restarts each trial: after reset_noise (a
  new trial) an observation at the same time must be computed afresh, not the old trial's."""

  class _Raising:
    def render(self, data, key, model=None):
      raise _Rendered

  est = _estimates(_Raising())
  est.backend = _Backend()
  old = {"time_s": 0.5, "from": "the last trial"}
  est._last[0] = (0.5, old)
  assert est.observation(0) is old  # same trial, same time: the cached observation
  est.reset_noise(7)
  try:
    est.observation(0)
  except _Rendered:
    pass  # it rendered the new trial's frames
  else:
    raise AssertionError("the last trial's cached observation was returned")
