#!/usr/bin/env python3
"""The batched stepper's call latency: what one `tick()` of a trial batch costs, per scene family.

bench_eval.py times whole evaluations, where the physics share is the stepper's; this isolates it.
For each scene family and batch size it builds the real TrialBatch (the family's paper tasks, trial
0, 1, ... in turn), loads every env, gives each one a command that keeps it live (a WAIT that no
tick ends), and times `backend.tick()` calls: the jitted multi-tick of the batch plus the host
refresh that follows it, as in an evaluation. Nothing else runs. XLA flags are read at start-up,
so compare flag settings by running this once per setting (the JSON records XLA_FLAGS).

Figures: compile+first call s, median s per call, physics steps per call, ms per physics step
(of the whole batch), env-sim-s per wall-s, and the envs that faulted.

  python scripts/bench_stepper.py --families shallow,pool --batches 48,96 --tpc 8 --calls 10
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aquacap_mjx import jaxcfg  # noqa: E402

jaxcfg.setup()

import numpy as np  # noqa: E402

from aquacap_mjx.eval import trial  # noqa: E402
from aquacap_mjx.robot import stepper as st  # noqa: E402
from aquacap_mjx.tasks import suite  # noqa: E402


def family_trials(family: str, n: int) -> list[tuple[str, int]]:
  """n (task id, trial index) pairs of the paper tasks in scene family `family`, round robin."""
  tasks = [t for t in suite.suite("paper") if t.scene == family]
  if not tasks:
    known = sorted({t.scene for t in suite.suite("paper")})
    raise SystemExit(f"no paper task in scene family {family!r}; known: {known}")
  pairs = [(t.id, i) for i in range(max(t.trials for t in tasks)) for t in tasks if i < t.trials]
  if n > len(pairs):
    raise SystemExit(f"scene family {family!r} has {len(pairs)} paper trials, fewer than {n}")
  return pairs[:n]


def bench_one(family: str, batch: int, tpc: int, calls: int) -> dict:
  t0 = time.perf_counter()
  tb = trial.TrialBatch(family_trials(family, batch), batch_size=batch, ticks_per_call=tpc)
  b = tb.backend
  for env, (task, i) in enumerate(tb.trials):
    tb._load(env, tb._prepared[(task.id, i)])
    b.post(env, {}, st.WAIT, timeout_s=1e6)
  setup_s = time.perf_counter() - t0
  t0 = time.perf_counter()
  b.tick()  # compiles the multi-tick (or takes it from the persistent cache)
  first_s = time.perf_counter() - t0
  sim0 = np.array([b.sim_time(e) for e in range(batch)])
  times = []
  for _ in range(calls):
    t0 = time.perf_counter()
    b.tick()
    times.append(time.perf_counter() - t0)
  sim1 = np.array([b.sim_time(e) for e in range(batch)])
  faulted = sum(b.closed(e) == "fault" for e in range(batch))
  per_call = statistics.median(times)
  phys = tpc * round(b.tick_s / tb.world.mj_model.opt.timestep)
  return {
    "family": family,
    "batch": batch,
    "ticks_per_call": tpc,
    "calls": calls,
    "nv": int(tb.world.mj_model.nv),
    "setup_s": setup_s,
    "first_call_s": first_s,
    "s_per_call": per_call,
    "s_per_call_all": times,
    "physics_steps_per_call": phys,
    "ms_per_physics_step": 1e3 * per_call / phys,
    "env_sim_s_per_wall_s": float((sim1 - sim0).sum() / sum(times)),
    "faulted_envs": int(faulted),
  }


def main() -> int:
  p = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  p.add_argument("--families", default="shallow")
  p.add_argument("--batches", default="48,96")
  p.add_argument("--tpc", type=int, default=8, help="ticks per stepper call (K)")
  p.add_argument("--calls", type=int, default=10)
  p.add_argument("--label", default="", help="a name for this setting, kept in the JSON")
  p.add_argument("--out", default=None, help="JSON file (appended to if it exists)")
  a = p.parse_args()
  if a.tpc < 1 or a.calls < 1:
    p.error("--tpc and --calls must be at least 1")
  for fam in a.families.split(","):
    for bsz in (int(x) for x in a.batches.split(",")):
      r = bench_one(fam, bsz, a.tpc, a.calls)
      r.update(label=a.label, xla_flags=os.environ.get("XLA_FLAGS", ""))
      if a.out:  # after every row: a later row's failure keeps what was measured
        path = Path(a.out)
        old = json.loads(path.read_text()) if path.exists() else []
        path.write_text(json.dumps(old + [r], indent=1))
      print(
        f"{a.label:12s} {fam:14s} B={bsz:4d} K={a.tpc} first={r['first_call_s']:6.1f}s "
        f"call={r['s_per_call']:.3f}s step={r['ms_per_physics_step']:.2f}ms "
        f"env-sim-s/s={r['env_sim_s_per_wall_s']:.2f} faulted={r['faulted_envs']}",
        flush=True,
      )
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
