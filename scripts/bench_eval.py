#!/usr/bin/env python3
"""Evaluation throughput: wall time, trials/hour and where the time goes, per batch size.

Runs `aquacap eval` (the real runner, trial batches, method and backend) on a subset of the paper
suite in a worker subprocess per batch size, under a wall-clock budget, instrumented:
  physics_s          the stepper threads' ticks (jitted MJX step of every env + host refresh; one
                     stepper per scene family that runs, --jobs of them at once, summed)
  render_percep_s    the estimate source's observation()/estimate() calls (rendering, perception)
  llm_s              the LLM client's complete() calls (the heuristic backend: host code)
  primitive_wait_s   time the methods' primitives waited for their commands (physics of the whole
                     batch, as seen from each env; the batch's own settle and after-holds excluded)
  agent_host_s       method time minus primitive waits, perception and LLM calls: the agent's own
                     host code (prompting, parsing, validation, sandbox)
Physics is one thread per running family; the other figures are sums over the env worker threads
(they overlap one another and the physics), so they are given in thread-seconds beside the run's
wall time.

Figures: trials finished, wall s (compile/setup apart), trials/hour, aggregate env-sim-seconds per
wall second (sum over envs of sim time advanced / wall), and an extrapolation to the paper suite's
700 trials (clearly labelled: it assumes the measured mean sim time per trial and the aggregate rate
hold for the whole suite). A run cut by the budget reports what finished.

  python scripts/bench_eval.py --tasks pick_red_shallow,pick_blue_shallow --trials 8 \\
      --batches 16,48 --budget-s 200 --out bench_eval.json
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TIMING_JSON = "bench_timing.json"


# -- worker: one instrumented run ------------------------------------------------------------------


class StackSampler:
  """Where the threads are: every `period` s, the innermost frame of each thread (other than the
  sampler's) is tallied twice, by function ("file:function", any code) and by the innermost
  function of the project (aquacap_mjx/, so that time inside JAX, NumPy or OpenCV is charged to the
  project code that called it). Threads blocked in a wait are counted too (Future.result, Event
  .wait, queue.get); their innermost frames say so. A poor man's profiler for many threads, which
  cProfile does not cover."""

  def __init__(self, period: float = 0.02):
    self.period = period
    self.samples = 0
    self.leaf: dict[str, int] = {}
    self.project: dict[str, int] = {}
    self._stop = threading.Event()

  @staticmethod
  def _name(f) -> str:
    co = f.f_code
    parts = Path(co.co_filename).parts
    return f"{'/'.join(parts[-2:])}:{co.co_name}"

  def _sample(self) -> None:
    me = threading.get_ident()
    for tid, f in sys._current_frames().items():
      if tid == me:
        continue
      leaf = self._name(f)
      proj = None
      g = f
      while g is not None:
        if "aquacap_mjx" in g.f_code.co_filename:
          proj = self._name(g)
          break
        g = g.f_back
      self.leaf[leaf] = self.leaf.get(leaf, 0) + 1
      key = f"{proj} <- {leaf}" if proj else f"(no project frame) {leaf}"
      self.project[key] = self.project.get(key, 0) + 1
    self.samples += 1

  def run(self) -> None:
    while not self._stop.wait(self.period):
      self._sample()

  def top(self, n: int = 40) -> dict:
    def best(d):
      return [[k, v] for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:n]]

    return {
      "period_s": self.period,
      "samples": self.samples,
      "by_leaf": best(self.leaf),
      "by_project_frame": best(self.project),
    }


class Timers:
  def __init__(self):
    self.lock = threading.Lock()
    self.t = {
      "setup_s": 0.0,
      "physics_s": 0.0,
      "render_percep_s": 0.0,
      "llm_s": 0.0,
      "method_s": 0.0,
      "primitive_wait_s": 0.0,
    }
    self.calls: dict[str, int] = {}
    self.ticks = 0
    self.env_sim_s = 0.0  # sim time advanced, summed over envs and calls
    self.tick_s = 0.1
    self.t0 = time.monotonic()
    self.run_t0: float | None = None
    self.in_method: dict[int, float] = {}  # thread id -> start of its running method

  def add(self, k: str, dt: float, calls: int = 0) -> None:
    with self.lock:
      self.t[k] += dt
      if calls:
        self.calls[k] = self.calls.get(k, 0) + calls

  def snapshot(self) -> dict:
    with self.lock:
      now = time.monotonic()
      out = dict(self.t)
      out["ticks"] = self.ticks
      out["calls"] = dict(self.calls)
      out["method_s"] += sum(now - t for t in self.in_method.values())  # methods still running
      out["env_sim_s"] = self.env_sim_s
      out["wall_s"] = now - self.t0
      out["run_wall_s"] = now - self.run_t0 if self.run_t0 else 0.0
      out["meta"] = getattr(self, "meta", None)
      out["agent_host_s"] = max(
        0.0, out["method_s"] - out["primitive_wait_s"] - out["render_percep_s"] - out["llm_s"]
      )
      return out


def _worker(out_dir: Path, cfg: dict) -> int:
  from aquacap_mjx import jaxcfg

  jaxcfg.setup()
  import mujoco

  from aquacap_mjx.eval import runner, trial

  T = Timers()
  sampler = StackSampler() if cfg.get("sample_stacks") else None
  T.meta = jaxcfg.run_metadata(mujoco=mujoco.__version__)
  IN_METHOD: set[int] = (
    set()
  )  # envs whose method is running (its programs may run in other threads)
  T.tick_s = float(cfg.get("tick_s", 0.1))

  DEPTH = threading.local()

  def timed(obj, name: str, key: str) -> None:
    """Times obj.name into T[key]; a call made inside another timed call of the same key (e.g.
    estimate() calling observation()) is not counted twice."""
    fn = getattr(obj, name, None)
    if fn is None or getattr(fn, "_bench_timed", False):
      return

    def wrapped(*a, **k):
      d = getattr(DEPTH, key, 0)
      setattr(DEPTH, key, d + 1)
      t = time.perf_counter()
      try:
        return fn(*a, **k)
      finally:
        setattr(DEPTH, key, d)
        if d == 0:
          T.add(key, time.perf_counter() - t, calls=1)

    wrapped._bench_timed = True
    setattr(obj, name, wrapped)

  class TimedTrialBatch(trial.TrialBatch):
    def __init__(self, *a, **kw):
      t = time.perf_counter()
      super().__init__(*a, **kw)
      b = self.backend
      tick = b.tick

      def timed_tick():
        before = [b.sim_time(e) for e in range(b.num_envs)]
        t1 = time.perf_counter()
        tick()
        dt = time.perf_counter() - t1
        # sim time the envs advanced in this call (one tick, or several: --ticks-per-call)
        adv = sum(max(0.0, b.sim_time(e) - t0) for e, t0 in enumerate(before))
        with T.lock:
          T.t["physics_s"] += dt
          T.ticks += 1
          T.env_sim_s += adv

      b.tick = timed_tick
      post = b.post

      def timed_post(*a, **k):
        t1 = time.perf_counter()
        fut = post(*a, **k)
        env = a[0] if a else k.get("env")
        if env in IN_METHOD:  # not the batch's own settle / after-hold waits
          fut.add_done_callback(lambda _f: T.add("primitive_wait_s", time.perf_counter() - t1))
        return fut

      b.post = timed_post
      T.add("setup_s", time.perf_counter() - t)

    def estimates_for(self, env):
      est = super().estimates_for(env)
      for name in ("observation", "estimate"):
        timed(est, name, "render_percep_s")
      return est

    def run(self, method, **kw):
      if T.run_t0 is None:
        T.run_t0 = time.monotonic()

      def m(api, ctx):
        t = time.perf_counter()
        IN_METHOD.add(ctx.env)
        tid = threading.get_ident()
        with T.lock:
          T.in_method[tid] = t
        try:
          return method(api, ctx)
        finally:
          IN_METHOD.discard(ctx.env)
          with T.lock:
            T.in_method.pop(tid, None)
          T.add("method_s", time.perf_counter() - t, calls=1)

      for a in ("backend", "name", "privileged", "estimates"):
        if hasattr(method, a):
          setattr(m, a, getattr(method, a))
      return super().run(m, **kw)

  orig_make = runner.make_client

  def make_client(opts, out):
    client, models = orig_make(opts, out)
    timed(client, "complete", "llm_s")
    return client, models

  runner.make_client = make_client
  stop = threading.Event()

  def snapshot() -> dict:
    snap = T.snapshot()
    if sampler is not None:
      snap["stacks"] = sampler.top()
    return snap

  def dump():
    while not stop.wait(5.0):
      (out_dir / TIMING_JSON).write_text(json.dumps(snapshot()))

  out_dir.mkdir(parents=True, exist_ok=True)
  threading.Thread(target=dump, daemon=True).start()
  if sampler is not None:
    threading.Thread(target=sampler.run, daemon=True, name="bench-sampler").start()
  opts = runner.EvalOptions(
    suite=cfg["suite"],
    tasks=tuple(cfg["tasks"]) if cfg.get("tasks") else None,
    trials=cfg.get("trials"),
    method=cfg["method"],
    backend=cfg["backend"],
    batch=int(cfg["batch"]),
    ticks_per_call=int(cfg.get("ticks_per_call", 1)),
    jobs=int(cfg.get("jobs", 0)),
    agent_device=cfg.get("agent_device", "auto"),
  )
  res = runner.run_eval(
    opts, out_dir, quiet=True, shard=bool(cfg.get("shard")), trial_batch_cls=TimedTrialBatch
  )
  stop.set()
  snap = snapshot()
  snap["complete"] = res.complete
  (out_dir / TIMING_JSON).write_text(json.dumps(snap))
  return 0


# -- driver ----------------------------------------------------------------------------------------


def _records(d: Path) -> list[dict]:
  p = d / "trials.jsonl"
  if not p.exists():
    return []
  out = []
  for line in p.read_text().splitlines():
    try:
      out.append(json.loads(line))
    except ValueError:
      pass  # a torn last line of a killed run
  return out


def _trial_sim_s(r: dict) -> float:
  """Sim seconds a trial record ran (older records lack sim_time_s: their duration)."""
  return float(r.get("sim_time_s") or r["duration_s"])


def _sim_times(paths: list[Path]) -> dict[str, list[float]]:
  """Sim seconds per trial, by task, from trials.jsonl files of other runs (e.g. a CPU sample whose
  trials ran to the end, where a GPU run cut by its budget finished only the short ones)."""
  out: dict[str, list[float]] = {}
  for path in paths:
    d = path.parent if path.name == "trials.jsonl" else path
    if not (d / "trials.jsonl").is_file():
      raise SystemExit(f"bench_eval: --sim-times {path}: no trials.jsonl there")
    for r in _records(d):
      out.setdefault(r["task"], []).append(_trial_sim_s(r))
  return out


def _paper_extrapolation(
  recs: list[dict], agg_rate: float, sim_by_task: dict[str, list[float]] | None = None
) -> dict | None:
  """Paper-suite wall estimate from a mean sim time per trial and the aggregate env-sim-s per
  wall-s. The mean is, per task, that of sim_by_task (another run's records) when it has the task,
  else the measured mean of the task's family in recs, else recs' overall mean. Also an upper
  bound: every trial running to its time limit. Both assume the aggregate rate holds for the whole
  suite (full batches; the draining tail runs slower)."""
  from aquacap_mjx.tasks import suite

  if agg_rate <= 0 or not (recs or sim_by_task):
    return None
  sim_by_task = sim_by_task or {}
  by_fam: dict[str, list[float]] = {}
  for r in recs:
    by_fam.setdefault(r["family"], []).append(_trial_sim_s(r))
  pooled = [v for vs in (by_fam or sim_by_task).values() for v in vs]
  overall = sum(pooled) / len(pooled)
  total_sim = upper = 0.0
  sources = {"other_run": 0, "family": 0, "overall": 0}
  for t in suite.suite("paper"):
    m = sim_by_task.get(t.id) or by_fam.get(t.family)
    sources["other_run" if t.id in sim_by_task else "family" if m else "overall"] += 1
    total_sim += t.trials * (sum(m) / len(m) if m else overall)
    upper += t.trials * float(t.time_limit_s)
  return {
    "paper_env_sim_s": round(total_sim, 1),
    "paper_wall_s": round(total_sim / agg_rate, 1),
    "paper_wall_h": round(total_sim / agg_rate / 3600, 3),
    "paper_upper_env_sim_s": round(upper, 1),
    "paper_upper_wall_h": round(upper / agg_rate / 3600, 3),
    "families_measured": sorted(by_fam),
    "tasks_by_sim_time_source": sources,
    "note": "extrapolated: mean sim time per trial (per task from another run where given, else "
    "per family measured here, else overall) x paper trial counts / measured aggregate env-sim-s "
    "per wall-s; upper: every trial at its time limit; compile/setup excluded",
  }


def estimate_from(result_json: Path, sim_files: list[Path]) -> int:
  """Prints the paper-suite extrapolation of each result in a bench_eval JSON, its trial sim
  times taken from sim_files (the GPU run's own records do not come back from a device call)."""
  sim = _sim_times(sim_files)
  data = json.loads(result_json.read_text())
  print("| B | K | env-sim-s/s | paper suite sim s | wall h (extrapolated) | upper bound h | tasks "
        "from other runs |")  # fmt: skip
  print("|---|---|---|---|---|---|---|")
  for r in data["results"]:
    ex = _paper_extrapolation([], float(r["env_sim_s_per_wall_s"]), sim)
    if ex is None:
      print(
        f"| {r['batch']} | {r['ticks_per_call']} | {r['env_sim_s_per_wall_s']} | - | - | - | - |"
      )
      continue
    print(
      f"| {r['batch']} | {r['ticks_per_call']} | {r['env_sim_s_per_wall_s']} "
      f"| {ex['paper_env_sim_s']} | {ex['paper_wall_h']} | {ex['paper_upper_wall_h']} "
      f"| {ex['tasks_by_sim_time_source']['other_run']} of 20 |"
    )
  return 0


def bench_one(
  a,
  batch: int,
  base: Path,
  tpc: int = 1,
  agent_device: str = "auto",
  sim_by_task: dict[str, list[float]] | None = None,
) -> dict:
  d = base / (f"B{batch}" if tpc == 1 else f"B{batch}_K{tpc}")
  if agent_device != "auto":
    d = d.with_name(f"{d.name}_{agent_device}")
  if a.shard:
    d = d.with_name(f"{d.name}_shard")
  cfg = {
    "shard": a.shard,
    "ticks_per_call": tpc,
    "agent_device": agent_device,
    "suite": a.suite,
    "tasks": a.tasks.split(",") if a.tasks else None,
    "trials": a.trials,
    "method": a.method,
    "backend": a.backend,
    "batch": batch,
    "jobs": a.jobs,
    "sample_stacks": a.sample_stacks,
  }
  t0 = time.monotonic()
  p = subprocess.Popen(
    [sys.executable, __file__, "--worker", str(d), json.dumps(cfg)],
    cwd=ROOT,
    stderr=subprocess.PIPE,
    text=True,
    start_new_session=True,
  )
  try:
    _, err = p.communicate(timeout=a.budget_s)
    cut = False
  except subprocess.TimeoutExpired:
    os.killpg(p.pid, signal.SIGKILL)
    _, err = p.communicate()
    cut = True
  wall = time.monotonic() - t0
  timing = {}
  if (d / TIMING_JSON).exists():
    timing = json.loads((d / TIMING_JSON).read_text())
  recs = _records(d)
  run_wall = timing.get("run_wall_s") or 0.0
  n = len(recs)
  agg = timing.get("env_sim_s", 0.0) / run_wall if run_wall else 0.0
  out = {
    "batch": batch,
    "ticks_per_call": tpc,
    "agent_device": agent_device,
    "shard": a.shard,
    "jobs": a.jobs,
    "device": (timing.get("meta") or {}).get("device_kind"),
    "cut_by_budget": cut,
    "returncode": p.returncode,
    "trials_finished": n,
    "successes": sum(bool(r.get("success")) for r in recs),
    "finished_by_family": {
      f: sum(r.get("family") == f for r in recs) for f in sorted({r.get("family") for r in recs})
    },
    "wall_s": round(wall, 1),
    "setup_s": round(timing.get("setup_s", 0.0), 1),
    "run_wall_s": round(run_wall, 1),
    "trials_per_hour": round(3600 * n / run_wall, 1) if run_wall and n else None,
    "env_sim_s_per_wall_s": round(agg, 2),
    "mean_trial_sim_s": round(sum(r.get("sim_time_s") or 0 for r in recs) / n, 1) if n else None,
    "thread_seconds": {
      k: round(timing.get(k, 0.0), 1)
      for k in ("physics_s", "render_percep_s", "llm_s", "agent_host_s", "primitive_wait_s")
    },
    "physics_share_of_run_wall": round(timing.get("physics_s", 0.0) / run_wall, 3)
    if run_wall
    else None,
    "paper_extrapolation": _paper_extrapolation(recs, agg, sim_by_task),
    "calls": timing.get("calls"),
    "ticks": timing.get("ticks"),
    "method_s": round(timing.get("method_s", 0.0), 1),
  }
  if timing.get("stacks"):
    out["stacks"] = timing["stacks"]
  if p.returncode != 0 and not cut:  # the worker returns 0 after any run: anything else is a crash
    out["stderr_tail"] = err[-2000:]
  return out


def main() -> int:
  if len(sys.argv) >= 2 and sys.argv[1] == "--worker":
    return _worker(Path(sys.argv[2]), json.loads(sys.argv[3]))
  p = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  p.add_argument("--suite", default="paper")
  p.add_argument(
    "--tasks",
    default="pick_red_shallow,pick_blue_shallow,pick_pipe0_shallow,pick_pipe1_shallow,"
    "pick_redx_shallow,pick_bluex_shallow",
    help="comma-separated task ids ('' for the whole suite)",
  )
  p.add_argument("--trials", type=int, default=8, help="trials per task (0 = the suite's)")
  p.add_argument("--method", default="full")
  p.add_argument("--backend", default="heuristic")
  p.add_argument("--batches", default="48")
  p.add_argument(
    "--ticks-per-call",
    default="1",
    help="comma-separated stepper ticks per jitted call; every batch size runs with each",
  )
  p.add_argument(
    "--budget-s",
    type=float,
    default=420.0,
    help="wall budget per run (each batch size x ticks per call)",
  )
  p.add_argument(
    "--jobs",
    type=int,
    default=0,
    help="scene families run at once, as `aquacap eval --jobs` (0: CPU count + 1; 1: one family "
    "after another, so a budget-cut run measures the first family only)",
  )
  p.add_argument(
    "--agent-device",
    default="auto",
    help="comma-separated `aquacap eval --agent-device` values (auto, host, sim); every batch "
    "size and ticks per call runs with each",
  )
  p.add_argument(
    "--shard",
    action="store_true",
    help="place each batch over every local device, as `aquacap eval --shard`",
  )
  p.add_argument("--keep", type=Path, help="keep the run folders here (default: a temp folder)")
  p.add_argument("--out", type=Path)
  p.add_argument(
    "--sample-stacks",
    action="store_true",
    help="sample every thread's stack every 20 ms and report where the time goes",
  )
  p.add_argument(
    "--sim-times",
    type=Path,
    action="append",
    default=[],
    help="trials.jsonl (or its folder) of another run: the per-task mean sim time of its trials "
    "feeds the paper-suite extrapolation (repeatable)",
  )
  p.add_argument(
    "--estimate-from",
    type=Path,
    help="print the paper-suite extrapolation of a saved bench_eval JSON (with --sim-times) and "
    "exit; runs nothing",
  )
  a = p.parse_args()
  if a.estimate_from:
    return estimate_from(a.estimate_from, a.sim_times)
  a.trials = a.trials or None
  sim_by_task = _sim_times(a.sim_times)  # read (and checked) once, before any run
  # The driver never touches a device (on a GPU it would hold memory the worker needs); the
  # worker reports the device in its timing file.
  meta = {"command": " ".join(sys.argv), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
  print(json.dumps(meta), flush=True)
  base = a.keep or Path(tempfile.mkdtemp(prefix="aquacap_bench_eval_"))
  results = []
  combos = [
    (int(b), int(k), ad)
    for b in a.batches.split(",")
    for k in a.ticks_per_call.split(",")
    for ad in a.agent_device.split(",")
  ]
  for b, k, ad in combos:
    r = bench_one(a, b, base, k, ad, sim_by_task)
    results.append(r)
    print(json.dumps(r), flush=True)
    if a.out:
      a.out.write_text(json.dumps({"meta": meta, "results": results}, indent=2))
  print(
    "\n| B | K | agents | trials done | run wall s | trials/h | env-sim-s/s | physics | render+percep | "
    "LLM | agent host | paper suite (extrapolated) |"
  )
  print("|---|---|---|---|---|---|---|---|---|---|---|---|")
  for r in results:
    ts, ex = r["thread_seconds"], r["paper_extrapolation"] or {}
    print(
      f"| {r['batch']} | {r['ticks_per_call']} | {r['agent_device']} | {r['trials_finished']}{' (cut)' if r['cut_by_budget'] else ''} "
      f"| {r['run_wall_s']} | {r['trials_per_hour']} | {r['env_sim_s_per_wall_s']} "
      f"| {ts['physics_s']} s | {ts['render_percep_s']} s | {ts['llm_s']} s "
      f"| {ts['agent_host_s']} s | {ex.get('paper_wall_h', '-')} h |"
    )
  return 0


if __name__ == "__main__":
  sys.exit(main())
