"""Evaluation metrics over finished trials and the seed paper's result tables (host side, no JAX).

Owns: Wilson score intervals, SR, SSR, SPL, MTD and ASD (seed Section IV-A), the per-family and
per-task summary in the layout of the seed's Table II, and Markdown renderings of Tables II and III.
It works on finished trial records only; it never touches JAX state or the simulator. The per-tick
graders in `tasks/grading.py` produce the numbers that go into a record.

A trial record is a dict with at least:
  family: "navigation" | "grasping" | "transporting" | "tracking" (the seed's Table I groups;
    inspect and scan tasks are navigation).
  success: bool, the task's success criterion was met within its time limit.
  duration_s: float | None, time from task publication to success (s); required when success.
  stage_success: bool | None, transporting only: the grasp stage succeeded.
  spl: float | None, the trial's SPL term S_i l_i / max(p_i, l_i) in [0, 1]; None where the shortest
    path is undefined (inspection and scan trials), which then sit out of SPL.
  mtd: float | None, tracking only: the trial's mean target distance (m).
  task: str, optional; per-task rows are built from it.

Convention note (SPL, MTD): Anderson et al. (2018) average SPL over all N episodes, so SPL <= SR.
The seed's Table II prints SPL 0.953 for U0 at SR 82.50% and 0.882 for OpenVLA-ft at SR 31.88%, and
"-" for SPL and MTD where a method has no success: its SPL and MTD are means over successful trials
only. The summary therefore carries both (`spl` / `spl_successful`, `mtd` / `mtd_successful`) and
the Table II renderer takes `convention="anderson"` (default) or `"seed"`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from decimal import ROUND_HALF_UP, Decimal
from fractions import Fraction
from typing import Any

FAMILIES = ("navigation", "grasping", "transporting", "tracking")
Record = Mapping[str, Any]


# --- intervals and per-record helpers -------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
  """Wilson score interval for a binomial proportion, as fractions in [0, 1].

  centre = (p + z^2/2n) / (1 + z^2/n), half-width = z / (1 + z^2/n) sqrt(p(1-p)/n + z^2/4n^2) with
  p = successes / n (Wilson 1927). z = 1.96 gives the seed's 95% intervals (26/40 -> 49.51-77.87%).
  """
  if isinstance(successes, bool) or isinstance(n, bool):
    raise TypeError("successes and n must be integer counts, not bools")
  if int(n) != n or int(successes) != successes:
    raise ValueError(f"successes and n must be integers, got {successes!r}, {n!r}")
  n, successes = int(n), int(successes)
  if n <= 0:
    raise ValueError(f"n must be positive, got {n}")
  if not 0 <= successes <= n:
    raise ValueError(f"successes must be in [0, n] = [0, {n}], got {successes}")
  if not z > 0:
    raise ValueError(f"z must be positive, got {z}")
  p = successes / n
  z2 = z * z
  denom = 1.0 + z2 / n
  centre = (p + z2 / (2 * n)) / denom
  half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n))
  # The interval always holds p, and at p = 0 or 1 its bound is 0 or 1 exactly; rounding can leave a
  # bound an ulp on the wrong side of either (6/6 gave an upper bound 1.1e-16 below 1, and the plot's
  # whiskers, sr - lo and hi - sr, went negative), so clamp to [0, p] and [p, 1].
  return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


def spl_term(success: bool, shortest_m: float, taken_m: float) -> float:
  """One trial's SPL term S l / max(p, l) (Anderson et al. 2018).

  shortest_m: l, the shortest path length (m). taken_m: p, the path the agent took (m). A success
  that needed no motion (l = p = 0) scores 1.
  """
  if shortest_m < 0 or taken_m < 0:
    raise ValueError(f"path lengths must be >= 0, got l={shortest_m}, p={taken_m}")
  if not success:
    return 0.0
  longest = max(taken_m, shortest_m)
  return 1.0 if longest == 0.0 else shortest_m / longest


def _check_record(r: Record) -> None:
  fam = r.get("family")
  if fam not in FAMILIES:
    raise ValueError(f"record family must be one of {FAMILIES}, got {fam!r}")
  if "success" not in r:
    raise ValueError("record has no 'success'")
  ok = bool(r["success"])
  if ok and r.get("duration_s") is None:
    raise ValueError(f"successful {fam} record has no duration_s: {dict(r)}")
  s = r.get("spl")
  if s is not None:
    if not 0.0 <= s <= 1.0:
      raise ValueError(f"spl must be in [0, 1], got {s}")
    if not ok and s != 0.0:
      raise ValueError(f"a failed trial's SPL term is 0 (S_i = 0), got {s}")
  if fam == "transporting":
    if r.get("stage_success") is None:
      raise ValueError("transporting record needs stage_success")
    # The grasp stage is part of the transport criterion, so success without it is a grader bug.
    if ok and not bool(r["stage_success"]):
      raise ValueError("transporting record succeeded without its grasp stage")
  m = r.get("mtd")
  if m is not None and not m >= 0.0:
    raise ValueError(f"mtd must be >= 0, got {m}")


def _checked(records: Iterable[Record]) -> list[Record]:
  out = list(records)
  for r in out:
    _check_record(r)
  return out


# --- metrics --------------------------------------------------------------------------------------


def success_rate(records: Iterable[Record]) -> float:
  """SR: fraction of trials whose success criterion held; failures and timeouts count as failed."""
  rs = _checked(records)
  if not rs:
    raise ValueError("success rate of no trials")
  return sum(bool(r["success"]) for r in rs) / len(rs)


def stage_success_rate(records: Iterable[Record]) -> float:
  """SSR: fraction of transporting trials whose grasp stage succeeded (seed Section IV-A)."""
  rs = _checked(records)
  if not rs:
    raise ValueError("stage success rate of no trials")
  if any(r["family"] != "transporting" for r in rs):
    raise ValueError("SSR is defined over transporting trials only")
  return sum(bool(r["stage_success"]) for r in rs) / len(rs)


def spl(records: Iterable[Record], *, successful_only: bool = False) -> float | None:
  """SPL = (1/N) sum_i S_i l_i / max(p_i, l_i) over the trials that carry an `spl` term.

  successful_only: average over successful trials instead (the seed's Table II convention, see the
  module docstring). None when no trial qualifies.
  """
  rs = [r for r in _checked(records) if r.get("spl") is not None]
  if successful_only:
    rs = [r for r in rs if bool(r["success"])]
  return sum(float(r["spl"]) for r in rs) / len(rs) if rs else None


def mean_target_distance(
  records: Iterable[Record], *, successful_only: bool = False
) -> float | None:
  """MTD: mean over tracking trials of each trial's mean target distance (m); None without trials.

  successful_only: over successful trials only (what the seed's "-" entries imply).
  """
  rs = [r for r in _checked(records) if r.get("mtd") is not None]
  if successful_only:
    rs = [r for r in rs if bool(r["success"])]
  return sum(float(r["mtd"]) for r in rs) / len(rs) if rs else None


def average_success_duration(records: Iterable[Record]) -> float | None:
  """ASD: mean time from task publication to success over successful trials (s); None if none."""
  ds = [float(r["duration_s"]) for r in _checked(records) if bool(r["success"])]
  return sum(ds) / len(ds) if ds else None


# --- summary --------------------------------------------------------------------------------------


def _rate_block(rs: Sequence[Record], z: float) -> dict[str, Any]:
  n = len(rs)
  k = sum(bool(r["success"]) for r in rs)
  return {
    "successes": k,
    "trials": n,
    "sr": k / n if n else None,
    "sr_ci": wilson_interval(k, n, z) if n else None,
    "asd": average_success_duration(rs),
  }


def _family_block(family: str, rs: Sequence[Record], z: float) -> dict[str, Any]:
  out = _rate_block(rs, z)
  if family == "navigation":
    out["spl"] = spl(rs)
    out["spl_successful"] = spl(rs, successful_only=True)
  elif family == "transporting":
    n = len(rs)
    k = sum(bool(r["stage_success"]) for r in rs)
    out["stage_successes"] = k
    out["ssr"] = k / n if n else None
    out["ssr_ci"] = wilson_interval(k, n, z) if n else None
  elif family == "tracking":
    out["mtd"] = mean_target_distance(rs)
    out["mtd_successful"] = mean_target_distance(rs, successful_only=True)
  return out


def summarize(records: Iterable[Record], z: float = 1.96) -> dict[str, Any]:
  """Aggregate one method's trials in the layout of the seed's Table II.

  Returns {"families": {family: block}, "overall": block, "tasks": {task: block}}. Every block has
  successes, trials, sr, sr_ci (Wilson interval at z, fractions) and asd; navigation adds spl and
  spl_successful, transporting adds stage_successes, ssr and ssr_ci, tracking adds mtd and
  mtd_successful. Task blocks also carry their family. A family without trials has sr = None.
  """
  rs = _checked(records)
  families = {f: _family_block(f, [r for r in rs if r["family"] == f], z) for f in FAMILIES}
  tasks: dict[str, dict[str, Any]] = {}
  for name in dict.fromkeys(r["task"] for r in rs if r.get("task") is not None):
    trs = [r for r in rs if r.get("task") == name]
    fams = {r["family"] for r in trs}
    if len(fams) != 1:
      raise ValueError(f"task {name!r} appears under several families: {sorted(fams)}")
    fam = fams.pop()
    tasks[name] = {"family": fam, **_family_block(fam, trs, z)}
  return {"families": families, "overall": _rate_block(rs, z), "tasks": tasks}


# --- tables ---------------------------------------------------------------------------------------

_DASH = "-"


def _fixed(x: float | Fraction, digits: int) -> str:
  """Round half up to `digits` decimals, as printed tables do (format() rounds the binary value)."""
  if isinstance(x, Fraction):
    d = Decimal(x.numerator) / Decimal(x.denominator)
  else:
    d = Decimal(repr(float(x)))
  return str(d.quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_UP))


def _pct(k: int, n: int) -> str:
  # From the counts, so 139/160 = 86.875 prints 86.88 independent of float rounding.
  return _fixed(Fraction(100 * k, n), 2)


def _ci_pct(ci: tuple[float, float]) -> str:
  return f"{_fixed(100 * ci[0], 2)}-{_fixed(100 * ci[1], 2)}"


def _sr_cell(block: Mapping[str, Any], with_ci: bool, count_key: str = "successes") -> str:
  n = block["trials"]
  if not n:
    return _DASH
  cell = f"{_pct(block[count_key], n)}%"
  if with_ci:
    ci = block["ssr_ci" if count_key == "stage_successes" else "sr_ci"]
    cell += f" [{_ci_pct(ci)}]"
  return cell


def _num_cell(x: float | None, digits: int, unit: str = "") -> str:
  return _DASH if x is None else f"{_fixed(x, digits)}{unit}"


def table_ii_markdown(
  summary_by_method: Mapping[str, Mapping[str, Any]],
  *,
  convention: str = "anderson",
  with_ci: bool = False,
) -> str:
  """Markdown table in the layout of the seed's Table II, one row per method (input: `summarize`).

  convention: "anderson" prints SPL over all navigation trials that have an SPL term and MTD over
  all tracking trials; "seed" prints both over successful trials, as the seed's table does. with_ci
  appends the Wilson interval (%) to every SR and SSR cell. Missing values print "-".
  """
  if convention not in ("anderson", "seed"):
    raise ValueError(f"convention must be 'anderson' or 'seed', got {convention!r}")
  spl_key, mtd_key = (
    ("spl", "mtd") if convention == "anderson" else ("spl_successful", "mtd_successful")
  )
  header = (
    "| Method | Navigation SR | Navigation SPL | Grasping SR | Grasping ASD | Transporting SR "
    "| Transporting SSR | Tracking SR | Tracking MTD | Overall SR (succ./trials) |"
  )
  lines = [header, "|" + "---|" * 10]
  for method, s in summary_by_method.items():
    fam, ov = s["families"], s["overall"]
    nav, gr, tr, tk = (fam[f] for f in FAMILIES)
    overall = _sr_cell(ov, with_ci)
    if ov["trials"]:
      overall += f" ({ov['successes']}/{ov['trials']})"
    cells = [
      method,
      _sr_cell(nav, with_ci),
      _num_cell(nav[spl_key], 3),
      _sr_cell(gr, with_ci),
      _num_cell(gr["asd"], 2, " s"),
      _sr_cell(tr, with_ci),
      _sr_cell(tr, with_ci, "stage_successes"),
      _sr_cell(tk, with_ci),
      _num_cell(tk[mtd_key], 2, " m"),
      overall,
    ]
    lines.append("| " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def table_iii_markdown(summary_by_config: Mapping[str, Mapping[str, Any]]) -> str:
  """Markdown ablation table in the layout of the seed's Table III, from each config's `summarize`.

  Columns: Configuration, Success/n, SR (%), 95% CI (%) (Wilson, at the summary's z), ASD (s); all
  over the configuration's pooled trials ("overall").
  """
  lines = ["| Configuration | Success/n | SR (%) | 95% CI (%) | ASD (s) |", "|---|---|---|---|---|"]
  for name, s in summary_by_config.items():
    ov = s["overall"]
    k, n = ov["successes"], ov["trials"]
    if not n:
      raise ValueError(f"configuration {name!r} has no trials")
    cells = [name, f"{k}/{n}", _pct(k, n), _ci_pct(ov["sr_ci"]), _num_cell(ov["asd"], 2)]
    lines.append("| " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"
