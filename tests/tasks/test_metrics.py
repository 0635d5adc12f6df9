"""Metrics and tables against the seed paper's own numbers (Tables II and III) and hand values."""

from __future__ import annotations

import subprocess
import sys

import pytest

from aquacap_mjx.tasks import metrics as mt

# Float sums of a few hundred values: errors ~1e-13, far below the 2-3 printed decimals.
EXACT = 1e-12


# --- Wilson intervals -----------------------------------------------------------------------------


@pytest.mark.parametrize(
  "k, lo, hi",
  [  # Seed Table III, 95% CI (%) column, n = 40.
    (26, 49.51, 77.87),
    (20, 35.20, 64.80),
    (21, 37.50, 67.06),
    (7, 8.75, 31.95),
  ],
)
def test_wilson_matches_seed_table_iii(k, lo, hi):
  a, b = mt.wilson_interval(k, 40)
  # The seed prints two decimals of a percentage: agree to half a unit in the last place.
  assert 100 * a == pytest.approx(lo, abs=0.005)
  assert 100 * b == pytest.approx(hi, abs=0.005)


def test_wilson_against_scipy():
  stats = pytest.importorskip("scipy.stats")
  z = float(stats.norm.ppf(0.975))  # SciPy's Wilson uses the exact quantile, not 1.96
  for n in (1, 2, 7, 40, 160, 700):
    for k in sorted({0, 1, n // 3, n // 2, n - 1, n}):
      ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
      a, b = mt.wilson_interval(k, n, z)
      assert a == pytest.approx(ci.low, abs=EXACT)
      assert b == pytest.approx(ci.high, abs=EXACT)


def test_wilson_edges_and_errors():
  assert mt.wilson_interval(0, 10)[0] == 0.0
  assert mt.wilson_interval(10, 10)[1] == 1.0
  # The interval holds p = k / n, and its bound at p = 0 or 1 is exact, for every n (rounding once
  # left 6/6's upper bound at 1 - 1.1e-16, and the plot's whiskers negative).
  for n in range(1, 201):
    for k in range(n + 1):
      a, b = mt.wilson_interval(k, n)
      assert 0.0 <= a <= k / n <= b <= 1.0, (k, n, a, b)
    assert mt.wilson_interval(0, n)[0] == 0.0 and mt.wilson_interval(n, n)[1] == 1.0
  for k, n in [(0, 0), (1, -1), (-1, 10), (11, 10), (2.5, 10)]:
    with pytest.raises(ValueError):
      mt.wilson_interval(k, n)
  with pytest.raises(TypeError):
    mt.wilson_interval(True, 10)


# --- hand-computed metrics ------------------------------------------------------------------------


def _rec(family, success, **kw):
  r = {
    "family": family,
    "success": success,
    "duration_s": kw.pop("duration_s", 10.0 if success else None),
  }
  r.update({"stage_success": None, "spl": None, "mtd": None})
  r.update(kw)
  return r


def test_spl_hand_values():
  assert mt.spl_term(True, 10.0, 10.0) == 1.0
  assert mt.spl_term(True, 10.0, 25.0) == 0.4
  assert mt.spl_term(False, 10.0, 10.0) == 0.0
  assert mt.spl_term(True, 0.0, 0.0) == 1.0
  recs = [
    _rec("navigation", True, spl=mt.spl_term(True, 10.0, 10.0)),
    _rec("navigation", True, spl=mt.spl_term(True, 10.0, 25.0)),
    _rec("navigation", False, spl=0.0),
    _rec("navigation", True, spl=None),  # an inspection trial: no shortest path, sits out of SPL
  ]
  # Anderson: (1 + 0.4 + 0) / 3; over successes: (1 + 0.4) / 2.
  assert mt.spl(recs) == pytest.approx(1.4 / 3, abs=EXACT)
  assert mt.spl(recs, successful_only=True) == pytest.approx(0.7, abs=EXACT)
  assert mt.success_rate(recs) == 0.75
  assert mt.spl([_rec("navigation", True)]) is None


def test_mtd_asd_ssr_hand_values():
  trk = [
    _rec("tracking", True, mtd=3.0),
    _rec("tracking", False, mtd=5.0),
    _rec("tracking", True, mtd=4.6),
  ]
  assert mt.mean_target_distance(trk) == pytest.approx(12.6 / 3, abs=EXACT)
  assert mt.mean_target_distance(trk, successful_only=True) == pytest.approx(3.8, abs=EXACT)
  g = [
    _rec("grasping", True, duration_s=100.0),
    _rec("grasping", False, duration_s=600.0),
    _rec("grasping", True, duration_s=300.0),
  ]
  assert mt.average_success_duration(g) == 200.0  # the failure's 600 s does not count
  assert mt.average_success_duration([_rec("grasping", False)]) is None
  tr = [
    _rec("transporting", True, stage_success=True),
    _rec("transporting", False, stage_success=True),
    _rec("transporting", False, stage_success=False),
    _rec("transporting", False, stage_success=False),
  ]
  assert mt.stage_success_rate(tr) == 0.5
  with pytest.raises(ValueError):
    mt.stage_success_rate(g)


def test_record_validation():
  bad = [
    {"family": "swimming", "success": False},
    _rec("transporting", True, stage_success=False),  # success without its grasp stage
    _rec("transporting", False),  # stage_success missing
    _rec("navigation", False, spl=0.5),  # S_i = 0 means a zero term
    _rec("navigation", True, spl=1.5),
    {"family": "grasping", "success": True, "duration_s": None},
  ]
  for r in bad:
    with pytest.raises(ValueError):
      mt.summarize([r])
  with pytest.raises(ValueError):
    mt.success_rate([])


# --- the seed's Table II --------------------------------------------------------------------------

NAV_TASKS = [
  ("Goto charge station", 40),
  ("Goto water tower", 40),
  ("Inspect pipe (Pool)", 20),
  ("Inspect pipe (Sea)", 20),
  ("Scan ship (Ancient)", 20),
  ("Scan ship (Modern)", 20),
]
GRASP_TASKS = [
  (f"Pick {o} ({s})", 40)
  for o in ("red", "blue", "pipe0", "pipe1", "redX", "blueX")
  for s in ("Shallow", "Factory")
]
TRANSPORT_TASKS = [("Transfer red (Shallow)", 40)]
TRACK_TASKS = [("Follow boat", 20)]


def _spread(k, n):
  """n booleans with k True spread evenly (Bresenham), so every task gets its share."""
  return [(i + 1) * k // n > i * k // n for i in range(n)]


def _around(mean, count, delta):
  """count values with the given mean: pairs mean +- delta, and the mean itself if count is odd."""
  vals = [mean + delta * (1 if i % 2 == 0 else -1) for i in range(count - count % 2)]
  return vals + [mean] * (count % 2)


def _interleave(tasks):
  # Round-robin over tasks so the success spread touches each of them.
  queues = [[name] * n for name, n in tasks]
  out = []
  while any(queues):
    for q in queues:
      if q:
        out.append(q.pop())
  return out


def _method(nav_k, spl_succ, grasp_k, asd, trans_k, stage_k, track_k, mtd_succ):
  """Records for one method whose aggregates are one row of the seed's Table II.

  SPL and MTD of successes are given (the seed's convention, see metrics' docstring); failed nav
  trials carry SPL 0, failed tracking trials an MTD of 9 m.
  """
  recs = []
  nav = _interleave(NAV_TASKS)
  ok = _spread(nav_k, len(nav))
  spls = iter(_around(spl_succ, nav_k, 0.02) if spl_succ is not None else [])
  for task, s in zip(nav, ok, strict=True):
    recs.append(_rec("navigation", s, task=task, spl=next(spls) if s else 0.0))
  grasp = _interleave(GRASP_TASKS)
  durs = iter(_around(asd, grasp_k, 100.0) if asd is not None else [])
  for task, s in zip(grasp, _spread(grasp_k, len(grasp)), strict=True):
    recs.append(_rec("grasping", s, task=task, duration_s=next(durs) if s else None))
  # Stage successes first, the transport successes a subset of them.
  for i, task in enumerate(_interleave(TRANSPORT_TASKS)):
    recs.append(_rec("transporting", i < trans_k, task=task, stage_success=i < stage_k))
  mtds = iter(_around(mtd_succ, track_k, 0.5) if mtd_succ is not None else [])
  for task, s in zip(_interleave(TRACK_TASKS), _spread(track_k, 20), strict=True):
    recs.append(_rec("tracking", s, task=task, mtd=next(mtds) if s else 9.0))
  return recs


# Seed Table II, one tuple per method: nav successes of 160 and SPL, grasp of 480 and ASD (s),
# transport of 40 and stage successes of 40, tracking of 20 and MTD (m).
SEED_TABLE_II = {
  "AquaCap": (139, 0.861, 294, 288.20, 25, 28, 7, 3.85),
  "U0": (132, 0.953, 174, 133.78, 13, 21, 11, 4.34),
  "OpenVLA-ft": (51, 0.882, 0, None, 0, 0, 0, None),
  "CaP-Agent0": (0, None, 0, None, 0, 0, 0, None),
}
SEED_TABLE_II_ROWS = [  # as printed in the seed (LaTeX "$-$" as "-")
  "| AquaCap | 86.88% | 0.861 | 61.25% | 288.20 s | 62.50% | 70.00% | 35.00% | 3.85 m "
  "| 66.43% (465/700) |",
  "| U0 | 82.50% | 0.953 | 36.25% | 133.78 s | 32.50% | 52.50% | 55.00% | 4.34 m "
  "| 47.14% (330/700) |",
  "| OpenVLA-ft | 31.88% | 0.882 | 0.00% | - | 0.00% | 0.00% | 0.00% | - | 7.29% (51/700) |",
  "| CaP-Agent0 | 0.00% | - | 0.00% | - | 0.00% | 0.00% | 0.00% | - | 0.00% (0/700) |",
]


@pytest.fixture(scope="module")
def seed_summaries():
  return {m: mt.summarize(_method(*v)) for m, v in SEED_TABLE_II.items()}


def test_summary_aggregates_aquacap(seed_summaries):
  s = seed_summaries["AquaCap"]
  f = s["families"]
  assert (f["navigation"]["successes"], f["navigation"]["trials"]) == (139, 160)
  assert (f["grasping"]["successes"], f["grasping"]["trials"]) == (294, 480)
  assert (f["transporting"]["successes"], f["transporting"]["stage_successes"]) == (25, 28)
  assert (f["tracking"]["successes"], f["tracking"]["trials"]) == (7, 20)
  assert (s["overall"]["successes"], s["overall"]["trials"]) == (465, 700)
  assert s["overall"]["sr"] == pytest.approx(465 / 700, abs=EXACT)
  assert f["transporting"]["ssr"] == 0.7
  assert f["grasping"]["asd"] == pytest.approx(288.20, abs=1e-9)
  assert f["navigation"]["spl_successful"] == pytest.approx(0.861, abs=1e-9)
  assert f["tracking"]["mtd_successful"] == pytest.approx(3.85, abs=1e-9)
  assert s["overall"]["sr_ci"] == mt.wilson_interval(465, 700)
  assert f["transporting"]["ssr_ci"] == mt.wilson_interval(28, 40)
  # Per-task rows partition the families (20 tasks, 700 trials, as Table I).
  assert len(s["tasks"]) == 20
  assert sum(t["trials"] for t in s["tasks"].values()) == 700
  for fam in mt.FAMILIES:
    rows = [t for t in s["tasks"].values() if t["family"] == fam]
    assert sum(t["successes"] for t in rows) == f[fam]["successes"]
  assert s["tasks"]["Goto charge station"]["trials"] == 40
  assert s["tasks"]["Follow boat"]["sr_ci"] == mt.wilson_interval(
    s["tasks"]["Follow boat"]["successes"], 20
  )


def test_table_ii_reproduces_seed_rows(seed_summaries):
  md = mt.table_ii_markdown(seed_summaries, convention="seed")
  lines = md.strip().splitlines()
  assert lines[2:] == SEED_TABLE_II_ROWS


def test_seed_spl_is_conditional_on_success(seed_summaries):
  # Anderson's SPL averages S_i l_i / max(p_i, l_i) over all trials, so it cannot exceed SR; the
  # seed's U0 (0.953 at SR 82.50%) and OpenVLA-ft (0.882 at 31.88%) are means over successes.
  for s in seed_summaries.values():
    nav = s["families"]["navigation"]
    if nav["spl"] is not None:
      assert nav["spl"] <= nav["sr"] + EXACT
  aq = seed_summaries["AquaCap"]["families"]["navigation"]
  assert aq["spl"] == pytest.approx(0.861 * 139 / 160, abs=1e-9)
  row = mt.table_ii_markdown({"AquaCap": seed_summaries["AquaCap"]}).strip().splitlines()[2]
  assert "| 0.748 |" in row  # 0.861 * 139/160 = 0.7480
  # MTD over all trials includes the failed follows (9 m here): (7 * 3.85 + 13 * 9) / 20 = 7.20.
  assert "| 7.20 m |" in row


def test_table_ii_with_ci(seed_summaries):
  row = (
    mt.table_ii_markdown({"AquaCap": seed_summaries["AquaCap"]}, with_ci=True)
    .strip()
    .splitlines()[2]
  )
  lo, hi = (100 * x for x in mt.wilson_interval(465, 700))
  assert f"66.43% [{lo:.2f}-{hi:.2f}] (465/700)" in row
  lo, hi = (100 * x for x in mt.wilson_interval(28, 40))
  assert f"70.00% [{lo:.2f}-{hi:.2f}]" in row
  with pytest.raises(ValueError):
    mt.table_ii_markdown(seed_summaries, convention="habitat")


def test_percentages_round_half_up():
  # 139/160 = 86.875% and 51/160 = 31.875% sit exactly on a tie; the seed prints 86.88 and 31.88.
  assert mt._pct(139, 160) == "86.88"
  assert mt._pct(51, 160) == "31.88"
  assert mt._pct(1, 8) == "12.50"
  # The float 2.675 is stored as 2.67499999...; format() prints 2.67, a printed table 2.68.
  assert f"{2.675:.2f}" == "2.67"
  assert mt._fixed(2.675, 2) == "2.68"


# --- the seed's Table III -------------------------------------------------------------------------

ABLATION_TASKS = [
  ("Pick red (Shallow)", 10),
  ("Pick blueX (Factory)", 10),
  ("Pick pipe0 (Shallow)", 10),
  ("Pick pipe1 (Factory)", 10),
]
SEED_TABLE_III = {
  "Full": (26, 300.80),
  "Single Agent": (20, 307.64),
  "w/o Memory": (21, 340.89),
  "VLM-based Perception": (7, 345.69),
}
SEED_TABLE_III_ROWS = [
  "| Full | 26/40 | 65.00 | 49.51-77.87 | 300.80 |",
  "| Single Agent | 20/40 | 50.00 | 35.20-64.80 | 307.64 |",
  "| w/o Memory | 21/40 | 52.50 | 37.50-67.06 | 340.89 |",
  "| VLM-based Perception | 7/40 | 17.50 | 8.75-31.95 | 345.69 |",
]


def _ablation(k, asd):
  tasks = _interleave(ABLATION_TASKS)
  if k <= 20:  # the seed's VLM-based variant fails both pipe tasks: put its successes first
    tasks = sorted(tasks, key=lambda t: "pipe" in t)
  oks = [i < k for i in range(40)] if k <= 20 else _spread(k, 40)
  durs = iter(_around(asd, k, 40.0))
  return [
    _rec("grasping", s, task=t, duration_s=next(durs) if s else None)
    for t, s in zip(tasks, oks, strict=True)
  ]


def test_table_iii_reproduces_seed_rows():
  sums = {name: mt.summarize(_ablation(k, asd)) for name, (k, asd) in SEED_TABLE_III.items()}
  lines = mt.table_iii_markdown(sums).strip().splitlines()
  assert lines[0] == "| Configuration | Success/n | SR (%) | 95% CI (%) | ASD (s) |"
  assert lines[2:] == SEED_TABLE_III_ROWS
  vlm = sums["VLM-based Perception"]["tasks"]
  assert vlm["Pick pipe0 (Shallow)"]["successes"] == vlm["Pick pipe1 (Factory)"]["successes"] == 0


def test_tasks_package_imports_without_a_scene():
  code = (
    "import sys, aquacap_mjx.tasks; "
    "bad = [m for m in sys.modules if m.startswith('aquacap_mjx.sim')]; "
    "assert not bad, bad"
  )
  subprocess.run([sys.executable, "-c", code], check=True)
