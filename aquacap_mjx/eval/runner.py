"""`aquacap eval`: the seed's evaluation protocol over batched envs, with results, resume and summaries.

Owns the run: which (task, trial) pairs a suite and the options select, the run's config (what its
trials depend on; hashed into run.json) and session metadata, the LLM client of the chosen backend,
scheduling (per scene family one eval/trial.py TrialBatch of B envs whose workers refill their env
from the family's queue as soon as a trial ends, longest time limits first), the per-trial record
that goes to trials.jsonl (TrialBatch's record plus the agent's costs), progress display, and the
summary, plot and canonical trials.jsonl at the end. Scene families run concurrently in one process
(--jobs, default CPU count + 1): each family's TrialBatch has its own stepper thread and compiled programs,
so one family's compile overlaps another's simulation and both cores stay busy; a trial depends on
its own env's commands only, so this changes no record. Does not own a trial's lifecycle or grading
(trial.py), the methods (METHODS registry), the metrics (tasks/metrics.py) or the file formats
(store.py).

Resume: the same command on the same --out runs only the trials trials.jsonl lacks (store.py cuts a
torn last line); a different config is refused. The batch size is not config: a trial does not
depend on its env, its neighbours or the host's speed (robot/stepper.py: an env advances only while
its own primitive runs), so a resumed run may use another --batch. One caveat: a family's batch of
another size (also what a resume with few pending trials gets) is another XLA program, whose float32
results can differ in the last bits; resumed trials then agree with an uninterrupted run to
round-off (tests/eval/test_runner.py), and a chaotic trial (contacts) could in principle end
differently.

Determinism: the heuristic backend and replay answer the same prompts the same way and the stepper
is deterministic, so the same command on a fresh --out gives identical trials.jsonl apart from
store.TIMING_FIELDS (bit for bit: same programs, same schedule).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import inspect
import json
import math
import os
import platform
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from aquacap_mjx.eval import plot as plot_lib
from aquacap_mjx.eval import store as store_lib
from aquacap_mjx.eval import summary as summary_lib
from aquacap_mjx.tasks import suite as suite_lib

BACKENDS = ("heuristic", "openai", "replay")
LLM_CACHE = "llm_calls.jsonl"
ROOT = Path(__file__).resolve().parents[2]


class EvalError(ValueError):
  """The options do not make a valid run (the message says which and why)."""


# -- what to run -----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EvalOptions:
  """One `aquacap eval` command.

  suite: "paper" | "smoke". tasks: task ids to keep (None: the suite's). trials: trials per task,
  indices 0..N-1 (None: the suite's count). method / method_config: a METHODS entry and its
  factory's keyword arguments. backend: the LLM backend. replay_from: the recording a replay
  answers from (default DIR/llm_calls.jsonl). estimates: "auto" (the method's own preference,
  else privileged) | "privileged". batch: envs per scene family. tick_s, settle_s, after_s:
  TrialBatch's clock (config: they change outcomes). ticks_per_call: stepper ticks per jitted
  call (robot/stepper.py; each env's states are those of single ticks, to round-off, but the
  trajectory samples fall between calls, so a value other than 1 is config). part: (I, N), this
  process runs trials k = I, I + N, ... of the suite order (`aquacap compare --merge` joins the
  parts; scripts/eval_parts.sh runs them as processes of one host).
  jobs: scene families run at once, each its own TrialBatch on its own threads (0: automatic, see
  family_jobs; not config: a trial depends on its own env's commands only). The CLI's default is
  0; the library's is 1 (scripts/bench_eval.py reads the stepper as one thread).
  agent_device: where the agents' own JAX work runs (their row reads, IK, rendering, perception):
  "host" the CPU (robot/stepper.py's host_cpu), with the batch mirrored there after every tick
  (its host_device) and the process's default device set to it for the run; "sim" the batch's own
  device; "auto" is sim (on an H100, host was 8x slower: BENCHMARKS.md, session 10). Not config:
  the placement changes round-off only.
  """

  suite: str = "smoke"
  tasks: tuple[str, ...] | None = None
  trials: int | None = None
  method: str = "expert"
  method_config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
  backend: str = "heuristic"
  replay_from: str | None = None
  estimates: str = "auto"
  batch: int = 16
  tick_s: float = 0.1
  ticks_per_call: int = 1
  settle_s: float = 0.5
  after_s: float = 10.0
  part: tuple[int, int] | None = None
  jobs: int = 1
  agent_device: str = "auto"


AGENT_DEVICES = ("auto", "host", "sim")


def agent_device(choice: str) -> Any:
  """The jax Device the agents' JAX work runs on for EvalOptions.agent_device, None for the batch's
  own device ("sim", and "auto": see EvalOptions.agent_device)."""
  from aquacap_mjx.robot import stepper

  if choice not in AGENT_DEVICES:
    raise EvalError(f"--agent-device must be one of {', '.join(AGENT_DEVICES)}, got {choice!r}")
  return stepper.host_cpu() if choice == "host" else None


def select_trials(opts: EvalOptions) -> list[tuple[suite_lib.TaskSpec, int]]:
  """The whole run's (task, trial index) pairs in suite order (task order of the suite, then
  index), before any --part split."""
  if opts.suite not in suite_lib.SUITES:
    raise EvalError(f"unknown suite {opts.suite!r}; known: {', '.join(suite_lib.SUITES)}")
  tasks = list(suite_lib.suite(opts.suite))
  if opts.tasks is not None:
    ids = [t.id for t in tasks]
    unknown = [t for t in opts.tasks if t not in ids]
    if unknown:
      raise EvalError(
        f"--tasks: {', '.join(unknown)} not in suite {opts.suite} (its tasks: {', '.join(ids)})"
      )
    if len(set(opts.tasks)) != len(opts.tasks):
      raise EvalError("--tasks lists a task twice")
    keep = set(opts.tasks)
    tasks = [t for t in tasks if t.id in keep]
  out = []
  for t in tasks:
    n = t.trials
    if opts.trials is not None:
      if opts.trials < 1:
        raise EvalError("--trials must be at least 1")
      full = suite_lib.TASKS[t.id].trials
      if opts.trials > full:
        raise EvalError(f"--trials {opts.trials}: task {t.id} defines only {full} trials")
      n = opts.trials
    out.extend((t, i) for i in range(n))
  if not out:
    raise EvalError("no trials selected")
  return out


def plan_trials(opts: EvalOptions) -> list[tuple[suite_lib.TaskSpec, int]]:
  """The (task, trial index) pairs this process runs: select_trials, then its --part slice."""
  out = select_trials(opts)
  if opts.part is not None:
    i, n = opts.part
    if not 0 <= i < n:
      raise EvalError(f"--part {i}/{n}: need 0 <= I < N")
    out = out[i::n]
    if not out:
      raise EvalError(f"--part {i}/{n} selects no trials (the run has fewer than {i + 1})")
  return out


def _file_sha256(path: Path) -> str:
  return hashlib.sha256(path.read_bytes()).hexdigest()


def run_config(opts: EvalOptions, models: Mapping[str, Any]):
  """The config hashed into run.json: everything a trial's outcome depends on (not the batch).
  Its tasks and trials_per_task are the whole run's (select_trials), so every --part of one run
  carries the same config apart from `part` (what `aquacap compare --merge` checks)."""
  counts: dict[str, int] = {}
  for t, _ in select_trials(opts):
    counts[t.id] = counts.get(t.id, 0) + 1
  return {
    "suite": opts.suite,
    "tasks": list(counts),
    "trials_per_task": counts,
    "method": opts.method,
    "method_config": dict(opts.method_config),
    "backend": opts.backend,
    "models": dict(models),
    "estimates": opts.estimates,
    "trial_clock": {
      "tick_s": opts.tick_s,
      "settle_s": opts.settle_s,
      "after_s": opts.after_s,
      # Only trajectory sample times depend on it (samples are taken between calls).
      **({"ticks_per_call": opts.ticks_per_call} if opts.ticks_per_call != 1 else {}),
    },
    "task_file_sha256": _file_sha256(suite_lib.PAPER_TOML),
    **({"part": list(opts.part)} if opts.part is not None else {}),
  }


def git_commit() -> dict[str, Any]:
  """{"commit", "dirty"} of the source tree (None outside a git checkout)."""
  try:
    c = subprocess.run(
      ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
    )
    d = subprocess.run(
      ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
      capture_output=True,
      text=True,
      timeout=10,
    )
  except (OSError, subprocess.SubprocessError):
    return {"commit": None, "dirty": None}
  if c.returncode:
    return {"commit": None, "dirty": None}
  return {"commit": c.stdout.strip(), "dirty": bool(d.stdout.strip())}


def session_metadata(opts: EvalOptions, devices: Mapping[str, Any]) -> dict[str, Any]:
  import jax

  return {
    "started_at": store_lib.now_iso(),
    **git_commit(),
    "host": socket.gethostname(),
    "pid": os.getpid(),
    "python": platform.python_version(),
    "jax": jax.__version__,
    "devices": dict(devices),
    "batch": opts.batch,
    "jobs": opts.jobs,
    "command": " ".join(sys.argv),
  }


# -- LLM backend -----------------------------------------------------------------------------------


class CountingClient:
  """Wraps a ChatClient: counts calls in flight and done (the progress display reads them)."""

  def __init__(self, inner: Any):
    self.inner = inner
    self._lock = threading.Lock()
    self.in_flight = 0
    self.calls = 0

  def model_for(self, role: str) -> str:
    return self.inner.model_for(role)

  def complete(self, role, messages, **kw):
    with self._lock:
      self.in_flight += 1
    try:
      return self.inner.complete(role, messages, **kw)
    finally:
      with self._lock:
        self.in_flight -= 1
        self.calls += 1

  def __getattr__(self, name: str) -> Any:
    return getattr(self.inner, name)


def make_client(opts: EvalOptions, out_dir: Path) -> tuple[Any, dict[str, Any]]:
  """(client, models by role) of the backend, before the run folder is touched. The openai client
  is wrapped in a RecordingClient by `run_eval` once the folder is accepted; replay answers from
  --replay-from (default DIR/llm_calls.jsonl of an earlier run in the same folder)."""
  from aquacap_mjx.llm import cache
  from aquacap_mjx.llm.protocol import ROLES

  if opts.backend == "heuristic":
    from aquacap_mjx.llm import heuristic

    client: Any = heuristic.HeuristicClient()
  elif opts.backend == "openai":
    from aquacap_mjx.llm import openai_client

    client = openai_client.OpenAIChatClient(openai_client.default_config())
  elif opts.backend == "replay":
    src = Path(opts.replay_from) if opts.replay_from else out_dir / LLM_CACHE
    if not src.exists():
      raise EvalError(f"--backend replay: no recording at {src} (give --replay-from FILE)")
    client = cache.ReplayClient(src)
  else:
    raise EvalError(f"unknown backend {opts.backend!r}; known: {', '.join(BACKENDS)}")
  models = {}
  for role in ROLES:
    try:
      models[role] = client.model_for(role)
    except (ValueError, KeyError, LookupError) as e:
      models[role] = f"unavailable: {e}"
  return client, models


_CLIENT_KEYS = ("client", "llm")


def method_factory(name: str) -> tuple[Callable[..., Any], set[str]]:
  """(factory, which of client / llm / backend its signature takes) from the METHODS registry."""
  from aquacap_mjx.eval import trial as trial_lib

  known = trial_lib.method_names()  # imports the providers
  if name not in trial_lib.METHODS:
    raise EvalError(f"unknown method {name!r}; known: {', '.join(known)}")
  factory = trial_lib.METHODS[name]
  try:
    params = set(inspect.signature(factory).parameters)
  except (TypeError, ValueError):
    params = set()
  return factory, params & {*_CLIENT_KEYS, "backend"}


def build_method(opts: EvalOptions, factory: Callable[..., Any], takes: set[str], client: Any):
  """The method from its factory with --method-config, plus the LLM client (`client` / `llm`)
  and the backend name where the factory takes them."""
  kw = dict(opts.method_config)
  for key in takes:
    kw.setdefault(key, opts.backend if key == "backend" else client)
  try:
    return factory(**kw)
  except TypeError as e:
    raise EvalError(f"method {opts.method!r} does not take this config {kw!r}: {e}") from None
  except ValueError as e:  # the method refused its config (e.g. ppo without a run directory)
    raise EvalError(f"method {opts.method!r}: {e}") from None


# -- records ---------------------------------------------------------------------------------------


def _finite(x: Any) -> Any:
  if isinstance(x, float) and not math.isfinite(x):
    return None
  if isinstance(x, Mapping):
    return {str(k): _finite(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_finite(v) for v in x]
  return x


def agent_costs(log: Mapping[str, Any] | None, uses_llm: bool) -> dict[str, Any]:
  """llm_calls, tokens, replans, rewrites of a trial from its method log (agent/loop.py's TrialLog,
  as the method put it into the record's log). Methods without an LLM have zero calls; a cost the
  log does not carry is None."""
  out: dict[str, Any] = {"llm_calls": None, "tokens": None, "replans": None, "rewrites": None}
  log = log or {}
  agent = log.get("agent") if isinstance(log.get("agent"), Mapping) else log
  for k in out:
    if isinstance(agent.get(k), int) and not isinstance(agent.get(k), bool):
      out[k] = agent[k]
  calls = agent.get("llm_calls")
  if isinstance(calls, list):
    out["llm_calls"] = len(calls)
    toks = [
      (c.get("prompt_tokens") or 0) + (c.get("completion_tokens") or 0)
      for c in calls
      if isinstance(c, Mapping)
    ]
    has = any(isinstance(c, Mapping) and (c.get("prompt_tokens") is not None) for c in calls)
    out["tokens"] = sum(toks) if has else (0 if not calls else None)
  plans = agent.get("plans")
  if out["replans"] is None and isinstance(plans, list):
    # Accepted plan versions after the first (a rejected answer has version None).
    versions = [p for p in plans if isinstance(p, Mapping) and p.get("version") is not None]
    out["replans"] = max(len(versions) - 1, 0)
  steps = agent.get("steps")
  if out["rewrites"] is None and isinstance(steps, list):
    n = 0
    for s in steps:
      if isinstance(s, Mapping):
        r = s.get("rewrites", s.get("revisions"))
        if isinstance(r, int):
          n += r
        elif isinstance(s.get("attempts"), list):
          n += max(len(s["attempts"]) - 1, 0)
    out["rewrites"] = n
  if not uses_llm:
    for k in out:
      if out[k] is None:
        out[k] = 0
  return out


def finish_record(rec: Mapping[str, Any], opts: EvalOptions, uses_llm: bool) -> dict[str, Any]:
  """TrialBatch's record with the run's identity and the agent's costs, JSON-safe."""
  out = dict(rec)
  out["method"] = opts.method
  out["backend"] = opts.backend if uses_llm else "none"
  out.update(agent_costs(rec.get("log") if isinstance(rec.get("log"), Mapping) else {}, uses_llm))
  return _finite(out)


# -- progress --------------------------------------------------------------------------------------


_SAY_LOCK = threading.Lock()


def _say(line: str) -> None:
  """One whole line to stderr (families run on several threads)."""
  with _SAY_LOCK:
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


class Progress:
  """trials done / successes / ETA / LLM calls in flight: a rich bar on a TTY's stderr, one line per
  trial on a non-TTY stderr, nothing when quiet."""

  def __init__(self, total: int, done: int, successes: int, *, quiet: bool, llm: Callable[[], int]):
    self.total, self.done, self.successes = total, done, successes
    self.start_done = done
    self.quiet, self._llm = quiet, llm
    self._lock = threading.Lock()
    self._t0 = time.monotonic()
    self._bar = None
    self._stop = threading.Event()
    self._running: list[str] = []  # scene families running now
    self.tty = sys.stderr.isatty() and not quiet
    if self.tty:
      from rich.console import Console
      from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
      )
      from rich.progress import Progress as RichProgress

      self._bar = RichProgress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("ok {task.fields[ok]}"),
        TextColumn("LLM in flight {task.fields[llm]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=False,
      )
      self._task = self._bar.add_task("trials", total=total, completed=done, ok=successes, llm=0)
      self._bar.start()
      threading.Thread(target=self._refresh, daemon=True, name="aquacap-progress").start()

  def _refresh(self) -> None:
    while not self._stop.wait(0.5):
      self._bar.update(self._task, llm=self._llm())

  def family(self, name: str, n: int) -> None:
    """A scene family starts (several may run at once)."""
    with self._lock:
      self._running.append(name)
      self._describe()
    if self._bar is None and not self.quiet:
      _say(f"aquacap eval: scene family {name}: {n} trials")

  def family_done(self, name: str) -> None:
    with self._lock:
      if name in self._running:
        self._running.remove(name)
      self._describe()

  def _describe(self) -> None:
    if self._bar is not None:
      names = ", ".join(self._running)
      self._bar.update(self._task, description=f"trials ({names})" if names else "trials")

  def trial(self, rec: Mapping[str, Any]) -> None:
    with self._lock:
      self.done += 1
      self.successes += bool(rec.get("success"))
      if self._bar is not None:
        self._bar.update(self._task, completed=self.done, ok=self.successes, llm=self._llm())
      elif not self.quiet:
        rate = (self.done - self.start_done) / max(time.monotonic() - self._t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        status = "ok" if rec.get("success") else f"FAIL ({rec.get('failure_reason')})"
        _say(
          f"[{self.done}/{self.total}] {rec.get('task')}#{rec.get('trial')} {status} "
          f"sim {rec.get('duration_s')} s | ok {self.successes} | ETA {eta:.0f} s"
        )

  def close(self) -> None:
    self._stop.set()
    if self._bar is not None:
      self._bar.stop()


# -- the run ---------------------------------------------------------------------------------------


@dataclasses.dataclass
class EvalResult:
  out_dir: Path
  total: int
  ran: int  # trials run by this session
  complete: bool
  summary: dict[str, Any]
  wall_s: float
  timing: dict[str, float]
  runner_errors: list[str] = dataclasses.field(default_factory=list)


def _device_info(mesh: Any, agent_dev: Any = None) -> dict[str, Any]:
  import jax

  d = jax.devices()[0]
  info = {"platform": d.platform, "device_kind": d.device_kind, "count": jax.device_count()}
  info["agent_device"] = "sim" if agent_dev is None else str(agent_dev)
  if mesh is not None:
    from aquacap_mjx.sim import sharding

    info["mesh"] = sharding.describe(mesh)
  return info


def _shard_trial_batch(tb: Any, mesh: Any) -> None:
  """Places a TrialBatch's backend state over the mesh. Its row loader (a jit over the batched
  state, an env index and one env's fresh state, which tasks.suite commits to the default device)
  then gets the index and the row replicated over the mesh: a jit refuses arguments committed to
  different devices."""
  import jax

  from aquacap_mjx.sim import sharding

  sharding.shard_backend(tb.backend, mesh)
  set_row = getattr(tb, "_set_row", None)
  if set_row is None:
    return
  rep = sharding.replicated(mesh)

  def placed(batched, i, value):
    return set_row(batched, jax.device_put(i, rep), jax.device_put(value, rep))

  tb._set_row = placed


def schedule(
  pending: Sequence[tuple[suite_lib.TaskSpec, int]],
) -> list[tuple[str, list[tuple[suite_lib.TaskSpec, int]]]]:
  """Pending trials grouped by scene family; within a family the longest time limits first (their
  envs are busy longest; short trials then fill the tail). Families with the most sim time to run
  (the sum of their trials' time limits) first, ties in suite order: run_families starts them in
  this order, so with fewer --jobs than families the long ones do not end up in the tail."""
  fams: dict[str, list[tuple[suite_lib.TaskSpec, int]]] = {}
  for t, i in pending:
    fams.setdefault(t.scene, []).append((t, i))
  order = sorted(fams, key=lambda f: -sum(t.time_limit_s for t, _ in fams[f]))
  return [(f, sorted(fams[f], key=lambda x: -x[0].time_limit_s)) for f in order]


def family_jobs(jobs: int, n_families: int) -> int:
  """How many scene families run at once: `jobs`, at most one per family; 0 is automatic: one more
  than the CPU count (a family's compile and its stepper are one thread each, so CPU count + 1
  keeps every core busy; each running family holds its compiled programs and state, about
  1.5 GB on CPU, so no more than that)."""
  if jobs < 0:
    raise EvalError("--jobs must be >= 0 (0: automatic)")
  if jobs == 0:
    jobs = (os.cpu_count() or 1) + 1
  return max(1, min(jobs, n_families))


def run_families(
  families: Sequence[tuple[str, list[Any]]],
  run_family: Callable[[str, list[Any]], None],
  *,
  jobs: int,
  stopping: threading.Event | None = None,
) -> None:
  """Runs run_family(name, items) for every family, `jobs` of them at once (family_jobs) on daemon
  threads, families started in the order given. A family that raises does not stop the others;
  after all have ended the first error is raised again. An interrupt of the calling thread
  (KeyboardInterrupt) propagates at once; the family threads are daemons and die with the
  process."""
  n = family_jobs(jobs, len(families))
  if n == 1:
    for name, items in families:
      run_family(name, items)
    return
  slots = threading.Semaphore(n)
  errors: list[BaseException] = []
  threads = []

  def one(name: str, items: list[Any]) -> None:
    try:
      if stopping is None or not stopping.is_set():
        run_family(name, items)
    except BaseException as e:  # noqa: BLE001 (re-raised by the caller's thread below)
      errors.append(e)
    finally:
      slots.release()

  for name, items in families:
    while not slots.acquire(timeout=0.5):  # a timeout keeps the caller interruptible
      pass
    t = threading.Thread(target=one, args=(name, items), name=f"aquacap-family-{name}", daemon=True)
    threads.append(t)
    t.start()
  for t in threads:
    while t.is_alive():
      t.join(timeout=0.5)
  if errors:
    raise errors[0]


def run_eval(
  opts: EvalOptions,
  out_dir: Path | str,
  *,
  quiet: bool = False,
  shard: bool = False,
  max_new_trials: int | None = None,
  trial_batch_cls: Any = None,
) -> EvalResult:
  """Runs (or resumes) the evaluation into out_dir; returns what this session did.

  shard: place each batch's state over all local devices (sim/sharding.py; B is rounded up to a
  multiple of the device count). max_new_trials: stop after scheduling this many new trials (the
  benchmark's subset runs; the run then stays incomplete and resumable).
  """
  from aquacap_mjx.sim import sharding

  if sharding.initialize_distributed() and opts.part is None:
    import jax

    # Several processes: each runs its share of the trials into its own sub-folder (agents run
    # on the host of their env); `aquacap compare --merge` joins them.
    opts = dataclasses.replace(opts, part=(jax.process_index(), jax.process_count()))
    out_dir = Path(out_dir) / f"part-{jax.process_index()}-of-{jax.process_count()}"
  if opts.batch < 1:
    raise EvalError("--batch must be at least 1")
  if not isinstance(opts.ticks_per_call, int) or opts.ticks_per_call < 1:
    raise EvalError("--ticks-per-call must be a positive integer")
  if opts.jobs < 0:
    raise EvalError("--jobs must be >= 0 (0: automatic)")
  if opts.estimates not in ("auto", "privileged"):
    raise EvalError("--estimates must be auto or privileged")
  agent_dev = agent_device(opts.agent_device)
  out_dir = Path(out_dir)
  planned = plan_trials(opts)
  order = [(t.id, i) for t, i in planned]
  factory, takes = method_factory(opts.method)
  uses_llm = bool(takes)
  inner, models = make_client(opts, out_dir) if uses_llm else (None, {})
  # A method without an LLM gives the same trials under any --backend: not part of its config.
  config_opts = opts if uses_llm else dataclasses.replace(opts, backend="none")
  config = run_config(config_opts, models)
  mesh = sharding.env_mesh() if shard else None
  if inner is not None and opts.backend == "openai":
    from aquacap_mjx.llm import cache

    inner = cache.RecordingClient(inner, out_dir / LLM_CACHE)  # so the run can be replayed
  client = CountingClient(inner) if inner is not None else None
  # The method first: a config it refuses leaves DIR as it was (no run.json to block a fixed rerun).
  method = build_method(opts, factory, takes, client)
  st = store_lib.RunStore(out_dir).open(
    config, session_metadata(opts, _device_info(mesh, agent_dev))
  )
  rep = st.load_report
  if rep.torn_bytes and not quiet:
    print(
      f"aquacap eval: cut a torn last line ({rep.torn_bytes} bytes) from {st.trials_path}",
      file=sys.stderr,
    )
  unknown = set(st.done) - set(order)
  if unknown:
    st.close()
    raise store_lib.StoreError(
      f"{st.trials_path} holds trials outside this run: {sorted(unknown)[:5]}"
    )
  pending = [(t, i) for t, i in planned if (t.id, i) not in st.done]
  if max_new_trials is not None:
    pending = pending[: max(0, int(max_new_trials))]
  scenes = {t.id: t.scene for t, _ in planned}
  done_ok = sum(bool(r.get("success")) for r in st.done.values())
  batches: list[Any] = []

  def llm_in_flight() -> int:
    return int(getattr(client, "in_flight", 0))

  prog = Progress(len(order), len(st.done), done_ok, quiet=quiet, llm=llm_in_flight)
  if trial_batch_cls is None:
    from aquacap_mjx.eval import trial as trial_lib

    # A direct method (e.g. a trained policy) may bring its own batch class with this interface.
    trial_batch_cls = getattr(method, "trial_batch_cls", trial_lib.TrialBatch)
  est = getattr(method, "estimates", None) if opts.estimates == "auto" else None
  estimates = est if est is not None else "privileged"
  t0 = time.monotonic()
  timing = {"setup_s": 0.0, "run_s": 0.0}
  timing_lock = threading.Lock()
  ran = 0
  runner_errors: list[str] = []
  stopping = threading.Event()  # set when run_eval leaves (an interrupt): later records are dropped

  def on_record(rec: Mapping[str, Any]) -> None:
    if stopping.is_set():
      return
    if rec.get("ended_by") == "error":
      # The trial runner itself failed (not the method, not the physics): not a result. It
      # is left out of trials.jsonl, so the run stays incomplete and a rerun retries it.
      runner_errors.append(f"{rec.get('task')}#{rec.get('trial')}: {rec.get('failure_reason')}")
      if not quiet:
        _say(f"aquacap eval: {runner_errors[-1]}")
      return
    r = finish_record(rec, opts, uses_llm)
    if st.append(r):
      prog.trial(r)

  def run_family(family: str, items: list[tuple[suite_lib.TaskSpec, int]]) -> None:
    nonlocal ran
    prog.family(family, len(items))
    b = min(opts.batch, len(items))
    if mesh is not None:
      b = sharding.padded_size(b, mesh)
    ts = time.monotonic()
    tb = trial_batch_cls(
      items,
      estimates=estimates,
      batch_size=b,
      tick_s=opts.tick_s,
      settle_s=opts.settle_s,
      after_s=opts.after_s,
      **({"ticks_per_call": opts.ticks_per_call} if opts.ticks_per_call != 1 else {}),
      host_device=agent_dev,
    )
    if mesh is not None and tb.num_envs % sharding.num_shards(mesh) == 0:
      _shard_trial_batch(tb, mesh)
    tr = time.monotonic()
    with timing_lock:
      batches.append(tb)
      timing["setup_s"] += tr - ts
    try:
      tb.run(method, method_name=opts.method, on_record=on_record)
    finally:
      prog.family_done(family)
    with timing_lock:
      timing["run_s"] += time.monotonic() - tr
      ran += len(items)

  import jax

  # Whatever the agents make without a device (keys, arrays from numpy, the family's World and so
  # its model) is then on the host too, so no op of theirs waits in the accelerator's queue.
  default_dev = jax.config.jax_default_device
  if agent_dev is not None:
    jax.config.update("jax_default_device", agent_dev)
  try:
    run_families(schedule(pending), run_family, jobs=opts.jobs, stopping=stopping)
  finally:
    jax.config.update("jax_default_device", default_dev)
    stopping.set()
    prog.close()
    wall = time.monotonic() - t0
    complete = st.finalize(order)
    st.update_session(
      finished_at=store_lib.now_iso(),
      wall_s=round(wall, 3),
      trials_run=ran - len(runner_errors),
      runner_errors=runner_errors[:50],
    )
    records = [st.done[k] for k in order if k in st.done]
    summ = summary_lib.write(out_dir, records, st.run, order, scenes)
    plot_lib.write_plot(summ, out_dir / plot_lib.PLOT_PNG)
    st.close()
  return EvalResult(
    out_dir, len(order), ran - len(runner_errors), complete, summ, wall, timing, runner_errors
  )


# -- CLI -------------------------------------------------------------------------------------------


def _task_list(text: str) -> tuple[str, ...]:
  ids = tuple(x.strip() for x in text.split(",") if x.strip())
  if not ids:
    raise ValueError("--tasks needs at least one task id")
  return ids


def _part(text: str) -> tuple[int, int]:
  try:
    i, n = (int(x) for x in text.split("/"))
  except ValueError:
    raise argparse.ArgumentTypeError(f"--part must be I/N, got {text!r}") from None
  if not 0 <= i < n:
    raise argparse.ArgumentTypeError(f"--part {text}: need 0 <= I < N")
  return i, n


def register(sub) -> None:
  p = sub.add_parser("eval", help="run the evaluation protocol (resumable) into --out")
  p.add_argument("--suite", default="smoke", choices=("paper", "smoke"))
  p.add_argument("--tasks", type=_task_list, help="comma-separated task ids of the suite")
  p.add_argument("--trials", type=int, help="trials per task (indices 0..N-1)")
  p.add_argument("--method", default="expert", help="a registered method (full, expert, ...)")
  p.add_argument(
    "--method-config", default="{}", help="JSON object of keyword arguments for the method"
  )
  p.add_argument(
    "--checkpoint",
    type=Path,
    help="a trained policy's run directory (method ppo; scripts/train_ppo.py --out)",
  )
  p.add_argument("--backend", default="heuristic", choices=BACKENDS)
  p.add_argument("--replay-from", help="LLM recording for --backend replay")
  p.add_argument("--estimates", default="auto", choices=("auto", "privileged"))
  p.add_argument(
    "--observation",
    choices=("perception", "privileged"),
    help="agent observations (methods that take it; privileged is for development, recorded)",
  )
  p.add_argument("--base-url", help="OpenAI-compatible base URL for --backend openai")
  p.add_argument(
    "--part", type=_part, help="I/N: run every N-th trial from the I-th (one part per host)"
  )
  p.add_argument("--batch", type=int, default=16, help="envs per scene family (not config)")
  p.add_argument(
    "--ticks-per-call",
    type=int,
    default=1,
    help="stepper ticks per jitted call (fewer host round-trips; changes only trajectory "
    "sample times, so it is config when not 1)",
  )
  p.add_argument(
    "--jobs",
    type=int,
    default=0,
    help="scene families run at once in this process (0: CPU count + 1; not config)",
  )
  p.add_argument(
    "--agent-device",
    default="auto",
    choices=AGENT_DEVICES,
    help="where the agents' JAX work (IK, rendering, perception) runs: host (CPU, the batch "
    "mirrored there each tick), sim (the batch's device), auto (sim; host measured slower on "
    "an H100)",
  )
  p.add_argument("--shard", action="store_true", help="split the envs over all local devices")
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--quiet", action="store_true", help="no progress output")


def run(args) -> int:
  try:
    mc = json.loads(args.method_config)
    if not isinstance(mc, dict):
      raise ValueError("not an object")
  except ValueError as e:
    print(f"aquacap eval: --method-config must be a JSON object ({e})", file=sys.stderr)
    return 2
  if args.observation is not None:
    mc.setdefault("observation", args.observation)
  if args.checkpoint is not None:
    mc.setdefault("checkpoint", str(args.checkpoint.resolve()))
  if args.base_url:
    os.environ["AQUACAP_LLM_BASE_URL"] = args.base_url  # read by openai_client.default_config
  opts = EvalOptions(
    suite=args.suite,
    tasks=args.tasks,
    trials=args.trials,
    method=args.method,
    method_config=mc,
    backend=args.backend,
    replay_from=args.replay_from,
    estimates=args.estimates,
    batch=args.batch,
    ticks_per_call=args.ticks_per_call,
    part=args.part,
    jobs=args.jobs,
    agent_device=args.agent_device,
  )
  try:
    res = run_eval(opts, args.out, quiet=args.quiet, shard=args.shard)
  except (EvalError, store_lib.StoreError) as e:
    print(f"aquacap eval: {e}", file=sys.stderr)
    return 2
  s = res.summary
  if res.runner_errors:
    print(
      f"aquacap eval: {len(res.runner_errors)} trials hit a trial-runner error and were not "
      f"recorded (rerun the command to retry them); first: {res.runner_errors[0]}",
      file=sys.stderr,
    )
  ov = (s.get("summary") or {}).get("overall") or {}
  print(
    f"aquacap eval: {res.ran} trials run this session, {s['finished_trials']}/{s['expected_trials']}"
    f" done, SR {ov.get('successes', 0)}/{ov.get('trials', 0)}; {res.wall_s:.0f} s; results in "
    f"{res.out_dir}/summary.md",
    file=sys.stderr,
  )
  return 0 if res.complete else 1
