"""Determinism of the evaluation end to end with perception in the loop (a reduced run: 3 trials each
of goto_charge_station (pool) and follow_boat (sea), batch 2, a test method that observes through
AquaCap-Perception, so every record carries values drawn from rendered, noisy images):

- the same command again, with the scene families run one after another instead of at once
  (--jobs 1 vs 0), gives identical trials.jsonl apart from the timing fields, bit for bit;
- a trial gives the same record whether its env ran another trial before it or not: with 3 trials
  on 2 envs, trial 2 of each task follows another trial in its env; resuming a copy of the run that
  holds only the trials 0 runs trials 1 and 2 in fresh envs of a batch of the same size (the same
  XLA program), and every record matches bit for bit. This is the property of commit 502dff7 (the
  sensor-noise stream restarts at each trial's seed); before it, trial 2's images depended on how
  many frames its env had rendered for the trial before.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.eval.test_runner import _lines, _run, _same_trials

OPTS = {"tasks": ["goto_charge_station", "follow_boat"], "trials": 3, "method": "test-look"}
KEYS = [(t, i) for t in OPTS["tasks"] for i in range(3)]


def _keys(recs):
  return [(r["task"], r["trial"]) for r in recs]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
  """Both scene families at once (--jobs 0), batch 2."""
  d = tmp_path_factory.mktemp("det_ref")
  r = _run(d, batch=2, jobs=0, **OPTS)
  assert r == {"ran": 6, "complete": True, "total": 6}
  return d


@pytest.mark.slow
def test_records_carry_perception_observations(reference):
  recs = _lines(reference)
  assert _keys(recs) == KEYS
  for r in recs:
    assert r["estimate_source"] == "perception" and r["privileged"] is False
    seen = r["log"]["result"]["seen"]
    assert len(seen) == 2 and all("target" in o for o in seen)
  # Distinct trials saw distinct things (different starts and noise seeds), so the comparisons
  # below compare real observations, not constants.
  firsts = [json.dumps(r["log"]["result"]["seen"][0], sort_keys=True) for r in recs]
  assert len(set(firsts)) == len(firsts)


@pytest.mark.slow
def test_same_command_one_family_at_a_time_is_identical(tmp_path, reference):
  d = tmp_path / "jobs1"
  assert _run(d, batch=2, jobs=1, **OPTS)["complete"]
  sessions = json.loads((d / "run.json").read_text())["sessions"]
  assert sessions[0]["jobs"] == 1
  _same_trials(_lines(d), _lines(reference))  # bit for bit, timing fields aside


@pytest.mark.slow
def test_trial_after_another_in_its_env_equals_it_in_a_fresh_env(tmp_path, reference):
  d = tmp_path / "fresh"
  d.mkdir()
  (d / "run.json").write_bytes((reference / "run.json").read_bytes())
  lines = (reference / "trials.jsonl").read_text().splitlines(keepends=True)
  firsts = [ln for ln in lines if json.loads(ln)["trial"] == 0]
  assert len(firsts) == 2
  (d / "trials.jsonl").write_text("".join(firsts))
  r = _run(d, batch=2, jobs=0, **OPTS)  # trials 1 and 2 of each task: 2 fresh envs per family
  assert r == {"ran": 4, "complete": True, "total": 6}
  _same_trials(_lines(d), _lines(reference))
