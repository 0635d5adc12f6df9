"""`aquacap compare DIR1 DIR2 ...`: the seed's Table III (and Table II) across evaluation runs.

Owns reading several results folders and rendering them side by side; every number comes from
tasks/metrics.py over each folder's trials.jsonl. Runs over different trial sets are compared but
flagged, since their pooled SRs are then not over the same trials.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from aquacap_mjx.eval import store
from aquacap_mjx.eval import summary as summary_lib
from aquacap_mjx.tasks import metrics


def load_run(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
  """(run.json, records) of a results folder; a torn last line is skipped (the file untouched)."""
  path = Path(path)
  if not path.is_dir():
    raise store.StoreError(f"{path} is not a folder")
  rp = path / store.RUN_JSON
  if not rp.exists():
    raise store.StoreError(f"{path} has no {store.RUN_JSON}: not an evaluation run folder")
  run = json.loads(rp.read_text())
  return run, store.read_trials(path / store.TRIALS_JSONL).records


def _label(run: dict[str, Any], path: Path, taken: set[str]) -> str:
  cfg = run.get("config", {})
  base = str(cfg.get("method") or path.name)
  if cfg.get("backend") not in (None, "heuristic"):
    base += f" ({cfg['backend']})"
  mc = cfg.get("method_config") or {}
  if mc:  # e.g. an injected fault: rows of one method under different configs must differ
    base += " " + ", ".join(f"{k}={json.dumps(v)}" for k, v in sorted(mc.items()))
  label = base if base not in taken else f"{base} [{path.name}]"
  taken.add(label)
  return label


def compare(dirs: list[Path]) -> str:
  """Markdown: Table III layout over the runs, Table II layout, and notes on differing trial sets."""
  if not dirs:
    raise ValueError("compare needs at least one run folder")
  summaries: dict[str, Any] = {}
  keysets: dict[str, set] = {}
  notes: list[str] = []
  taken: set[str] = set()
  for d in dirs:
    run, recs = load_run(d)
    label = _label(run, Path(d), taken)
    if not recs:
      notes.append(f"- {label} ({d}): no finished trials, left out")
      continue
    summaries[label] = metrics.summarize([summary_lib._metric_record(r) for r in recs])
    keysets[label] = {store.trial_key(r) for r in recs}
    if not run.get("complete"):
      notes.append(f"- {label} ({d}): incomplete run, {len(recs)} trials so far")
  if not summaries:
    raise store.StoreError("none of the runs has finished trials")
  sets = list(keysets.values())
  if any(s != sets[0] for s in sets[1:]):
    notes.append(
      "- the runs cover different trial sets: their pooled rates are not over the same trials"
    )
  out = [
    "## Ablation (seed Table III layout)",
    "",
    metrics.table_iii_markdown(summaries).rstrip(),
    "",
    "## Per family (seed Table II layout, Wilson 95% intervals)",
    "",
    metrics.table_ii_markdown(summaries, with_ci=True).rstrip(),
    "",
  ]
  if notes:
    out += ["Notes:", *notes, ""]
  return "\n".join(out)


def merge(dirs: list[Path], out: Path) -> dict[str, Any]:
  """Joins the parts of one run (`aquacap eval --part I/N`, one per host) into out: trials.jsonl in
  suite order, run.json, summary.json/md and the plot. The parts must share their config apart from
  `part`, and together hold every part 0..N-1 exactly once."""
  from aquacap_mjx.eval import plot as plot_lib

  runs = [load_run(Path(d)) for d in dirs]
  base = None
  parts = []
  records: dict[tuple[str, int], dict[str, Any]] = {}
  for d, (run, _recs) in zip(dirs, runs, strict=True):
    cfg = dict(run.get("config", {}))
    part = cfg.pop("part", None)
    if part is None:
      raise store.StoreError(f"{d} is not a part of a split run (no --part)")
    if base is None:
      base = cfg
    elif cfg != base:
      raise store.StoreError(f"{d} has another config than {dirs[0]}; parts of one run only")
    parts.append(tuple(part))
  n = parts[0][1]
  if sorted(parts) != [(i, n) for i in range(n)]:
    raise store.StoreError(f"parts {sorted(parts)} are not 0..{n - 1} of {n}, each once")
  for _run, recs in runs:
    for r in recs:
      k = store.trial_key(r)
      if k in records:
        raise store.StoreError(f"trial {k} is in two parts")
      records[k] = r
  assert base is not None
  tasks = list(base.get("tasks", []))
  order = [(t, i) for t in tasks for i in range(int(base["trials_per_task"][t]))]
  expected = set(order)
  extra = set(records) - expected
  if extra:
    raise store.StoreError(f"records outside the run's trials: {sorted(extra)[:5]}")
  out = Path(out)
  if (out / store.RUN_JSON).exists():
    raise store.StoreError(f"{out} already holds a run; merge into a new folder")
  out.mkdir(parents=True, exist_ok=True)
  run = {
    "schema": store.SCHEMA,
    "config": base,
    "config_hash": store.config_hash(base),
    "merged_from": [str(d) for d in dirs],
    "sessions": [s for r, _ in runs for s in r.get("sessions", [])],
    "complete": all(k in records for k in order),
  }
  present = [k for k in order if k in records]
  store.write_atomic(
    out / store.TRIALS_JSONL, "".join(store.canonical_json(records[k]) + "\n" for k in present)
  )
  store.write_atomic(out / store.RUN_JSON, json.dumps(run, indent=2, sort_keys=True) + "\n")
  recs = [records[k] for k in present]
  scenes = {r["task"]: r.get("scene", "-") for r in recs}
  s = summary_lib.write(out, recs, run, order, scenes)
  plot_lib.write_plot(s, out / plot_lib.PLOT_PNG)
  return s


def register(sub) -> None:
  p = sub.add_parser("compare", help="ablation table (seed Table III) across evaluation runs")
  p.add_argument("dirs", nargs="+", type=Path, help="results folders of `aquacap eval`")
  p.add_argument("--out", type=Path, help="also write the Markdown here")
  p.add_argument(
    "--merge", type=Path, metavar="DIR", help="join the parts (eval --part I/N) into DIR first"
  )


def run(args: argparse.Namespace) -> int:
  try:
    if args.merge is not None:
      s = merge(args.dirs, args.merge)
      print(
        f"aquacap compare: merged {len(args.dirs)} parts into {args.merge} "
        f"({s['finished_trials']}/{s['expected_trials']} trials)",
        file=sys.stderr,
      )
      args.dirs = [args.merge]
    text = compare(args.dirs)
  except (store.StoreError, ValueError) as e:
    print(f"aquacap compare: {e}", file=sys.stderr)
    return 2
  sys.stdout.write(text)
  if args.out:
    store.write_atomic(Path(args.out), text)
  return 0
