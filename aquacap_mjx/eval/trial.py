"""Trials: B envs of one compiled scene family, each running its own (task, trial), graded in JAX.

Owns `TrialBatch` (the trial lifecycle on a stepper backend: load the trial's initial state and model
leaves into an env, let the scene settle, publish the task — the grader starts, the deadline is set
— run the method in the env's worker thread, give the grader a short hold after the method returns,
write the record), the grader monitor that the stepper updates after every control step
(tasks/grading.py criteria on privileged state), the trial record, the `METHODS` registry and the
`TrialContext` a method receives. Does not own the success criteria (grading.py), the initial
states (tasks/suite.py), the primitives (robot/api.py) or the methods themselves (agent/).

The grader decides success, never the method: a method's return value goes into the record's
`log` only. A method that raises, or an env whose physics faults, gives a failed trial with the
reason; the other envs of the batch go on.

Trial clock. The task is published after `settle_s` of sim time (objects come to rest; the
grader's lift is measured from there); the deadline is publication + the task's time_limit_s, in
sim time. The trial ends at the first of: success latched (the grader's tick), the deadline, a
fault, or the method returning (then the grader gets `after_s` more seconds of the robot holding
its set-points, so a hold of 5 s the method started can complete). An env advances only while its
method has a primitive running (robot/stepper.py), so host time spent thinking costs no sim time
unless the method spends it (agents charge their LLM latency through their own clock).

Seeds. A trial is (task, trial index i); `seed` in a record is i (what `aquacap trial --seed N`
takes), `trial_seed` the derived PRNG seed of tasks.suite.trial_seed (SeedSequence([task seed, i])).

Refill. With batch_size < number of trials, an env that finishes takes the next trial of the queue,
so the batch stays full; a trial's outcome does not depend on its env or its neighbours.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import importlib
import math
import queue
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from aquacap_mjx.robot import api as api_lib
from aquacap_mjx.robot import control_law
from aquacap_mjx.robot import stepper as st
from aquacap_mjx.sim import contacts, frames, scene
from aquacap_mjx.sim import world as world_lib
from aquacap_mjx.tasks import grading, suite

# -- methods ---------------------------------------------------------------------------------------

Method = Callable[[api_lib.RobotAPI, "TrialContext"], Mapping[str, Any] | None]
# name -> factory(**config) -> method(api, ctx) -> dict | None. A method may carry attributes
# `backend` (the record's backend field, e.g. "heuristic") and `privileged` (True if it reads
# ground truth itself).
METHODS: dict[str, Callable[..., Method]] = {}
# Modules that register methods when imported (get_method imports them on a miss).
METHOD_PROVIDERS = (
  "aquacap_mjx.agent.expert",
  "aquacap_mjx.agent.method",
  "aquacap_mjx.learn.method",
)


def register_method(name: str, factory: Callable[..., Method]) -> None:
  """Adds a method factory under `name` (a re-registration replaces it)."""
  if not isinstance(name, str) or not name:
    raise ValueError("a method needs a non-empty name")
  METHODS[name] = factory


def method_names() -> list[str]:
  """Registered methods, after importing the providers that exist."""
  _load_providers()
  return sorted(METHODS)


# Providers that could not be imported (module -> reason), shown when a method is unknown.
PROVIDER_ERRORS: dict[str, str] = {}


def _load_providers() -> None:
  for mod in METHOD_PROVIDERS:
    try:
      importlib.import_module(mod)
    except ImportError as e:  # a missing optional dependency (e.g. brax) hides its methods only
      PROVIDER_ERRORS[mod] = f"{type(e).__name__}: {e}"


def get_method(name: str, **config: Any) -> Method:
  """The method `name` built with `config`. Unknown names raise KeyError listing the known ones."""
  if name not in METHODS:
    _load_providers()
  if name not in METHODS:
    extra = f" (providers not loaded: {PROVIDER_ERRORS})" if PROVIDER_ERRORS else ""
    raise KeyError(f"unknown method {name!r}; known: {sorted(METHODS)}{extra}")
  return METHODS[name](**config)


# -- the grader monitor ----------------------------------------------------------------------------

_KIND_FNS = {
  "grasp": "grasp",
  "transport": "transport",
  "navigation": "navigation",
  "coverage": "coverage",
  "tracking": "tracking",
}


@dataclasses.dataclass(frozen=True)
class _Slot:
  """One grader of the batch: a criterion kind with its config (and a coverage task's points)."""

  kind: str
  cfg: Any
  points: np.ndarray | None = None
  normals: np.ndarray | None = None


def _slot_key(task: suite.TaskSpec) -> tuple:
  cfg = suite.grading_config(task)
  return (task.criterion_kind, cfg, task.id if task.criterion_kind == "coverage" else None)


def _finger_pads(mj_model) -> tuple[int, ...]:
  import mujoco

  ids = tuple(mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in scene.FINGER_PADS)
  return ids if min(ids) >= 0 else ()


class GraderMonitor:
  """The graders of a batch's tasks as one stepper Monitor: every env carries a state for every
  grader slot (cheap) and a slot index; update runs all slots, done reads the env's own."""

  def __init__(self, world: world_lib.World, tasks: Iterable[suite.TaskSpec]):
    self.world = world
    sc = world.scene
    keys: dict[tuple, int] = {}
    self.slots: list[_Slot] = []
    for t in tasks:
      k = _slot_key(t)
      if k in keys:
        continue
      keys[k] = len(self.slots)
      pts = nrm = None
      if t.criterion_kind == "coverage":
        pts, nrm = suite.coverage_samples(t)
      self.slots.append(_Slot(t.criterion_kind, k[1], pts, nrm))
    self._keys = keys
    self.vehicle_body = sc.vehicle_body
    self.target_body = (
      sc.object_bodies[sc.slot_index(scene.TARGET_SLOT)]
      if any(o.name == scene.TARGET_SLOT for o in sc.config.objects)
      else -1
    )
    self.target_geom = (
      sc.object_geoms[sc.slot_index(scene.TARGET_SLOT)] if self.target_body >= 0 else -1
    )
    self.pads = _finger_pads(world.mj_model)
    self.boat = sc.boat_mocap
    self._f = jp.asarray(frames.F, jp.float32)
    self.init_row = jax.jit(self._init_row)

  def slot_of(self, task: suite.TaskSpec) -> int:
    return self._keys[_slot_key(task)]

  # quantities the graders read (privileged), single env
  def _quantities(self, ws: world_lib.WorldState) -> dict[str, jax.Array]:
    d, f = ws.data, self._f
    vb = self.vehicle_body
    out = {
      "vehicle_pos": f @ d.xpos[vb],
      "vehicle_rot": f @ d.xmat[vb] @ f,
      "target_pos": f @ d.xpos[self.target_body] if self.target_body >= 0 else jp.zeros(3),
      "boat_pos": f @ d.mocap_pos[self.boat] if self.boat >= 0 else jp.zeros(3),
    }
    r = out["vehicle_rot"]
    out["yaw"] = jp.arctan2(r[1, 0], r[0, 0])
    held = jp.array(False)
    if self.target_geom >= 0 and self.pads:
      held = contacts.held(d, self.pads, self.target_geom)
    out["held"] = held
    return out

  def _init_row(self, ws: world_lib.WorldState, slot: jax.Array, goal: jax.Array, dest: jax.Array):
    q = self._quantities(ws)
    states = []
    for s in self.slots:
      if s.kind == "grasp":
        states.append(grading.grasp_init(q["target_pos"]))
      elif s.kind == "transport":
        states.append(grading.transport_init(q["target_pos"], dest))
      elif s.kind == "navigation":
        states.append(grading.navigation_init(s.cfg, q["vehicle_pos"], goal))
      elif s.kind == "coverage":
        states.append(
          grading.coverage_init(jp.asarray(s.points, jp.float32), jp.asarray(s.normals, jp.float32))
        )
      elif s.kind == "tracking":
        states.append(grading.tracking_init())
      else:  # suite.load rejects other kinds
        raise ValueError(f"unknown criterion kind {s.kind!r}")
    return {"slot": jp.asarray(slot, jp.int32), "states": tuple(states)}

  def update(self, ms, ws: world_lib.WorldState, task) -> Any:
    q = self._quantities(ws)
    new = []
    for s, state in zip(self.slots, ms["states"], strict=True):
      if s.kind == "grasp":
        new.append(grading.grasp_update(s.cfg, state, q["target_pos"], q["held"]))
      elif s.kind == "transport":
        new.append(grading.transport_update(s.cfg, state, q["target_pos"], q["held"]))
      elif s.kind == "navigation":
        new.append(grading.navigation_update(s.cfg, state, q["vehicle_pos"], q["yaw"]))
      elif s.kind == "coverage":
        new.append(grading.coverage_update(s.cfg, state, q["vehicle_pos"], q["vehicle_rot"]))
      else:
        new.append(grading.tracking_update(s.cfg, state, q["vehicle_pos"], q["boat_pos"]))
    return {"slot": ms["slot"], "states": tuple(new)}

  def done(self, ms) -> jax.Array:
    flags = jp.stack([s.success for s in ms["states"]])
    return flags[ms["slot"]]

  def outcome(self, task: suite.TaskSpec, ms: Mapping[str, Any]) -> dict[str, Any]:
    """The record's metric fields from the env's monitor state (numpy)."""
    i = int(ms["slot"])
    s, state = self.slots[i], ms["states"][i]
    cfg = s.cfg
    success = bool(state.success)
    out: dict[str, Any] = {
      "success": success,
      "success_time_s": float(state.success_tick) * cfg.control_dt if success else None,
      "stage_success": None,
      "spl": None,
      "mtd": None,
      "grader": {"kind": s.kind, "ticks": int(state.tick)},
    }
    g = out["grader"]
    if s.kind == "grasp":
      g["max_lift_m"] = round(float(state.max_lift), 4)
    elif s.kind == "transport":
      out["stage_success"] = bool(state.grasp.success)
      g["max_lift_m"] = round(float(state.grasp.max_lift), 4)
      md = float(state.min_distance)
      g["min_distance_m"] = round(md, 4) if math.isfinite(md) else None
    elif s.kind == "navigation":
      out["spl"] = float(grading.navigation_spl(jax.tree_util.tree_map(jp.asarray, state)))
      g["path_length_m"] = round(float(state.path_length), 3)
      g["shortest_path_m"] = round(float(state.shortest_path), 3)
      g["final_distance_m"] = round(float(np.linalg.norm(state.previous - state.goal)), 3)
    elif s.kind == "coverage":
      g["coverage"] = round(float(np.mean(state.covered)), 4)
      g["needed"] = round(
        cfg.needed_points(int(state.covered.shape[0])) / state.covered.shape[0], 4
      )
    elif s.kind == "tracking":
      out["mtd"] = round(float(state.mean_distance), 4)
      g["max_distance_m"] = round(float(state.max_distance), 3)
      g["lost"] = bool(state.lost)
    return out


def _failure_detail(outcome: Mapping[str, Any]) -> str:
  g = outcome["grader"]
  k = g["kind"]
  if k == "grasp":
    return f"max lift {g['max_lift_m'] * 100:.1f} cm (need lifted and held 5 s)"
  if k == "transport":
    if not outcome["stage_success"]:
      return f"grasp stage not reached (max lift {g['max_lift_m'] * 100:.1f} cm)"
    return f"closest to the destination {g['min_distance_m']} m (need within radius for 5 s)"
  if k == "navigation":
    return f"ended {g['final_distance_m']} m from the goal"
  if k == "coverage":
    return f"coverage {g['coverage']:.0%} (need {g['needed']:.0%})"
  if k == "tracking":
    return "target lost (beyond the lost distance)" if g["lost"] else "mean distance too large"
  return ""


# -- context ---------------------------------------------------------------------------------------


@dataclasses.dataclass
class TrialContext:
  """What a method gets besides the RobotAPI.

  task: the TaskSpec; task_id, instruction, time_limit_s (s); trial: index i; seed (= i) and
  trial_seed; init: the TrialInit (privileged: the start state and object placements; agents must
  not read it); env: the env index; estimates: the estimate source; log: a dict the method may fill
  (goes into the record). sim_time(): sim seconds since publication; time_left(): seconds to the
  deadline; observe(): the structured observation; pause()/resume(): mask the env (around LLM calls).
  """

  task: suite.TaskSpec
  trial: int
  seed: int
  trial_seed: int
  init: suite.TrialInit
  env: int
  estimates: Any
  backend: st.MjxBatchBackend
  api: api_lib.RobotAPI
  t_publish: float
  log: dict[str, Any] = dataclasses.field(default_factory=dict)

  @property
  def task_id(self) -> str:
    return self.task.id

  @property
  def instruction(self) -> str:
    return self.task.instruction

  @property
  def time_limit_s(self) -> float:
    return float(self.task.time_limit_s)

  @property
  def deadline(self) -> float:
    """Absolute sim time of the deadline (s)."""
    return self.t_publish + self.time_limit_s

  def sim_time(self) -> float:
    return self.backend.sim_time(self.env) - self.t_publish

  def time_left(self) -> float:
    return self.time_limit_s - self.sim_time()

  def observe(self) -> dict[str, Any]:
    obs = self.api.observe()
    obs["time_s"] = round(self.sim_time(), 3)
    return obs

  def pause(self) -> None:
    self.backend.pause(self.env)

  def resume(self) -> None:
    self.backend.resume(self.env)

  @property
  def privileged(self) -> bool:
    return getattr(self.estimates, "name", None) == "privileged"


def target_description(task: suite.TaskSpec, init: suite.TrialInit) -> dict[str, Any]:
  """{"name", "class", "colour"} of what the task is about (the observation's target entry)."""
  c = task.criterion
  if task.target is not None:
    return {"name": scene.TARGET_SLOT, "class": task.target.category, "colour": task.target.color}
  if task.criterion_kind == "tracking":
    return {"name": "boat", "class": "boat", "colour": None}
  if task.criterion_kind == "navigation":
    return {"name": c["goal"]["landmark"], "class": "landmark", "colour": None}
  if task.criterion_kind == "coverage":
    return {"name": _coverage_landmark(task), "class": c["samples"]["tag"], "colour": None}
  return {"name": "target", "class": None, "colour": None}


def _coverage_landmark(task: suite.TaskSpec) -> str:
  names = [lm.name for lm in suite._family_config(task.scene).landmarks]
  for n in ("wreck", "pool_pipe_start", "sea_pipe_start"):
    if n in names:
      return n
  return names[0] if names else "target"


# -- the batch -------------------------------------------------------------------------------------


@functools.cache
def family_world(scene_name: str) -> world_lib.World:
  """One World per scene family per process (its model compiles once)."""
  return world_lib.World(scene_name)


def _trial_list(trials: Iterable[tuple[str | suite.TaskSpec, int]]) -> list[tuple[Any, int]]:
  out = []
  for item in trials:
    if not isinstance(item, tuple | list) or len(item) != 2:
      raise ValueError(f"trials must be (task, trial index) pairs, got {item!r}")
    t, i = item
    task = suite.get_task(t) if isinstance(t, str) else t
    if isinstance(i, bool) or not isinstance(i, int | np.integer):
      raise ValueError(f"trial index must be an int, got {i!r}")
    suite.trial_seed(task, int(i))  # range check
    out.append((task, int(i)))
  if not out:
    raise ValueError("no trials")
  return out


class TrialBatch:
  """Runs (task, trial) pairs of one scene family on one batched backend.

  trials: (task id or TaskSpec, trial index) pairs, all of one scene family. estimates:
  "privileged" (ground truth, recorded as privileged in every record) or a factory
  factory(batch, env) -> EstimateSource (e.g. perception). batch_size: envs (default: one per
  trial; fewer refills envs from the queue). tick_s: stepper tick. settle_s: sim time before
  publication. after_s: the grader's hold after the method returns. world: a World of the family
  (default: family_world). host_device: where each env's agent reads its rows (MjxBatchBackend).
  """

  def __init__(
    self,
    trials: Iterable[tuple[str | suite.TaskSpec, int]],
    *,
    estimates: str | Callable[[TrialBatch, int], Any] = "privileged",
    batch_size: int | None = None,
    tick_s: float = 0.1,
    settle_s: float = 0.5,
    after_s: float = 10.0,
    world: world_lib.World | None = None,
    trajectory_dt: float | None = 1.0,
    ticks_per_call: int = 1,
    host_device: Any = "auto",
  ):
    self.trials = _trial_list(trials)
    self.trajectory_dt = trajectory_dt
    scenes = sorted({t.scene for t, _ in self.trials})
    if len(scenes) != 1:
      raise ValueError(f"a TrialBatch runs one scene family; got {scenes}")
    self.scene = scenes[0]
    if not (estimates == "privileged" or callable(estimates)):
      raise ValueError('estimates must be "privileged" or a factory(batch, env)')
    b = len(self.trials) if batch_size is None else int(batch_size)
    if b < 1:
      raise ValueError("batch_size must be at least 1")
    self.num_envs = min(b, len(self.trials))
    if settle_s < 0 or after_s < 0:
      raise ValueError("settle_s and after_s must be >= 0")
    self.settle_s, self.after_s = float(settle_s), float(after_s)
    self.world = world or family_world(self.scene)
    if self.world.scene.config.name != self.scene:
      raise ValueError(f"world is {self.world.scene.config.name}, the trials need {self.scene}")
    self.monitor = GraderMonitor(self.world, [t for t, _ in self.trials])
    # The World with a jitted reset, for tasks.suite.reset_trial (an eager reset costs ~1 s).
    self._reset_world = copy.copy(self.world)
    self._reset_world.reset = jax.jit(self.world.reset)
    first = [self._prepare(*self.trials[i]) for i in range(self.num_envs)]
    # The first trials' preparations, kept for their first load (a trial is prepared once).
    self._prepared = {(t.id, i): p for (t, i), p in zip(self.trials, first, strict=False)}
    # Envs whose rows still hold the first trial built into the backend below (an env that never
    # took a command does not advance): that trial's load rewrites no row.
    self._pristine = {e: (t.id, i) for e, (t, i) in enumerate(self.trials[: self.num_envs])}
    init_ws = st.stack([p["state"] for p in first])
    env_task = st.stack([p["task"] for p in first])
    ms0 = st.stack(
      [self.monitor.init_row(p["state"], jp.int32(p["slot"]), p["goal"], p["dest"]) for p in first]
    )
    self.backend = control_law.make_backend(
      self.world,
      self.num_envs,
      tick_s=tick_s,
      initial_state=init_ws,
      env_task=env_task,
      monitor=st.Monitor(self.monitor.update, self.monitor.done, ms0),
      ticks_per_call=ticks_per_call,
      host_device=host_device,
    )
    for e in range(self.num_envs):
      self.backend.close(e, "not started")
    self._estimates_arg = estimates
    self._privileged: api_lib.PrivilegedEstimates | None = None
    self._estimates: dict[int, Any] = {}
    self._t_pub: dict[int, float] = {}
    self._traj: dict[int, list[dict[str, Any]]] = {}
    self._traj_lock = threading.Lock()
    self._traj_target: dict[int, str] = {}
    if trajectory_dt is not None:
      self.backend.on_tick = self._sample
    self._set_row = st.put_row  # jitted: one dispatch per pytree
    self._sp_init = jax.jit(self._setpoints_row)

  # -- per-trial preparation ---------------------------------------------------------------------
  def _prepare(self, task: suite.TaskSpec, i: int) -> dict[str, Any]:
    init = suite.trial_init(task, i)
    m, hm, qpos = suite.apply_trial(self.world, init)
    ws = suite.reset_trial(self._reset_world, init, qpos)
    boat = init.boat() or scene.BoatPath.make()
    env_task = st.EnvTask(
      model={k: getattr(m, k) for k in scene.VARIED_MODEL_FIELDS},
      hydro={k: getattr(hm, k) for k in st.VARIED_HYDRO_FIELDS},
      boat=boat,
      boat_t0=jp.asarray(self.settle_s, jp.float32),
    )
    goal = jp.asarray(init.goal_ned if init.goal_ned is not None else (0.0, 0.0, 0.0), jp.float32)
    dest = jp.asarray(
      init.destination_ned if init.destination_ned is not None else (0.0, 0.0, 0.0), jp.float32
    )
    return {
      "init": init,
      "state": ws,
      "task": env_task,
      "slot": self.monitor.slot_of(task),
      "goal": goal,
      "dest": dest,
    }

  def _setpoints_row(self, ws):
    """A fresh env's set-points: hold where it is (control_law's setpoints_init, re-derived)."""
    from aquacap_mjx.control import gripper as grip_ctl

    w = self.world
    vs = w.vehicle_state_ned(ws.data)
    sp = st.take_row(self.backend.setpoints, 0)
    q = ws.data.qpos
    opening = sp.gripper_opening
    if self.backend._grip_adr.size:
      opening = grip_ctl.opening(grip_ctl.gripper_model(w.mj_model), q)
    return sp.replace(
      vehicle_pos=vs[:3],
      vehicle_yaw=st.yaw_of(vs[3:7]),
      speed_limit=jp.asarray(0.3, jp.float32),
      arm_q=q[self.backend._arm_adr] if self.backend._arm_adr.size else sp.arm_q,
      gripper_opening=opening,
      vehicle_vel=jp.zeros(3, jp.float32),
      vel_t0=jp.asarray(ws.data.time, jp.float32),
    )

  def estimates_for(self, env: int) -> Any:
    if env in self._estimates:
      return self._estimates[env]
    if self._estimates_arg == "privileged":
      if self._privileged is None:
        self._privileged = api_lib.PrivilegedEstimates(
          self.backend, i_know_this_is_ground_truth=True
        )
      est = self._privileged
    else:
      est = self._estimates_arg(self, env)
    self._estimates[env] = est
    return est

  def _load(self, env: int, prep: dict[str, Any], key: tuple[str, int] | None = None) -> None:
    """Puts a prepared trial (key: its (task id, trial)) into env (state, model leaves,
    set-points, controller, monitor)."""
    b = self.backend
    from aquacap_mjx.control import vehicle as veh_ctl

    # A pristine env's rows were built from this very preparation and have not moved (the
    # backend's own set-points, controller and monitor init): only the host bookkeeping changes,
    # without the tick mutex, so loading the first trials does not wait for the ticks of the envs
    # already running.
    rewrite = self._pristine.pop(env, None) != key
    if rewrite:
      sp = self._sp_init(prep["state"])
      ms = self.monitor.init_row(prep["state"], jp.int32(prep["slot"]), prep["goal"], prep["dest"])
    with b.exclusive() if rewrite else contextlib.nullcontext(), b._lock:
      if env in b._futures:
        raise RuntimeError(f"env {env} still has a command running")
      if rewrite:
        i = jp.int32(env)
        b.wstate = self._set_row(b.wstate, i, prep["state"])
        b.env_task = self._set_row(b.env_task, i, prep["task"])
        b.setpoints = self._set_row(b.setpoints, i, sp)
        b.cstate = self._set_row(b.cstate, i, veh_ctl.init_state())
        b.mstate = self._set_row(b.mstate, i, ms)
        b._refresh_host_state()
      b._armed[env] = False
      b._deadline[env] = np.inf
      b._paused[env] = False
      b._closed.pop(env, None)

  def _publish(self, env: int, prep: dict[str, Any], task: suite.TaskSpec) -> float:
    """Starts the grader and the clock after the settle; returns the publication sim time."""
    b = self.backend
    with b.exclusive():
      ms = self.monitor.init_row(
        b.env_state(env), jp.int32(prep["slot"]), prep["goal"], prep["dest"]
      )
      with b._lock:
        t = b.sim_time(env)
        b.mstate = self._set_row(b.mstate, jp.int32(env), ms)
        b.env_task = b.env_task.replace(boat_t0=b.env_task.boat_t0.at[env].set(t))
        b._deadline[env] = t + float(task.time_limit_s)
        b._armed[env] = True
    return t

  def _sample(self, b: st.MjxBatchBackend) -> None:
    """Trajectory samples (every trajectory_dt of sim time) of the envs in a trial (stepper
    thread, after a tick)."""
    for env, t_pub in list(self._t_pub.items()):
      with self._traj_lock:  # vs the worker's final sample (_final_sample)
        if b.closed(env) is not None:
          continue
        traj = self._traj.setdefault(env, [])
        t = b.sim_time(env) - t_pub
        if t < 1e-6:  # before the env's own first tick: racing the worker, so not deterministic
          continue
        if traj and t - traj[-1]["t"] < self.trajectory_dt - 1e-6:
          continue
        self._append_sample(b, env, t, traj)

  def _final_sample(self, b: st.MjxBatchBackend, env: int, t_pub: float) -> list[dict[str, Any]]:
    """The env's trajectory with its end state as the last sample (the env is closed: whether the
    stepper's _sample saw the last tick before the close races the worker, so the worker makes
    sure it is there; same list either way)."""
    with self._traj_lock:
      self._t_pub.pop(env, None)
      traj = self._traj.pop(env, [])
      t = b.sim_time(env) - t_pub
      if t >= 1e-6 and (not traj or abs(traj[-1]["t"] - round(t, 3)) > 1e-9):
        self._append_sample(b, env, t, traj)
      return traj

  def _append_sample(self, b: st.MjxBatchBackend, env: int, t: float, traj: list) -> None:
    s = b.state(env)
    if not np.all(np.isfinite(s["vehicle"][:7])):
      return
    item = {"t": round(t, 3), "vehicle": [round(float(x), 4) for x in s["vehicle"][:7]]}
    pose = b.object_pose(env, self._traj_target.get(env, ""))
    if pose is not None:
      item["target"] = [round(float(x), 4) for x in pose[:3]]
      item["target_distance_m"] = round(float(np.linalg.norm(pose[:3] - s["vehicle"][:3])), 3)
    traj.append(item)

  # -- running ---------------------------------------------------------------------------------------
  def run(
    self,
    method: Method,
    *,
    method_name: str | None = None,
    on_record: Callable[[dict[str, Any]], None] | None = None,
  ) -> list[dict[str, Any]]:
    """Runs every trial with `method` (one worker thread per env); returns the records in the
    order of the trials. on_record(record) is called as each trial finishes (from its worker)."""
    name = method_name or getattr(method, "name", None) or getattr(method, "__name__", "method")
    work: queue.Queue = queue.Queue()
    for k, item in enumerate(self.trials[self.num_envs :], start=self.num_envs):
      work.put((k, *item))
    records: list[dict[str, Any] | None] = [None] * len(self.trials)
    errors: list[BaseException] = []

    def worker(env: int) -> None:
      first = (env, *self.trials[env])  # the trial the backend was built with in this env's rows
      while True:
        if first is not None:
          (k, task, i), first = first, None
        else:
          try:
            k, task, i = work.get_nowait()
          except queue.Empty:
            return
        try:
          rec = self._run_one(env, task, i, method, name)
        except BaseException as e:  # noqa: BLE001 (a broken trial must not stop the others)
          errors.append(e)
          rec = self._broken_record(task, i, name, e)
        records[k] = rec
        if on_record is not None:
          on_record(rec)

    self.backend.start()
    threads = [
      threading.Thread(target=worker, args=(e,), name=f"aquacap-env{e}", daemon=True)
      for e in range(self.num_envs)
    ]
    try:
      for t in threads:
        t.start()
      for t in threads:
        t.join()
    finally:
      self.backend.stop()
    return [r for r in records if r is not None]

  def _run_one(
    self, env: int, task: suite.TaskSpec, i: int, method: Method, name: str
  ) -> dict[str, Any]:
    wall0 = time.monotonic()
    b = self.backend
    prep = self._prepared.pop((task.id, i), None) or self._prepare(task, i)
    self._load(env, prep, (task.id, i))
    est = self.estimates_for(env)
    if hasattr(est, "set_target"):
      est.set_target(env, target_description(task, prep["init"]))
    if self.settle_s > 0:
      b.post(env, {}, st.WAIT, timeout_s=self.settle_s).result()
    t_pub = self._publish(env, prep, task)
    desc = target_description(task, prep["init"])
    self._traj[env] = []
    self._traj_target[env] = desc["name"]
    self._t_pub[env] = t_pub
    api = api_lib.RobotAPI(b, env, est)
    ctx = TrialContext(
      task=task,
      trial=i,
      seed=i,
      trial_seed=prep["init"].seed,
      init=prep["init"],
      env=env,
      estimates=est,
      backend=b,
      api=api,
      t_publish=t_pub,
    )
    result: Any = None
    method_error = None
    try:
      result = method(api, ctx)
    except st.TrialOver:
      pass
    except api_lib.BudgetExceeded as e:
      method_error = f"budget exceeded: {e}"
    except BaseException as e:  # noqa: BLE001 (the method's failure is the trial's, not the batch's)
      tb = traceback.format_exception(type(e), e, e.__traceback__)
      method_error = f"method raised {type(e).__name__}: {e}"
      ctx.log.setdefault("traceback", "".join(tb[-6:]))
    b.resume(env)  # a method that paused and then died must not freeze the grader's hold
    ended_by = b.closed(env)
    if ended_by is None and self.after_s > 0:
      left = ctx.deadline - b.sim_time(env)
      if left > 1e-6:
        try:
          b.post(env, {}, st.WAIT, timeout_s=min(self.after_s, left)).result()
        except st.TrialOver:
          pass
      ended_by = b.closed(env)
    if ended_by is None:
      b.close(env, "method returned")
      ended_by = "method returned"
    ms = b.monitor_state(env)
    out = self.monitor.outcome(task, ms)
    trajectory = self._final_sample(b, env, t_pub)
    init = prep["init"]
    elapsed = b.sim_time(env) - t_pub
    privileged = getattr(est, "name", None) == "privileged" or bool(
      getattr(method, "privileged", False)
    )
    res = dict(result) if isinstance(result, Mapping) else {}
    backend_name = res.pop("backend", None) or getattr(method, "backend", None)
    if out["success"]:
      reason = None
    elif method_error is not None:
      reason = method_error
    elif ended_by == "fault":
      reason = f"physics fault at t={float(b.state(env)['time']) - t_pub:.2f} s"
    elif ended_by == "time limit":
      reason = f"time limit {task.time_limit_s:.0f} s: {_failure_detail(out)}"
    else:
      reason = f"{ended_by}: {_failure_detail(out)}"
    log = dict(ctx.log)
    if res:
      log["result"] = _jsonable(res)
    log["primitives"] = len(api.calls)
    return {
      "task": task.id,
      "trial": i,
      "seed": i,
      "trial_seed": int(prep["init"].seed),
      "family": task.family,
      "scene": task.scene,
      "method": name,
      "backend": backend_name,
      "privileged": privileged,
      "estimate_source": getattr(est, "name", None),
      "success": out["success"],
      "stage_success": out["stage_success"],
      "duration_s": round(out["success_time_s"] if out["success"] else elapsed, 3),
      "spl": None if out["spl"] is None else round(out["spl"], 4),
      "mtd": out["mtd"],
      "failure_reason": reason,
      "ended_by": ended_by,
      "sim_time_s": round(elapsed, 3),
      "time_limit_s": float(task.time_limit_s),
      "grader": out["grader"],
      "wall_s": round(time.monotonic() - wall0, 3),
      "init": {
        "vehicle_pos_ned": list(init.vehicle_pos_ned),
        "vehicle_yaw_deg": init.vehicle_yaw_deg,
        "goal_ned": None if init.goal_ned is None else list(init.goal_ned),
        "destination_ned": None if init.destination_ned is None else list(init.destination_ned),
        "current_mean_ned": list(init.current_mean_ned),
        "pose_index": init.pose_index,
      },
      "trajectory": trajectory,
      "api_calls": _jsonable(api.calls[-500:]),
      "log": log,
    }

  def _broken_record(self, task, i, name, e) -> dict[str, Any]:
    return broken_record(task, i, name, e, privileged=self._estimates_arg == "privileged")


def _jsonable(x: Any) -> Any:
  if isinstance(x, Mapping):
    return {str(k): _jsonable(v) for k, v in x.items()}
  if isinstance(x, list | tuple):
    return [_jsonable(v) for v in x]
  if isinstance(x, np.ndarray):
    return x.tolist()
  if isinstance(x, np.generic):
    return x.item()
  if isinstance(x, float) and not math.isfinite(x):
    return None
  if x is None or isinstance(x, bool | int | float | str):
    return x
  return repr(x)


def run_trials(
  trials: Sequence[tuple[str | suite.TaskSpec, int]],
  method: Method,
  *,
  method_name: str | None = None,
  estimates: str | Callable[[TrialBatch, int], Any] = "privileged",
  batch_size: int | None = None,
  on_record: Callable[[dict[str, Any]], None] | None = None,
  **kw: Any,
) -> list[dict[str, Any]]:
  """Runs trials of any scene families: one TrialBatch per family, one after another; records in
  the order given."""
  by_family: dict[str, list[int]] = {}
  items = _trial_list(trials)
  for k, (t, _) in enumerate(items):
    by_family.setdefault(t.scene, []).append(k)
  out: list[dict[str, Any] | None] = [None] * len(items)
  for _fam, ks in by_family.items():
    tb = TrialBatch([items[k] for k in ks], estimates=estimates, batch_size=batch_size, **kw)
    for k, rec in zip(
      ks, tb.run(method, method_name=method_name, on_record=on_record), strict=True
    ):
      out[k] = rec
  return [r for r in out if r is not None]


def broken_record(
  task: suite.TaskSpec,
  i: int,
  method: str,
  e: BaseException,
  *,
  backend: str | None = None,
  privileged: bool = False,
  **extra: Any,
) -> dict[str, Any]:
  """The record of a trial the runner itself could not run (not a method's failure): failed, with
  the error as its reason and ended_by "error"; the evaluation runner does not save it, so a rerun
  retries the trial."""
  return {
    "task": task.id,
    "trial": i,
    "seed": i,
    "trial_seed": suite.trial_seed(task, i) if 0 <= i < suite.get_task(task.id).trials else None,
    "family": task.family,
    "scene": task.scene,
    "method": method,
    "backend": backend,
    **extra,
    "privileged": privileged,
    "estimate_source": None,
    "success": False,
    "stage_success": False if task.family == "transporting" else None,
    "duration_s": 0.0,
    "spl": 0.0 if task.criterion_kind == "navigation" else None,
    "mtd": None,
    "failure_reason": f"trial runner error {type(e).__name__}: {e}",
    "ended_by": "error",
    "sim_time_s": 0.0,
    "time_limit_s": float(task.time_limit_s),
    "grader": {},
    "wall_s": 0.0,
    "log": {},
  }
