"""The run's plot: success rate per task with Wilson 95% intervals (PNG, matplotlib Agg).

Owns the figure only; the numbers come from a summarize_run object (summary.py / tasks/metrics.py).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

PLOT_PNG = "sr_per_task.png"
_FAMILY_COLOURS = {
  "navigation": "#1f77b4",
  "grasping": "#ff7f0e",
  "transporting": "#2ca02c",
  "tracking": "#d62728",
}


def plot_sr_per_task(s: Mapping[str, Any], path: Path | str) -> Path | None:
  """Horizontal bars of SR (%) per task, Wilson 95% interval whiskers, n on each bar, bars coloured
  by family. Returns the path, or None when there are no finished trials."""
  summ = s.get("summary")
  if not summ or not summ["tasks"]:
    return None
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from matplotlib.patches import Patch

  tasks = list(summ["tasks"].items())
  names = [t for t, _ in tasks]
  sr = [100.0 * b["sr"] for _, b in tasks]
  lo = [100.0 * (b["sr"] - b["sr_ci"][0]) for _, b in tasks]
  hi = [100.0 * (b["sr_ci"][1] - b["sr"]) for _, b in tasks]
  colours = [_FAMILY_COLOURS.get(b["family"], "grey") for _, b in tasks]
  fig, ax = plt.subplots(figsize=(8.0, 0.38 * len(names) + 1.6), dpi=120)
  y = list(range(len(names)))
  ax.barh(y, sr, xerr=[lo, hi], color=colours, ecolor="black", capsize=3, alpha=0.85)
  for yi, (_, b) in zip(y, tasks, strict=True):
    ax.text(101.0, yi, f"{b['successes']}/{b['trials']}", va="center", fontsize=8)
  ax.set_yticks(y, names, fontsize=8)
  ax.invert_yaxis()
  ax.set_xlim(0, 112)
  ax.set_xlabel("success rate (%), Wilson 95% interval")
  ov = summ["overall"]
  ax.set_title(
    f"{s.get('method')} / {s.get('backend')} / {s.get('suite')}: overall "
    f"{100 * ov['sr']:.1f}% ({ov['successes']}/{ov['trials']})",
    fontsize=10,
  )
  fams = sorted({b["family"] for _, b in tasks})
  ax.legend(
    handles=[Patch(color=_FAMILY_COLOURS.get(f, "grey"), label=f) for f in fams],
    loc="lower right",
    fontsize=8,
  )
  ax.grid(axis="x", alpha=0.3)
  path = Path(path)
  tmp = path.with_name(f".{path.name}.tmp.png")
  try:
    fig.tight_layout()
    fig.savefig(tmp)
  finally:
    plt.close(fig)
  tmp.replace(path)
  return path


def write_plot(s: Mapping[str, Any], path: Path | str) -> Path | None:
  """plot_sr_per_task for the commands (`eval`, `compare --merge`): the plot is drawn after the
  trials and the summary are on disk, so a fault in it (matplotlib refusing the data, a full disk)
  is reported on stderr and the command goes on to print its summary; returns None then."""
  try:
    return plot_sr_per_task(s, path)
  except Exception as e:  # noqa: BLE001 (any fault of the figure: the data is already on disk)
    print(f"warning: {path}: plot not written ({type(e).__name__}: {e})", file=sys.stderr)
    return None
