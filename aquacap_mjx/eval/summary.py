"""Summaries of an evaluation run: summary.json and summary.md in the seed's Table II layout, with
per-task rows, failure reasons and the agent's costs.

Owns the rendering of a run's records (trials.jsonl) into these two files; the metrics and the
Table II/III cells come from tasks/metrics.py (no metric is computed here). Does not own the records
or the plot (plot.py).
"""

from __future__ import annotations

import collections
import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from aquacap_mjx.eval import store
from aquacap_mjx.tasks import metrics

SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
# Agent cost fields summed over trials when present.
COST_FIELDS = ("llm_calls", "tokens", "replans", "rewrites")


def _metric_record(r: Mapping[str, Any]) -> dict[str, Any]:
  """The fields tasks/metrics.py reads, with JSON nulls and non-finite values as None."""
  out = {k: r.get(k) for k in ("task", "family", "success", "duration_s", "stage_success", "spl")}
  out["mtd"] = r.get("mtd")
  for k in ("duration_s", "spl", "mtd"):
    v = out[k]
    if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v)):
      out[k] = None
  return out


def failure_category(reason: Any) -> str:
  """A failure reason without its trial-specific numbers: the text before the first ": ", numbers
  as N ("time limit 180 s: ended 3.2 m from the goal" -> "time limit N s")."""
  if not reason:
    return "unknown"
  head = str(reason).split(": ", 1)[0]
  return re.sub(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", "N", head)


def summarize_run(
  records: Sequence[Mapping[str, Any]],
  run: Mapping[str, Any] | None = None,
  expected: Sequence[tuple[str, int]] | None = None,
) -> dict[str, Any]:
  """The summary.json object: the metrics summary (metrics.summarize), counts of expected, finished
  and missing trials, failure reasons, agent costs and the run's identity (method, backend, suite)."""
  recs = [_metric_record(r) for r in records]
  summ = metrics.summarize(recs) if recs else None
  cfg = dict((run or {}).get("config", {}))
  keys = [store.trial_key(r) for r in records]
  missing = [] if expected is None else [k for k in expected if k not in set(keys)]
  reasons = collections.Counter(
    failure_category(r.get("failure_reason")) for r in records if not r.get("success")
  )
  costs: dict[str, Any] = {}
  for f in COST_FIELDS:
    vals = [r[f] for r in records if isinstance(r.get(f), (int, float))]
    if vals:
      costs[f] = {"total": sum(vals), "mean_per_trial": sum(vals) / len(vals)}
  return {
    "method": cfg.get("method"),
    "backend": cfg.get("backend"),
    "suite": cfg.get("suite"),
    "method_config": dict(cfg.get("method_config") or {}),
    "config_hash": (run or {}).get("config_hash"),
    "expected_trials": len(expected) if expected is not None else len(records),
    "finished_trials": len(records),
    "missing_trials": [list(k) for k in missing],
    "complete": not missing,
    "summary": summ,
    "failure_reasons": dict(reasons.most_common()),
    "costs": costs,
    "estimate_sources": dict(collections.Counter(str(r.get("estimate_source")) for r in records)),
  }


def _fmt(x: Any, digits: int, unit: str = "") -> str:
  if x is None:
    return "-"
  return f"{metrics._fixed(x, digits)}{unit}"


def _task_rows(summ: Mapping[str, Any], scenes: Mapping[str, str]) -> list[str]:
  lines = [
    "| Task | Family | Scene | Success/n | SR (%) | 95% CI (%) | SPL | ASD (s) | SSR (%) | MTD (m) |",
    "|---|---|---|---|---|---|---|---|---|---|",
  ]
  for name, b in summ["tasks"].items():
    k, n = b["successes"], b["trials"]
    ssr = "-"
    if b["family"] == "transporting":
      ssr = f"{metrics._pct(b['stage_successes'], n)}"
    cells = [
      name,
      b["family"],
      scenes.get(name, "-"),
      f"{k}/{n}",
      metrics._pct(k, n),
      metrics._ci_pct(b["sr_ci"]),
      _fmt(b.get("spl"), 3),
      _fmt(b["asd"], 2),
      ssr,
      _fmt(b.get("mtd"), 2),
    ]
    lines.append("| " + " | ".join(cells) + " |")
  return lines


def render_markdown(s: Mapping[str, Any], scenes: Mapping[str, str] | None = None) -> str:
  """summary.md from a summarize_run object."""
  title = f"# Evaluation: method {s['method']}, backend {s['backend']}, suite {s['suite']}"
  out = [title, ""]
  if s.get("method_config"):  # e.g. a fault injection (estimate_bias): part of the run's identity
    out += [f"Method config: `{json.dumps(s['method_config'], sort_keys=True)}`", ""]
  status = f"{s['finished_trials']} of {s['expected_trials']} trials finished" + (
    "" if s["complete"] else f" ({len(s['missing_trials'])} missing: the run is incomplete)"
  )
  out += [status, ""]
  summ = s["summary"]
  if summ is None:
    out.append("No finished trials yet.")
    return "\n".join(out) + "\n"
  label = str(s["method"])
  out += [
    "## Table II layout (SR with Wilson 95% intervals)",
    "",
    "SPL averaged over every navigation trial with a shortest path and MTD over every tracking "
    "trial (Anderson et al. 2018):",
    "",
    metrics.table_ii_markdown({label: summ}, with_ci=True).rstrip(),
    "",
    "The seed's convention (SPL and MTD over successful trials only):",
    "",
    metrics.table_ii_markdown({label: summ}, convention="seed").rstrip(),
    "",
    "## Per task",
    "",
    *_task_rows(summ, scenes or {}),
    "",
  ]
  if s["failure_reasons"]:
    out += ["## Failure reasons", "", "| Reason (numbers as N) | Trials |", "|---|---|"]
    out += [f"| {k} | {v} |" for k, v in s["failure_reasons"].items()]
    out.append("")
  if s["costs"]:
    out += ["## Agent costs", "", "| Field | Total | Mean per trial |", "|---|---|---|"]
    for k, v in s["costs"].items():
      out.append(f"| {k} | {v['total']} | {metrics._fixed(v['mean_per_trial'], 2)} |")
    out.append("")
  srcs = s.get("estimate_sources") or {}
  if srcs:
    out.append(
      "Target estimates: " + ", ".join(f"{k} ({v} trials)" for k, v in sorted(srcs.items()))
    )
    out.append("")
  return "\n".join(out)


def write(
  out_dir: Path | str,
  records: Sequence[Mapping[str, Any]],
  run: Mapping[str, Any] | None = None,
  expected: Sequence[tuple[str, int]] | None = None,
  scenes: Mapping[str, str] | None = None,
) -> dict[str, Any]:
  """Writes summary.json and summary.md into out_dir (atomically); returns the summary object."""
  out_dir = Path(out_dir)
  s = summarize_run(records, run, expected)
  store.write_atomic(out_dir / SUMMARY_JSON, json.dumps(s, indent=2) + "\n")
  store.write_atomic(out_dir / SUMMARY_MD, render_markdown(s, scenes))
  return s
