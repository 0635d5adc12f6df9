"""summary.json / summary.md / the plot / compare, checked against an independent recomputation
(tests/eval/independent.py) and the seed paper's own interval (26/40 -> 49.51-77.87 %)."""

from __future__ import annotations

import json
import random

import pytest

from aquacap_mjx.eval import compare, plot, store, summary
from tests.eval import independent

FAM = {"nav": "navigation", "grab": "grasping", "move": "transporting", "follow": "tracking"}


def _records(seed=0, n=40):
  rng = random.Random(seed)
  out = []
  for task, fam in FAM.items():
    for i in range(n):
      ok = rng.random() < 0.65
      r = {"task": task, "trial": i, "family": fam, "success": ok, "wall_s": rng.random()}
      r["duration_s"] = round(rng.uniform(20, 200), 3) if ok else None
      r["failure_reason"] = None if ok else rng.choice(["timeout", "lost target"])
      if fam == "navigation":
        r["spl"] = round(rng.uniform(0.3, 1.0), 4) if ok else 0.0
      if fam == "transporting":
        r["stage_success"] = ok or rng.random() < 0.5
      if fam == "tracking":
        r["mtd"] = round(rng.uniform(1.0, 3.0), 3)
      r["llm_calls"] = rng.randint(2, 9)
      out.append(r)
  return out


def _write_run(d, recs, method="m", method_config=None):
  cfg = {"suite": "t", "method": method, "backend": "heuristic"}
  if method_config:
    cfg["method_config"] = method_config
  with store.RunStore(d).open(cfg, {}) as s:
    for r in recs:
      s.append(r)
    s.finalize([store.trial_key(r) for r in recs])
  return json.loads((d / "run.json").read_text())


def test_seed_interval_reference():
  lo, hi = independent.wilson(26, 40)
  assert (round(100 * lo, 2), round(100 * hi, 2)) == (49.51, 77.87)


def test_summary_matches_independent_recomputation(tmp_path):
  recs = _records()
  run = _write_run(tmp_path, recs)
  s = summary.write(tmp_path, recs, run, [store.trial_key(r) for r in recs])
  ref = independent.recompute(independent.read_jsonl(tmp_path / "trials.jsonl"))
  got = json.loads((tmp_path / "summary.json").read_text())
  assert got == json.loads(json.dumps(s))
  assert got["complete"] and got["finished_trials"] == 160
  fam = got["summary"]["families"]
  for f, b in ref["families"].items():
    assert fam[f]["successes"] == b["k"] and fam[f]["trials"] == b["n"]
    assert fam[f]["sr_ci"] == pytest.approx(b["ci"], abs=1e-12)
    assert fam[f]["asd"] == pytest.approx(b["asd"])
  assert fam["navigation"]["spl"] == pytest.approx(ref["families"]["navigation"]["spl"])
  assert fam["transporting"]["ssr"] == pytest.approx(ref["families"]["transporting"]["ssr"])
  assert fam["tracking"]["mtd"] == pytest.approx(ref["families"]["tracking"]["mtd"])
  ov = got["summary"]["overall"]
  assert (ov["successes"], ov["trials"]) == (ref["overall"]["k"], ref["overall"]["n"])
  for t, b in ref["tasks"].items():
    assert got["summary"]["tasks"][t]["successes"] == b["k"]
  assert got["costs"]["llm_calls"]["total"] == sum(r["llm_calls"] for r in recs)
  assert sum(got["failure_reasons"].values()) == ref["overall"]["n"] - ref["overall"]["k"]
  md = (tmp_path / "summary.md").read_text()
  k, n = ref["overall"]["k"], ref["overall"]["n"]
  assert f"({k}/{n})" in md
  lo, hi = ref["overall"]["ci"]
  assert f"{100 * lo:.2f}" in md or f"{100 * hi:.2f}" in md
  nav = ref["tasks"]["nav"]
  assert f"| nav | navigation | - | {nav['k']}/{nav['n']} |" in md


def test_incomplete_run_says_so(tmp_path):
  recs = _records(n=3)
  run = _write_run(tmp_path, recs[:-1])
  s = summary.write(tmp_path, recs[:-1], run, [store.trial_key(r) for r in recs])
  assert not s["complete"] and s["missing_trials"] == [list(store.trial_key(recs[-1]))]
  assert "incomplete" in (tmp_path / "summary.md").read_text()


def test_plot_is_a_png(tmp_path):
  recs = _records(n=5)
  s = summary.summarize_run(recs)
  p = plot.plot_sr_per_task(s, tmp_path / "sr.png")
  assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  assert plot.plot_sr_per_task(summary.summarize_run([]), tmp_path / "none.png") is None


def test_plot_all_succeeded(tmp_path):
  # 6/6 on a task: its Wilson upper bound must be exactly 100%, or matplotlib rejects the negative
  # whisker ("'xerr' must not contain negative values", which stopped a GPU run's merge).
  recs = _records(n=6)
  for r in recs:
    r.update(success=True, duration_s=r["duration_s"] or 50.0, failure_reason=None)
    if "stage_success" in r:
      r["stage_success"] = True
    if "spl" in r:
      r["spl"] = r["spl"] or 0.5
  s = summary.summarize_run(recs)
  assert all(b["sr"] == 1.0 and b["sr_ci"][1] == 1.0 for b in s["summary"]["tasks"].values())
  assert plot.plot_sr_per_task(s, tmp_path / "sr.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_table_iii_from_folders(tmp_path):
  a, b = tmp_path / "a", tmp_path / "b"
  ra, rb = _records(1), _records(2)
  _write_run(a, ra, "full")
  _write_run(b, rb, "no-memory")
  text = compare.compare([a, b])
  for label, recs in (("full", ra), ("no-memory", rb)):
    ref = independent.recompute(recs)["overall"]
    lo, hi = ref["ci"]
    row = f"| {label} | {ref['k']}/{ref['n']} | {100 * ref['k'] / ref['n']:.2f} |"
    assert row in text, text
  assert "different trial sets" not in text
  with pytest.raises(store.StoreError, match="not an evaluation run"):
    compare.compare([tmp_path])


def test_a_method_config_is_shown_in_the_summary_and_the_comparison(tmp_path):
  # An injected fault (estimate_bias) is part of what a run is: its summary and its row say so.
  recs = _records(5, n=3)
  bias = {"estimate_bias": [-0.03, 0.0, -0.03]}
  run = _write_run(tmp_path / "b", recs, "full", bias)
  summary.write(tmp_path / "b", recs, run)
  md = (tmp_path / "b" / "summary.md").read_text()
  assert 'Method config: `{"estimate_bias": [-0.03, 0.0, -0.03]}`' in md
  assert json.loads((tmp_path / "b" / "summary.json").read_text())["method_config"] == bias
  run = _write_run(tmp_path / "a", recs, "full")
  summary.write(tmp_path / "a", recs, run)
  assert "Method config" not in (tmp_path / "a" / "summary.md").read_text()
  text = compare.compare([tmp_path / "a", tmp_path / "b"])
  assert "| full | " in text and "| full estimate_bias=[-0.03, 0.0, -0.03] | " in text


def test_merge_parts_of_a_split_run(tmp_path):
  recs = _records(3, n=6)
  tasks = list(FAM)
  order = [(t, i) for t in tasks for i in range(6)]
  by_key = {store.trial_key(r): r for r in recs}
  base = {"suite": "t", "method": "m", "backend": "heuristic", "tasks": tasks}
  base["trials_per_task"] = {t: 6 for t in tasks}
  dirs = []
  for i in range(2):
    d = tmp_path / f"p{i}"
    with store.RunStore(d).open(dict(base, part=[i, 2]), {}) as s:
      for k in order[i::2]:
        s.append(by_key[k])
    dirs.append(d)
  s = compare.merge(dirs, tmp_path / "all")
  assert s["complete"] and s["finished_trials"] == 24
  got = independent.read_jsonl(tmp_path / "all" / "trials.jsonl")
  assert [store.trial_key(r) for r in got] == order
  ref = independent.recompute(recs)["overall"]
  assert (s["summary"]["overall"]["successes"], s["summary"]["overall"]["trials"]) == (
    ref["k"],
    ref["n"],
  )
  with pytest.raises(store.StoreError, match="not 0..1"):
    compare.merge([dirs[0], dirs[0]], tmp_path / "bad")


def test_a_failing_plot_does_not_stop_a_merge(tmp_path, monkeypatch, capsys):
  # The figure is drawn after the trials and the summary are written: a fault in it (here
  # matplotlib refusing the data) is a warning, and the merge returns its summary for printing.
  recs = _records(4, n=3)
  tasks = list(FAM)
  base = {"suite": "t", "method": "m", "backend": "heuristic", "tasks": tasks}
  base["trials_per_task"] = {t: 3 for t in tasks}
  d = tmp_path / "p0"
  with store.RunStore(d).open(dict(base, part=[0, 1]), {}) as s:
    for r in recs:
      s.append(r)

  def refuse(*_a, **_k):
    raise ValueError("'xerr' must not contain negative values")

  monkeypatch.setattr(plot, "plot_sr_per_task", refuse)
  s = compare.merge([d], tmp_path / "all")
  assert s["finished_trials"] == len(recs)
  assert (tmp_path / "all" / "summary.md").exists() and (tmp_path / "all" / "trials.jsonl").exists()
  assert not (tmp_path / "all" / plot.PLOT_PNG).exists()
  err = capsys.readouterr().err
  assert "plot not written" in err and "xerr" in err
