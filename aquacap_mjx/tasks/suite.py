"""The task suite: the seed's 20 tasks as data (models/tasks/paper.toml), and their trials.

Owns TaskSpec and the registry TASKS (id -> TaskSpec), the suites ("paper": all 20 tasks, 700
trials; "smoke": a subset, one trial each), the listing behind `aquacap tasks --json`, the grading
config of each task, and `trial_init`: the deterministic initial state of trial i of a task (seed,
vehicle pose, object slots, current, goal, boat path). Also the glue that puts a trial onto a World
of the task's scene family without recompiling (`apply_trial`, `reset_trial`, `step_with_model`).

Reads scene layouts through aquacap_mjx.sim.scene as configs only: importing this module compiles
no model. Does not own the success criteria (grading.py), metrics (metrics.py) or the scenes.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import tomllib
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from aquacap_mjx.sim import frames, params, scene
from aquacap_mjx.tasks import grading

TASKS_DIR = params.MODELS_DIR / "tasks"
PAPER_TOML = TASKS_DIR / "paper.toml"
TASK_FAMILIES = ("navigation", "grasping", "transporting", "tracking")
# Which criterion kinds (grading configs) and init kinds each family may use.
_FAMILY_CRITERIA = {
  "navigation": {"navigation", "coverage"},
  "grasping": {"grasp"},
  "transporting": {"transport"},
  "tracking": {"tracking"},
}
_FAMILY_INITS = {
  "navigation": {"region", "ring"},
  "grasping": {"predefined"},
  "transporting": {"seeded_grasp"},
  "tracking": {"boat"},
}
_CONFIGS = {
  "grasp": grading.GraspConfig,
  "transport": grading.TransportConfig,
  "navigation": grading.NavigationConfig,
  "coverage": grading.CoverageConfig,
  "tracking": grading.TrackingConfig,
}
# Criterion keys that describe geometry, not grading-config fields.
_GEOMETRY_KEYS = ("kind", "goal", "samples", "destination")
_POSES = ("standing", "lying")
# Objects start this far above the floor (m): resting, with no initial penetration to resolve.
REST_CLEARANCE = 0.0005


class SuiteError(ValueError):
  """The task data is invalid; the message names the file and the entry."""


@dataclasses.dataclass(frozen=True)
class ObjectClass:
  """An object a task names: category (what the instruction calls it), the objects.toml kind it is
  built from, colour, pose (standing / lying) and its resolved size (m) and mass (kg)."""

  key: str
  category: str
  object: str
  color: str
  pose: str
  length: float
  diameter: float
  mass: float

  def spec(self, slot: str, pos_ned, yaw_deg: float = 0.0) -> scene.ObjectSpec:
    """The scene.ObjectSpec of this object in an object slot, resting at pos_ned."""
    return scene.ObjectSpec(
      name=slot,
      kind=self.object,
      pos_ned=tuple(float(v) for v in pos_ned),
      color=self.color,
      axis="z" if self.pose == "standing" else "x",
      length=self.length,
      diameter=self.diameter,
      mass=self.mass,
      yaw_deg=float(yaw_deg),
    )

  @property
  def rest_height(self) -> float:
    """Height of the CO above the floor when resting in its pose (m)."""
    return (self.length if self.pose == "standing" else self.diameter) / 2.0 + REST_CLEARANCE


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  """One task of the suite (paper.toml [[tasks]]), resolved.

  criterion / init: read-only mappings of the referenced [criteria.*] / [init.*] tables.
  target: the object to pick or transfer (None for navigation/tracking); distractors: same
  category, other colours (X tasks).
  """

  id: str
  name: str
  family: str
  scene: str
  instruction: str
  trials: int
  time_limit_s: float
  seed: int
  criterion_name: str
  criterion: Mapping[str, Any]
  init_name: str
  init: Mapping[str, Any]
  target: ObjectClass | None = None
  distractors: tuple[ObjectClass, ...] = ()

  @property
  def criterion_kind(self) -> str:
    return str(self.criterion["kind"])

  def to_json(self) -> dict[str, Any]:
    out: dict[str, Any] = {
      "id": self.id,
      "name": self.name,
      "family": self.family,
      "scene": self.scene,
      "instruction": self.instruction,
      "trials": self.trials,
      "time_limit_s": self.time_limit_s,
      "seed": self.seed,
      "criterion": _plain(self.criterion),
      "init": self.init_name,
    }
    if self.target is not None:
      out["target"] = dataclasses.asdict(self.target)
    out["distractors"] = [dataclasses.asdict(d) for d in self.distractors]
    return out


def _plain(x: Any) -> Any:
  """Mappings and tuples back to dicts and lists (JSON)."""
  if isinstance(x, Mapping):
    return {k: _plain(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_plain(v) for v in x]
  return x


def _frozen(x: Any) -> Any:
  if isinstance(x, Mapping):
    return types.MappingProxyType({k: _frozen(v) for k, v in x.items()})
  if isinstance(x, list):
    return tuple(_frozen(v) for v in x)
  return x


# -- loading and validation ------------------------------------------------------------------------


def _err(path: Path, where: str, msg: str) -> SuiteError:
  return SuiteError(f"{path.name}: {where}: {msg}")


def _get(path: Path, table: Mapping[str, Any], key: str, where: str, typ: type | tuple[type, ...]):
  if key not in table:
    raise _err(path, where, f"missing {key!r}")
  v = table[key]
  if typ is float and isinstance(v, int) and not isinstance(v, bool):
    v = float(v)
  if not isinstance(v, typ) or isinstance(v, bool) and typ is not bool:
    raise _err(path, where, f"{key!r} must be {getattr(typ, '__name__', typ)}, got {v!r}")
  return v


def _range(path: Path, table: Mapping[str, Any], key: str, where: str) -> tuple[float, float]:
  v = _get(path, table, key, where, list)
  if len(v) != 2 or not all(isinstance(x, (int, float)) for x in v) or v[0] > v[1]:
    raise _err(path, where, f"{key!r} must be [lo, hi] with lo <= hi, got {v!r}")
  return float(v[0]), float(v[1])


def _object_class(
  path: Path, key: str, t: Mapping[str, Any], color: str | None = None
) -> ObjectClass:
  where = f"[objects.{key}]"
  kind = _get(path, t, "object", where, str)
  if kind not in params.object_kinds():
    raise _err(
      path, where, f"object {kind!r} is not a kind of objects.toml: {params.object_kinds()}"
    )
  col = color or _get(path, t, "color", where, str)
  if col not in scene.COLORS:
    raise _err(path, where, f"colour {col!r} unknown; known: {sorted(scene.COLORS)}")
  pose = _get(path, t, "pose", where, str)
  if pose not in _POSES:
    raise _err(path, where, f"pose must be one of {_POSES}, got {pose!r}")
  try:
    hb = params.free_object(
      kind, length=t.get("length"), diameter=t.get("diameter"), mass=t.get("mass")
    )
  except (KeyError, ValueError) as e:
    raise _err(path, where, str(e)) from None
  return ObjectClass(
    key=key,
    category=_get(path, t, "category", where, str),
    object=kind,
    color=col,
    pose=pose,
    length=float(hb.shape["length"]),
    diameter=float(hb.shape["diameter"]),
    mass=float(hb.mass),
  )


def grading_config(task: TaskSpec, control_dt: float = grading.DEFAULT_CONTROL_DT) -> Any:
  """The grading config (grading.GraspConfig, ..., TrackingConfig) of a task, from its criterion
  table: `*_deg` keys become `*_rad` fields, lists become tuples, time_limit_s is the task's."""
  c = task.criterion
  cls = _CONFIGS[str(c["kind"])]
  kw: dict[str, Any] = {}
  for k, v in c.items():
    if k in _GEOMETRY_KEYS:
      continue
    if k.endswith("_deg"):
      k, v = k[: -len("_deg")] + "_rad", math.radians(float(v))
    kw[k] = tuple(v) if isinstance(v, (list, tuple)) else v
  return cls(control_dt=control_dt, time_limit_s=float(task.time_limit_s), **kw)


def _check_criterion(
  path: Path, name: str, c: Mapping[str, Any], family_scene: scene.SceneConfig
) -> None:
  where = f"[criteria.{name}]"
  kind = _get(path, c, "kind", where, str)
  if kind not in _CONFIGS:
    raise _err(path, where, f"kind must be one of {sorted(_CONFIGS)}, got {kind!r}")
  landmarks = {lm.name for lm in family_scene.landmarks}
  if kind == "navigation":
    goal = _get(path, c, "goal", where, Mapping)
    lm = _get(path, goal, "landmark", where + ".goal", str)
    if lm not in landmarks:
      raise _err(
        path,
        where,
        f"goal landmark {lm!r} is not in scene {family_scene.name}: {sorted(landmarks)}",
      )
    if goal.get("toward", "start") != "start":
      raise _err(path, where, "goal.toward must be 'start'")
  if kind == "transport":
    lm = _get(path, c, "destination", where, str)
    if lm not in landmarks:
      raise _err(
        path, where, f"destination {lm!r} is not in scene {family_scene.name}: {sorted(landmarks)}"
      )
  if kind == "coverage":
    s = _get(path, c, "samples", where, Mapping)
    tag = _get(path, s, "tag", where + ".samples", str)
    if not any(g.tag == tag for g in family_scene.statics):
      raise _err(path, where, f"scene {family_scene.name} has no geometry tagged {tag!r}")
    _get(path, s, "spacing_m", where + ".samples", float)


def _check_init(
  path: Path, name: str, t: Mapping[str, Any], family_scene: scene.SceneConfig
) -> None:
  where = f"[init.{name}]"
  kind = _get(path, t, "kind", where, str)
  landmarks = {lm.name for lm in family_scene.landmarks}
  if kind == "predefined":
    poses = _get(path, t, "poses", where, list)
    if not poses:
      raise _err(path, where, "poses is empty")
    for i, p in enumerate(poses):
      w = f"{where} poses[{i}]"
      tne = _get(path, p, "target_ne", w, list)
      if len(tne) != 2:
        raise _err(path, w, "target_ne must be [north, east]")
      for k in ("heading_deg", "range_m", "bearing_deg", "altitude_m", "object_yaw_deg"):
        _get(path, p, k, w, float)
      if p["range_m"] <= 0 or p["altitude_m"] <= 0:
        raise _err(path, w, "range_m and altitude_m must be positive")
    offs = t.get("distractor_offsets", [])
    if len(offs) < len(scene.DISTRACTOR_SLOTS) or any(len(o) != 2 for o in offs):
      raise _err(
        path, where, f"distractor_offsets needs {len(scene.DISTRACTOR_SLOTS)} [fwd, stbd] pairs"
      )
  elif kind == "seeded_grasp":
    for k in ("target_north", "target_east", "heading_deg", "range_m", "bearing_deg", "altitude_m"):
      _range(path, t, k, where)
    _get(path, t, "min_destination_distance_m", where, float)
  elif kind == "region":
    for k in ("north", "east", "depth"):
      _range(path, t, k, where)
    if "face" in t:
      if t["face"] not in landmarks:
        raise _err(path, where, f"face {t['face']!r} is not a landmark of {family_scene.name}")
      _get(path, t, "heading_jitter_deg", where, float)
    else:
      _range(path, t, "heading_deg", where)
  elif kind == "ring":
    if _get(path, t, "around", where, str) not in landmarks:
      raise _err(path, where, f"around {t['around']!r} is not a landmark of {family_scene.name}")
    _range(path, t, "radius_m", where)
    _range(path, t, "depth", where)
    _get(path, t, "heading_jitter_deg", where, float)
  elif kind == "boat":
    if family_scene.boat is None:
      raise _err(path, where, f"scene {family_scene.name} has no boat")
    paths = _get(path, t, "paths", where, list)
    if not paths or any(p not in ("ellipse", "figure8") for p in paths):
      raise _err(path, where, f"paths must list 'ellipse' / 'figure8', got {paths!r}")
    for k in ("amplitude_north", "amplitude_east", "speed"):
      _range(path, t, k, where)
    _get(path, t, "behind_m", where, float)
    _get(path, t, "depth", where, float)
  else:
    raise _err(path, where, f"unknown init kind {kind!r}")
  floor = family_scene.floor_depth
  if (
    kind in ("region", "ring")
    and floor is not None
    and not 0 < t["depth"][0] <= t["depth"][1] < floor
  ):
    raise _err(path, where, f"depth range must lie inside (0, floor {floor})")


@functools.cache
def _family_config(name: str) -> scene.SceneConfig:
  return scene.scene_family(name)


def load(path: Path | str = PAPER_TOML) -> tuple[dict[str, TaskSpec], dict[str, Any]]:
  """Parses and validates a task file. Returns (tasks by id in file order, the raw document).

  Raises SuiteError naming the file and entry on any problem: unknown scene, family, criterion or
  init; a wrong type; a distractor not of the target's category or of its colour; duplicate ids or
  seeds; trials not summing to [suite] total_trials; time limits that are not positive.
  """
  path = Path(path)
  if not path.exists():
    raise SuiteError(f"task file {path} is missing")
  try:
    with path.open("rb") as f:
      doc = tomllib.load(f)
  except tomllib.TOMLDecodeError as e:
    raise SuiteError(f"{path.name}: not valid TOML: {e}") from None
  criteria = doc.get("criteria", {})
  inits = doc.get("init", {})
  objects = doc.get("objects", {})
  rows = doc.get("tasks", [])
  if not rows:
    raise _err(path, "[[tasks]]", "no tasks")
  tasks: dict[str, TaskSpec] = {}
  seeds: dict[int, str] = {}
  checked_c: set[tuple[str, str]] = set()
  checked_i: set[tuple[str, str]] = set()
  for n, row in enumerate(rows):
    where = f"[[tasks]] #{n}"
    tid = _get(path, row, "id", where, str)
    where = f"task {tid}"
    if tid in tasks:
      raise _err(path, where, "duplicate id")
    family = _get(path, row, "family", where, str)
    if family not in TASK_FAMILIES:
      raise _err(path, where, f"family must be one of {TASK_FAMILIES}, got {family!r}")
    scn = _get(path, row, "scene", where, str)
    if scn not in scene.FAMILIES:
      raise _err(path, where, f"scene {scn!r} is not a scene family: {sorted(scene.FAMILIES)}")
    fam_scene = _family_config(scn)
    trials = _get(path, row, "trials", where, int)
    limit = _get(path, row, "time_limit_s", where, float)
    if trials <= 0 or limit <= 0:
      raise _err(path, where, "trials and time_limit_s must be positive")
    seed = _get(path, row, "seed", where, int)
    if seed in seeds:
      raise _err(path, where, f"seed {seed} is also task {seeds[seed]}'s")
    seeds[seed] = tid
    cname = _get(path, row, "criterion", where, str)
    if cname not in criteria:
      raise _err(
        path, where, f"criterion {cname!r} is not a [criteria.*] table: {sorted(criteria)}"
      )
    if (cname, scn) not in checked_c:
      _check_criterion(path, cname, criteria[cname], fam_scene)
      checked_c.add((cname, scn))
    if criteria[cname]["kind"] not in _FAMILY_CRITERIA[family]:
      raise _err(
        path, where, f"criterion kind {criteria[cname]['kind']!r} does not fit family {family}"
      )
    iname = _get(path, row, "init", where, str)
    if iname not in inits:
      raise _err(path, where, f"init {iname!r} is not an [init.*] table: {sorted(inits)}")
    if (iname, scn) not in checked_i:
      _check_init(path, iname, inits[iname], fam_scene)
      checked_i.add((iname, scn))
    if inits[iname]["kind"] not in _FAMILY_INITS[family]:
      raise _err(path, where, f"init kind {inits[iname]['kind']!r} does not fit family {family}")
    target = None
    distractors: tuple[ObjectClass, ...] = ()
    if family in ("grasping", "transporting"):
      tkey = _get(path, row, "target", where, str)
      if tkey not in objects:
        raise _err(path, where, f"target {tkey!r} is not an [objects.*] table: {sorted(objects)}")
      target = _object_class(path, tkey, objects[tkey])
      if not any(o.name == scene.TARGET_SLOT for o in fam_scene.objects):
        raise _err(path, where, f"scene {scn} has no object slots")
      colors = row.get("distractors", [])
      if not isinstance(colors, list) or len(colors) > len(scene.DISTRACTOR_SLOTS):
        raise _err(
          path, where, f"distractors must list at most {len(scene.DISTRACTOR_SLOTS)} colours"
        )
      if len(set(colors)) != len(colors) or target.color in colors:
        raise _err(
          path, where, "distractor colours must differ from each other and from the target's"
        )
      # Same category: a distractor is the target object in another colour.
      distractors = tuple(
        dataclasses.replace(_object_class(path, tkey, objects[tkey], color=c), key=f"{tkey}:{c}")
        for c in colors
      )
    elif "target" in row or "distractors" in row:
      raise _err(path, where, f"a {family} task takes no target or distractors")
    spec = TaskSpec(
      id=tid,
      name=str(row.get("name", tid)),
      family=family,
      scene=scn,
      instruction=_get(path, row, "instruction", where, str),
      trials=trials,
      time_limit_s=limit,
      seed=seed,
      criterion_name=cname,
      criterion=_frozen(criteria[cname]),
      init_name=iname,
      init=_frozen(inits[iname]),
      target=target,
      distractors=distractors,
    )
    try:
      grading_config(spec)
    except (TypeError, ValueError) as e:
      raise _err(path, f"[criteria.{cname}]", f"does not make a grading config: {e}") from None
    tasks[tid] = spec
  total = doc.get("suite", {}).get("total_trials")
  if total is not None and sum(t.trials for t in tasks.values()) != total:
    raise _err(
      path,
      "[suite]",
      f"trials sum to {sum(t.trials for t in tasks.values())}, not total_trials {total}",
    )
  for sname, s in doc.get("suites", {}).items():
    for tid in s.get("tasks", []):
      if tid not in tasks:
        raise _err(path, f"[suites.{sname}]", f"unknown task {tid!r}")
    for tid, lim in s.get("time_limit_s", {}).items():  # the suite's own limits (smoke)
      if tid not in s.get("tasks", []) or not isinstance(lim, int | float) or not lim > 0:
        raise _err(path, f"[suites.{sname}.time_limit_s]", f"{tid}: need a suite task, > 0 s")
  return tasks, doc


TASKS, _DOC = load()
SUITES = ("paper", *sorted(_DOC.get("suites", {})))


def get_task(task_id: str) -> TaskSpec:
  if task_id not in TASKS:
    raise KeyError(f"unknown task {task_id!r}; known: {sorted(TASKS)}")
  return TASKS[task_id]


def suite(name: str = "paper") -> tuple[TaskSpec, ...]:
  """The tasks of a suite. "paper": the 20 tasks with the seed's trials (700). "smoke": the tasks
  of [suites.smoke] (every family and scene family) with its trial count (trials 0.. of the paper
  suite: same seed, same start as the paper trial of the same index) and the time limits of its
  `time_limit_s` table where it has one (else the paper's)."""
  if name == "paper":
    return tuple(TASKS.values())
  suites = _DOC.get("suites", {})
  if name not in suites:
    raise KeyError(f"unknown suite {name!r}; known: {list(SUITES)}")
  s = suites[name]
  n = int(s.get("trials", 1))
  lim = s.get("time_limit_s", {})
  return tuple(
    dataclasses.replace(
      TASKS[t],
      trials=min(n, TASKS[t].trials),
      time_limit_s=float(lim.get(t, TASKS[t].time_limit_s)),
    )
    for t in s["tasks"]
  )


def task_json(name: str = "paper") -> list[dict[str, Any]]:
  """The listing for `aquacap tasks --json`: one dict per task (id, name, family, scene,
  instruction, trials, time_limit_s, seed, criterion, init, target, distractors)."""
  return [t.to_json() for t in suite(name)]


# -- trials ----------------------------------------------------------------------------------------


def trial_seed(task: TaskSpec | str, trial_index: int) -> int:
  """The seed of trial i of a task: SeedSequence([task seed, i]) -> uint32 (stable across numpy)."""
  t = get_task(task) if isinstance(task, str) else task
  n = TASKS[t.id].trials if t.id in TASKS else t.trials  # a smoke copy keeps the paper's range
  if not 0 <= trial_index < n:
    raise IndexError(f"task {t.id} has trials 0..{n - 1}, not {trial_index}")
  return int(np.random.SeedSequence([t.seed, trial_index]).generate_state(1)[0])


@dataclasses.dataclass(frozen=True)
class TrialInit:
  """The initial state of one trial. Positions world NED (m), headings NED (deg).

  objects: one scene.ObjectSpec per object slot of the scene family (slot order; unused slots
  inactive). current_mean_ned: (3,) m/s, the Gauss-Markov mean. goal_ned: the navigation goal point
  (Goto tasks). destination_ned: the transport destination. boat_path: keyword arguments of
  scene.BoatPath.make (every task of a scene with a boat gets one; a still boat off the tracking
  task). pose_index: the predefined grasp pose used.
  """

  task_id: str
  trial: int
  seed: int
  vehicle_pos_ned: tuple[float, float, float]
  vehicle_yaw_deg: float
  objects: tuple[scene.ObjectSpec, ...] = ()
  current_mean_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
  goal_ned: tuple[float, float, float] | None = None
  destination_ned: tuple[float, float, float] | None = None
  boat_path: Mapping[str, tuple[float, ...] | float] | None = None
  pose_index: int | None = None

  def boat(self) -> scene.BoatPath | None:
    return None if self.boat_path is None else scene.BoatPath.make(**self.boat_path)


def _f3(x) -> tuple[float, float, float]:
  return tuple(float(v) for v in x)  # type: ignore[return-value]


def _u(rng: np.random.Generator, r) -> float:
  return float(rng.uniform(float(r[0]), float(r[1])))


def _heading_to(src_ne, dst_ne) -> float:
  return math.degrees(math.atan2(dst_ne[1] - src_ne[1], dst_ne[0] - src_ne[0]))


def _facing(target_ne, heading_deg, range_m, bearing_deg) -> np.ndarray:
  """(2,) vehicle (north, east) seeing the target at range_m, bearing_deg off the heading."""
  b = math.radians(heading_deg + bearing_deg)
  return np.asarray(target_ne, dtype=np.float64) - range_m * np.array([math.cos(b), math.sin(b)])


def _body_to_ne(heading_deg: float, fwd: float, stbd: float) -> np.ndarray:
  h = math.radians(heading_deg)
  return np.array([fwd * math.cos(h) - stbd * math.sin(h), fwd * math.sin(h) + stbd * math.cos(h)])


def _slots(
  fam: scene.SceneConfig, placed: dict[str, scene.ObjectSpec]
) -> tuple[scene.ObjectSpec, ...]:
  out = []
  for o in fam.objects:
    out.append(
      placed.get(o.name, scene.ObjectSpec(name=o.name, kind=o.kind, color=o.color, active=False))
    )
  return tuple(out)


def _still_boat(fam: scene.SceneConfig) -> dict[str, Any] | None:
  if fam.boat is None:
    return None
  return {
    "center_ne": tuple(fam.boat.center_ne),
    "amplitude_ne": (0.0, 0.0),
    "omega_ne": (0.0, 0.0),
    "phase_ne": (0.0, 0.0),
    "drift_ne": (0.0, 0.0),
    "yaw0": 0.0,
  }


def _boat_path(
  init: Mapping[str, Any], fam: scene.SceneConfig, trial: int, rng: np.random.Generator
) -> dict[str, Any]:
  shape = init["paths"][trial % len(init["paths"])]
  a = np.array([_u(rng, init["amplitude_north"]), _u(rng, init["amplitude_east"])])
  speed = _u(rng, init["speed"])
  sense = 1.0 if rng.uniform() < 0.5 else -1.0
  phase0 = float(rng.uniform(0.0, 2.0 * math.pi))
  ratio = np.array([1.0, 1.0 if shape == "ellipse" else 2.0])
  phase = np.array([phase0, phase0 + math.pi / 2.0]) if shape == "ellipse" else ratio * phase0
  # omega so the mean speed over one period is `speed`: the speed scales linearly with omega.
  s = np.linspace(0.0, 2.0 * math.pi, 721)[:-1]
  v1 = np.hypot(*(a[:, None] * ratio[:, None] * np.cos(ratio[:, None] * s + phase[:, None])))
  omega = sense * speed / float(np.mean(v1)) * ratio
  return {
    "center_ne": tuple(fam.boat.center_ne),
    "amplitude_ne": tuple(a),
    "omega_ne": tuple(omega),  # type: ignore[union-attr]
    "phase_ne": tuple(phase),
    "drift_ne": (0.0, 0.0),
    "yaw0": 0.0,
  }


def trial_init(task: TaskSpec | str, trial_index: int) -> TrialInit:
  """The deterministic initial state of trial `trial_index` of a task (see TrialInit).

  Grasp: predefined pose poses[i % len(poses)]; distractors beside the target (their places
  shuffled by the seed). Transport: target and vehicle sampled from the trial seed. Navigation:
  start sampled in the init region (or ring), rejected if it starts in the goal region. Tracking:
  boat path sampled, vehicle behind the boat. Every trial: the current mean, speed uniform in the
  scene's range, direction uniform in the horizontal plane.
  """
  t = get_task(task) if isinstance(task, str) else task
  seed = trial_seed(t, trial_index)
  rng = np.random.default_rng(seed)
  fam = _family_config(t.scene)
  floor = float(fam.floor_depth)  # type: ignore[arg-type]
  lms = {lm.name: lm for lm in fam.landmarks}
  water = fam.water
  speed = _u(rng, water.current_speed) if water is not None else 0.0
  cdir = float(rng.uniform(0.0, 2.0 * math.pi))
  current = (speed * math.cos(cdir), speed * math.sin(cdir), 0.0)
  init = t.init
  kind = init["kind"]
  out: dict[str, Any] = {"boat_path": _still_boat(fam)}
  placed: dict[str, scene.ObjectSpec] = {}

  if kind == "predefined":
    k = trial_index % len(init["poses"])
    p = init["poses"][k]
    h = float(p["heading_deg"])
    tgt = t.target
    assert tgt is not None
    tne = np.asarray(p["target_ne"], dtype=np.float64)
    vne = _facing(tne, h, p["range_m"], p["bearing_deg"])
    placed[scene.TARGET_SLOT] = tgt.spec(
      scene.TARGET_SLOT, (*tne, floor - tgt.rest_height), h + p["object_yaw_deg"]
    )
    offsets = [
      init["distractor_offsets"][j] for j in rng.permutation(len(init["distractor_offsets"]))
    ]
    for slot, d, off in zip(scene.DISTRACTOR_SLOTS, t.distractors, offsets, strict=False):
      dne = tne + _body_to_ne(h, *off)
      placed[slot] = d.spec(slot, (*dne, floor - d.rest_height), h + p["object_yaw_deg"])
    out.update(vehicle_pos_ned=(*vne, floor - p["altitude_m"]), vehicle_yaw_deg=h, pose_index=k)
  elif kind == "seeded_grasp":
    tgt = t.target
    assert tgt is not None
    dest = np.asarray(lms[t.criterion["destination"]].pos_ned)
    for _ in range(1000):
      tne = np.array([_u(rng, init["target_north"]), _u(rng, init["target_east"])])
      if np.linalg.norm(tne - dest[:2]) >= init["min_destination_distance_m"]:
        break
    else:
      raise SuiteError(
        f"task {t.id}: no target position {init['min_destination_distance_m']} m from the "
        "destination"
      )
    h, r, b, alt = (
      _u(rng, init[k]) for k in ("heading_deg", "range_m", "bearing_deg", "altitude_m")
    )
    vne = _facing(tne, h, r, b)
    placed[scene.TARGET_SLOT] = tgt.spec(scene.TARGET_SLOT, (*tne, floor - tgt.rest_height))
    out.update(vehicle_pos_ned=(*vne, floor - alt), vehicle_yaw_deg=h, destination_ned=_f3(dest))
  elif kind in ("region", "ring"):
    goal_spec = t.criterion.get("goal")
    radius = float(t.criterion.get("goal_radius_m", 0.0))
    for _ in range(1000):
      if kind == "region":
        pos = np.array([_u(rng, init["north"]), _u(rng, init["east"]), _u(rng, init["depth"])])
        if "face" in init:
          h = (
            _heading_to(pos[:2], lms[init["face"]].pos_ned[:2])
            + _u(rng, (-1, 1)) * init["heading_jitter_deg"]
          )
        else:
          h = _u(rng, init["heading_deg"])
      else:
        c = np.asarray(lms[init["around"]].pos_ned)
        ang, rad = float(rng.uniform(0.0, 2.0 * math.pi)), _u(rng, init["radius_m"])
        pos = np.array(
          [c[0] + rad * math.cos(ang), c[1] + rad * math.sin(ang), _u(rng, init["depth"])]
        )
        h = _heading_to(pos[:2], c[:2]) + _u(rng, (-1, 1)) * init["heading_jitter_deg"]
      goal = None
      if goal_spec is not None:
        lm = lms[goal_spec["landmark"]]
        goal = np.asarray(lm.pos_ned, dtype=np.float64)
        if "standoff_m" in goal_spec:  # in front of the structure, on the start's side
          d = pos[:2] - goal[:2]
          goal = goal.copy()
          goal[:2] += d / np.linalg.norm(d) * (lm.radius + float(goal_spec["standoff_m"]))
      # Starts inside (or at the edge of) the goal region would make SPL meaningless.
      if goal is None or np.linalg.norm(pos - goal) > radius + 2.0:
        break
    else:
      raise SuiteError(f"task {t.id}: no start outside the goal region in 1000 draws")
    out.update(vehicle_pos_ned=_f3(pos), vehicle_yaw_deg=frames.wrap_deg(float(h)))
    if goal is not None:
      out["goal_ned"] = _f3(goal)
  elif kind == "boat":
    bp = _boat_path(init, fam, trial_index, rng)
    import jax.numpy as jp  # the boat path is defined by scene.boat_pose (JAX)

    pos, yaw = scene.boat_pose(jp.float32(0.0), scene.BoatPath.make(**bp))
    pos, yaw = np.asarray(pos, dtype=np.float64), float(yaw)
    vne = pos[:2] - float(init["behind_m"]) * np.array([math.cos(yaw), math.sin(yaw)])
    out.update(
      vehicle_pos_ned=(*vne, float(init["depth"])), vehicle_yaw_deg=math.degrees(yaw), boat_path=bp
    )
  else:  # load() rejects other kinds
    raise SuiteError(f"task {t.id}: unknown init kind {kind!r}")

  return TrialInit(
    task_id=t.id,
    trial=trial_index,
    seed=seed,
    objects=_slots(fam, placed),
    current_mean_ned=_f3(current),
    **{k: (_f3(v) if k == "vehicle_pos_ned" else v) for k, v in out.items()},
  )


def coverage_samples(task: TaskSpec | str) -> tuple[np.ndarray, np.ndarray]:
  """(points (K, 3), normals (K, 3)) world NED of a coverage task's target (scene.coverage_points
  with the criterion's `samples` table)."""
  t = get_task(task) if isinstance(task, str) else task
  if t.criterion_kind != "coverage":
    raise ValueError(f"task {t.id} is not a coverage task")
  s = t.criterion["samples"]
  kw = {}
  if "around_deg" in s:
    kw["around_deg"] = tuple(s["around_deg"])
  if "normal_elevation_range_deg" in s:
    kw["normal_elevation_range_deg"] = tuple(s["normal_elevation_range_deg"])
  return scene.coverage_points(_family_config(t.scene), s["tag"], float(s["spacing_m"]), **kw)


# -- putting a trial onto a World (no recompiling) -------------------------------------------------


def apply_trial(world: Any, init: TrialInit) -> tuple[Any, Any, np.ndarray]:
  """(mjx_model, hydro_model, qpos) of a trial on a World of its scene family: the family's model
  with the trial's slot leaves (scene.VARIED_MODEL_FIELDS), its HydroModel with the slots' rows,
  and the initial configuration. Same pytree structure as world.mjx_model / world.hydro, so a step
  jitted with them as arguments (step_with_model) compiles once per family."""
  from aquacap_mjx.sim import hydro

  sc = world.scene
  task = get_task(init.task_id)
  if sc.config.name != task.scene:
    raise ValueError(f"trial of {task.id} needs scene {task.scene}, the world has {sc.config.name}")
  m = scene.vary_mjx_model(world.mjx_model, scene.variation_leaves(sc, init.objects))
  bodies = scene.varied_hydro_bodies(sc, init.objects)
  hm = hydro.make_hydro_model(
    [sc.body_id(n) for n in sc.hydro_body_names],
    list(bodies),
    list(sc.washed),
    world.water.density,
    world.water.gravity,
    enabled=world.hydro.enabled,
    added_mass_mode=world.hydro.added_mass_mode,
  )
  qpos = scene.initial_qpos(sc, init.objects, init.vehicle_pos_ned, init.vehicle_yaw_deg)
  m, hm = commit((m, hm))
  return m, hm, qpos


def commit(tree: Any) -> Any:
  """The arrays of a pytree placed (committed) on the default device. jit keys its cache on whether
  each argument is committed: a state fresh from World.reset (uncommitted leaves) and the committed
  state a step returns would compile the same step twice."""
  import jax

  return jax.device_put(tree, jax.devices()[0])


def reset_trial(world: Any, init: TrialInit, qpos: np.ndarray) -> Any:
  """World.reset for a trial: its seed as the PRNG key, qpos, the current at the trial's mean, the
  boat at its t = 0 pose; committed to the default device (see commit)."""
  import jax
  import jax.numpy as jp

  state = world.reset(jax.random.PRNGKey(init.seed), qpos)
  mean = jp.asarray(frames.F @ np.asarray(init.current_mean_ned), dtype=jp.float32)
  state = state.replace(current=mean, current_mean=mean)
  boat = init.boat()
  if boat is not None and world.scene.boat_mocap >= 0:
    pos, yaw = scene.boat_pose(jp.float32(0.0), boat)
    state = state.replace(data=scene.set_mocap_pose(state.data, world.scene.boat_mocap, pos, yaw))
  return commit(state)


def step_with_model(world: Any, mjx_model: Any, hydro_model: Any, state: Any, action: Any) -> Any:
  """World.step with the model and hydro model as arguments (jit this, not world.step, to switch
  tasks of one family without recompiling). World.step reads them from the instance at trace time,
  so a shallow copy carrying the traced ones is enough."""
  w = copy.copy(world)
  w.mjx_model = mjx_model
  w.hydro = hydro_model
  return w.step(state, action)
