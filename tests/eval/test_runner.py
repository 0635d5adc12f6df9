"""The evaluation runner end to end on CPU (a reduced run: one scene family, 4 trials of
goto_charge_station, a short test method and trial clock; the smoke suite itself takes far longer on
2 cores): kill -9 mid-run and resume, a torn trials.jsonl, batch-size independence and
determinism, a refused config change, and the summary against an independent recomputation."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aquacap_mjx.eval import store
from tests.eval import independent

ROOT = Path(__file__).resolve().parents[2]
DRIVER = Path(__file__).with_name("_eval_run.py")
OPTS = {"tasks": ["goto_charge_station"], "trials": 4}
KEYS = [("goto_charge_station", i) for i in range(4)]


def _start(out: Path, env: dict | None = None, **over) -> subprocess.Popen:
  return subprocess.Popen(
    [sys.executable, str(DRIVER), str(out), json.dumps(dict(OPTS, **over))],
    cwd=ROOT,
    env=env,
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
    text=True,
  )


def _run(out: Path, env: dict | None = None, **over) -> dict:
  p = _start(out, env, **over)
  so, se = p.communicate(timeout=1800)
  assert p.returncode == 0, se[-3000:]
  return json.loads(so.strip().splitlines()[-1])


def _lines(out: Path) -> list[dict]:
  return independent.read_jsonl(out / "trials.jsonl")


def _keys(recs):
  return [(r["task"], r["trial"]) for r in recs]


def _diff(a, b, path="", rtol=0.0):
  """Paths where two JSON values differ (floats within rtol count as equal)."""
  if isinstance(a, dict) and isinstance(b, dict):
    keys = sorted(set(a) | set(b))
    return [d for k in keys for d in _diff(a.get(k), b.get(k), f"{path}.{k}", rtol)]
  if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
    return [
      d
      for i, (x, y) in enumerate(zip(a, b, strict=True))
      for d in _diff(x, y, f"{path}[{i}]", rtol)
    ]
  if rtol and isinstance(a, float) and isinstance(b, float):
    return [] if abs(a - b) <= rtol * max(abs(a), abs(b), 1.0) else [f"{path}: {a!r} != {b!r}"]
  return [] if a == b else [f"{path}: {a!r:.60} != {b!r:.60}"]


def _same_trials(a, b, rtol=0.0):
  """Equal apart from the timing fields; rtol > 0 lets floats differ by round-off."""
  da = store.strip_timing(a)
  db = store.strip_timing(b)
  assert len(da) == len(db)
  diffs = [
    f"trial {i}{d}"
    for i, (x, y) in enumerate(zip(da, db, strict=True))
    for d in _diff(x, y, rtol=rtol)
  ]
  assert not diffs, "\n".join(diffs[:20])


# A family's batch of another size is another XLA program (vmap over 1 vs 2 envs), whose float32
# results may differ in the last bits; the host then carries them into float64 arguments. Trials
# resumed in a batch of another size agree to round-off, not bit for bit.
ROUNDOFF = 1e-9


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
  """A complete run with batch 2 (the reference the others must reproduce)."""
  d = tmp_path_factory.mktemp("ref")
  r = _run(d, batch=2)
  assert r == {"ran": 4, "complete": True, "total": 4}
  return d


@pytest.mark.slow
def test_kill9_mid_run_then_resume_loses_and_repeats_nothing(tmp_path, reference_run):
  d = tmp_path / "run"
  p = _start(d, batch=1)  # one env: trials finish one by one, so a kill lands mid-run
  path = d / "trials.jsonl"
  deadline = time.monotonic() + 1500
  while time.monotonic() < deadline and p.poll() is None:
    if path.exists() and path.read_bytes().count(b"\n") >= 1:
      break
    time.sleep(0.02)
  assert p.poll() is None, "the run ended before it could be killed"
  os.kill(p.pid, signal.SIGKILL)
  p.wait()
  before = _keys(_lines(d))
  assert 1 <= len(before) < 4
  r = _run(d, batch=2)  # a resume may use another batch size
  assert r["ran"] == 4 - len(before) and r["complete"]
  recs = _lines(d)
  assert _keys(recs) == KEYS  # each trial exactly once, in suite order
  sessions = json.loads((d / "run.json").read_text())["sessions"]
  assert [s["batch"] for s in sessions] == [1, 2]
  # Same trials as the uninterrupted batch-2 run, timing fields aside (resumed in other batch
  # sizes: equal to round-off).
  _same_trials(recs, _lines(reference_run), rtol=ROUNDOFF)


@pytest.mark.slow
def test_same_command_gives_identical_trials(tmp_path, reference_run):
  d = tmp_path / "again"
  assert _run(d, batch=2)["complete"]
  _same_trials(_lines(d), _lines(reference_run))  # bit for bit, timing fields aside


@pytest.mark.slow
def test_sharded_eval_over_two_devices_gives_the_same_trials(tmp_path, reference_run):
  # 2 forced host devices, the batch of 2 split one env per device (sim/sharding.py).
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
  d = tmp_path / "sharded"
  assert _run(d, env, batch=2, shard=True)["complete"]
  devices = json.loads((d / "run.json").read_text())["sessions"][0]["devices"]
  assert devices["mesh"]["devices"] == 2
  _same_trials(_lines(d), _lines(reference_run), rtol=ROUNDOFF)  # another partitioning


@pytest.mark.slow
def test_torn_line_is_dropped_and_rerun(tmp_path, reference_run):
  d = tmp_path / "torn"
  d.mkdir()
  for f in ("run.json", "trials.jsonl"):
    (d / f).write_bytes((reference_run / f).read_bytes())
  data = (d / "trials.jsonl").read_bytes()
  ends = [i for i, c in enumerate(data) if c == ord("\n")]
  (d / "trials.jsonl").write_bytes(data[: ends[1] + 1 + (ends[2] - ends[1]) // 2])  # mid line 3
  r = _run(d, batch=2)
  assert r["ran"] == 2 and r["complete"]
  _same_trials(_lines(d), _lines(reference_run))


@pytest.mark.slow
def test_summary_matches_independent_recomputation(reference_run):
  recs = _lines(reference_run)
  ref = independent.recompute(recs)
  s = json.loads((reference_run / "summary.json").read_text())
  assert s["complete"] and s["finished_trials"] == 4 and s["missing_trials"] == []
  nav = s["summary"]["families"]["navigation"]
  b = ref["families"]["navigation"]
  assert (nav["successes"], nav["trials"]) == (b["k"], b["n"])
  assert nav["sr_ci"] == pytest.approx(b["ci"], abs=1e-12)
  assert nav["spl"] == pytest.approx(b["spl"], abs=1e-12)
  assert (reference_run / "sr_per_task.png").read_bytes()[:4] == b"\x89PNG"
  md = (reference_run / "summary.md").read_text()
  assert f"| goto_charge_station | navigation | pool | {b['k']}/{b['n']} |" in md
  run = json.loads((reference_run / "run.json").read_text())
  assert run["complete"] and run["config"]["trials_per_task"] == {"goto_charge_station": 4}
  assert run["sessions"][0]["commit"] is None or len(run["sessions"][0]["commit"]) == 40
  for r in recs:  # the record fields
    for k in (
      "task",
      "trial",
      "seed",
      "method",
      "backend",
      "success",
      "stage_success",
      "duration_s",
      "spl",
      "mtd",
      "llm_calls",
      "tokens",
      "replans",
      "rewrites",
      "failure_reason",
    ):
      assert k in r, k


@pytest.mark.slow
def test_changed_config_is_refused(reference_run):
  from tests.eval import _eval_run

  _eval_run.register()
  before = (reference_run / "trials.jsonl").read_bytes()
  with pytest.raises(store.ConfigMismatch, match="trials_per_task"):
    from aquacap_mjx.eval import runner

    runner.run_eval(_eval_run.options(dict(OPTS, trials=3)), reference_run, quiet=True)
  assert (reference_run / "trials.jsonl").read_bytes() == before


def test_cli_refuses_bad_options(tmp_path, capsys):
  from aquacap_mjx import cli

  assert cli.main(["eval", "--tasks", "nope", "--method", "expert", "--out", str(tmp_path)]) == 2
  assert "nope not in suite smoke" in capsys.readouterr().err
  assert cli.main(["eval", "--method-config", "[1]", "--out", str(tmp_path)]) == 2
  assert "JSON object" in capsys.readouterr().err
  assert cli.main(["eval", "--trials", "99", "--suite", "paper", "--out", str(tmp_path)]) == 2
  assert "defines only" in capsys.readouterr().err
  assert cli.main(["compare", str(tmp_path)]) == 2
  assert cli.main(["eval", "--method", "ppo", "--out", str(tmp_path)]) == 2
  assert "needs a checkpoint directory" in capsys.readouterr().err
  args = ["eval", "--method", "ppo", "--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path)]
  assert cli.main(args) == 2
  assert "is not a PPO run directory" in capsys.readouterr().err
  assert not (tmp_path / "run.json").exists()


@pytest.mark.slow
def test_agents_on_the_host_device_run_off_the_batch_and_give_the_same_trials(tmp_path):
  # 2 forced host devices: the batch on the first, agent_device "host" puts the agents' rows and
  # their own arrays on the last (the CPU beside an accelerator); rendering, the gripper readout
  # and the inverse kinematics then run there. The trials match the agents run on the batch's
  # device (the default on CPU) to round-off.
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
  over = {"trials": 2, "method": "test-arm-look"}
  runs = {}
  for where in ("host", "sim"):
    d = tmp_path / where
    assert _run(d, env, agent_device=where, **over)["complete"]
    devices = json.loads((d / "run.json").read_text())["sessions"][0]["devices"]
    runs[where] = (devices, _lines(d))
  assert runs["host"][0]["agent_device"] == "cpu:1" and runs["sim"][0]["agent_device"] == "sim"
  seen = {}
  for where, (_, recs) in runs.items():
    assert len(recs) == 2
    seen[where] = [r["log"]["result"].pop("devices") for r in recs]
    assert all(r["log"]["result"]["reach"]["ok"] for r in recs)
  assert seen["host"] == [{"row": ["cpu:1"], "made": ["cpu:1"]}] * 2
  assert seen["sim"] == [{"row": ["cpu:0"], "made": ["cpu:0"]}] * 2
  _same_trials(runs["host"][1], runs["sim"][1], rtol=ROUNDOFF)
